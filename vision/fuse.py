"""Targets of several sources (stereo pairs of a rig, the multi-camera matcher) fused into one set.

A rig of three or more cameras holds pairs that each see blooms the others do not (a leaf hides
a bloom from one layer of cameras, not from the other), and the stereo pipeline of a pair places
a bloom better than the multi-camera matcher does. Fusing keeps every bloom any source found:
targets of different sources within `FUSE_M` of each other are one bloom; where two such groups
lie on the same rays (within `CONFLICT_PX` in two or more cameras) at different depths, one of
them is a wrong match, and the one fewer sources found is dropped.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from scipy.cluster.hierarchy import DisjointSet

from vision.camera import Rig
from vision.target import Target

# Targets of different sources this close are one bloom [m]: half the smallest bloom's
# diameter, well under the blooms' spacing.
FUSE_M = 0.02
# Two groups whose targets project this close in two or more cameras lie on the same rays [px].
CONFLICT_PX = 12.0


def stereo_pairs(rig: Rig) -> list[tuple[int, int]]:
    """The rig's nearest camera pairs, nearest first, until every camera is in one."""
    centres = np.array([c.centre for c in rig.cameras])
    pairs = sorted(
        itertools.combinations(range(len(centres)), 2),
        key=lambda ij: (float(np.linalg.norm(centres[ij[0]] - centres[ij[1]])), ij),
    )
    covered: set[int] = set()
    out = []
    for i, j in pairs:
        if i not in covered or j not in covered:
            out.append((i, j))
            covered |= {i, j}
    return out


def along_rows(rig: Rig, pair: tuple[int, int], max_angle_deg: float = 30.0) -> bool:
    """Whether a pair's baseline runs within `max_angle_deg` of its first camera's image rows
    (epipolar lines across a side-on bloom's long axis, where its silhouette ends are sharpest)."""
    i, j = pair
    cam = rig.cameras[i]
    b = cam.R @ (rig.cameras[j].centre - cam.centre)
    return bool(abs(b[0]) >= np.cos(np.deg2rad(max_angle_deg)) * np.hypot(b[0], b[1]))


def fuse_targets(
    rig: Rig,
    sources: Sequence[Sequence[Target]],
    rank: Sequence[int] | None = None,
    fuse_m: float = FUSE_M,
    conflict_px: float = CONFLICT_PX,
) -> list[Target]:
    """One target per bloom from targets of several sources (camera indices in `rig`).

    A group's position is the mean of its members from the sources of the best (lowest) `rank`
    among them (default: every source 0 but the last, 1: the stereo pairs place blooms better
    than the multi-camera matcher); its cameras are all its members' and its pixels the
    position's projections in them, its reprojection error the RMS distance of its members'
    pixels to those projections.
    """
    items = [(k, t) for k, ts in enumerate(sources) for t in ts]
    if not items:
        return []
    X = np.array([t.position for _, t in items])
    src = np.array([k for k, _ in items])
    uv = np.stack([c.project(X) for c in rig.cameras])  # (cameras, items, 2)
    groups = DisjointSet(range(len(items)))
    near = np.linalg.norm(X[:, None] - X[None], axis=2) <= fuse_m
    for a, b in zip(*np.nonzero(np.triu(near & (src[:, None] != src[None]), 1)), strict=True):
        groups.merge(int(a), int(b))
    members = [sorted(g) for g in groups.subsets()]
    found_by = [len({int(src[a]) for a in g}) for g in members]
    rays = (np.linalg.norm(uv[:, :, None] - uv[:, None, :], axis=3) <= conflict_px).sum(axis=0)
    ranks = np.array([0] * (len(sources) - 1) + [1] if rank is None else list(rank), dtype=int)
    if len(ranks) != len(sources):
        raise ValueError(f"{len(ranks)} ranks for {len(sources)} sources")
    out = []
    for gi, g in enumerate(members):
        rivals = [hi for hi, h in enumerate(members) if hi != gi and rays[np.ix_(g, h)].max() >= 2]
        if any(found_by[hi] > found_by[gi] for hi in rivals):
            continue
        top = min(int(ranks[src[a]]) for a in g)
        pos = X[[a for a in g if ranks[src[a]] == top]].mean(axis=0)
        cams = sorted({c for a in g for c in items[a][1].cameras})
        proj = {c: rig.cameras[c].project(pos[None])[0] for c in cams}
        res = [
            np.linalg.norm(proj[c] - uv_c)
            for a in g
            for c, uv_c in zip(items[a][1].cameras, items[a][1].pixels, strict=True)
        ]
        pix = np.array([proj[c] for c in cams])
        out.append(Target(pos, tuple(cams), pix, float(np.sqrt(np.mean(np.square(res))))))
    return out
