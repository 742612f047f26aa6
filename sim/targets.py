"""From vision targets to harvest targets: where to cut, estimated from the images alone.

A rose target is one bloom; its stem is cut below the flower, where the stem joins the sepals
(rose paper), so the cut point is estimated a fixed distance below the bloom's centre. A litchi
target is one fruit; fruit are grouped into clusters (single linkage), and the fruit-bearing twig
is cut above the cluster (litchi paper). The offsets are the harvester's prior knowledge of the
crop (the scenario's nominal bloom size), never the plant's true geometry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage

from sim.plants.litchi import CUT_ABOVE_CLUSTER_M
from sim.plants.rose import CUT_BELOW_RECEPTACLE_M
from sim.scenario import PlantConfig
from vision.camera import Rig
from vision.match import region_at
from vision.pipeline import Target
from vision.segment import Segmentation, U8Array
from vision.stem import StemParams, follow_stem, stem_axis

# Fruit closer than this belong to one cluster [m]. Neighbouring fruit touch (~2 radii apart),
# but the fruit found of one cluster often skip a hidden or unmatched one in between. First
# looks of litchi_default (truth read for analysis only): at 5 cm, 107 clusters found on seeds
# 0-19 gave 11 extra targets, pieces of a split cluster whose cut point is too low (206 on
# 20-59: 32); at 8 cm none (20-59: 3), with one pair of clusters merged on 20-59 (their fruit
# 59 mm apart) and none on 0-19. The fruit found of one cluster were up to 78 mm apart
# (single-linkage gap), those of two clusters >= 92 mm (seeds 0-19; clusters stand >= 13 cm
# apart).
CLUSTER_LINK_M = 0.08
# The stub of rose stem held by the jaws spans about 5 cm above the cut point; aiming a little
# above the nominal cut point centres the jaws on it.
ROSE_AIM_ABOVE_CUT_M = 0.008
# Cameras see the near side of a unit: a rose's stem runs down and away from the tilted head,
# a litchi's twig rises above the cluster's middle, behind the fruit in view. The cut point is
# sent this much farther from the harvester, horizontally [m]. Litchi: the closes that read a
# twig held it a median 7 mm nearer than the cut point aimed at 12 mm (litchi_default seeds
# 0-39, truth read for analysis only); at 5 mm seeds 0-79 harvest 410 -> 416 of 480, the
# held-out seeds 80-119 207 -> 210 of 240 (docs/harvest.md).
# Rose: 10 mm when the bloom's target was its outline's point; since vision moves a rose target
# 1.5 mm back to the head's centre (vision.pipeline.CENTRE_BEHIND_M), 8.5 mm keeps the aim:
# seeds 0-19 harvest 151 (before the move) -> 149 of 200 at 8.5 mm and 149 at 10 mm.
DEPTH_BIAS_M = {"rose": 0.0085, "litchi": 0.005}
# The highest fruit in view is often not the cluster's top one, so estimated litchi cut points
# come out 16 mm low on average (12 seeds of litchi_default); aiming 1 cm higher did not help
# (81 vs 83 of 120 clusters over 20 seeds: more grips near the stub's top end tore out).
LITCHI_AIM_UP_M = 0.0
# A cluster's top fruit is often found in neither camera's matches (hidden in one view, cut by
# a leaf or split differently in the other) while its pixels are in both views' fruit masks,
# joined to the fruit that were matched. With the views at hand, the cluster's top in each
# camera is the highest fruit pixel of the mask's blob that holds its matched fruit, within a
# window of the cluster's reach (TOP_REACH_M to either side and above, at the cluster's depth,
# so that a neighbouring cluster stays out), back-projected at the cluster's depth; the top is
# the lower of the cameras' tops (both must see fruit there), and only ever raises the top of
# the matched fruit, by TOP_MAX_RAISE_M at most (a cluster's height, the prior).
TOP_REACH_M = 0.05
# The rose stem follower's priors (vision.stem; its defaults are the rose's).
STEM = StemParams()
TOP_MAX_RAISE_M = 0.06


@dataclass(frozen=True)
class HarvestTarget:
    """One harvestable unit as the harvester sees it (world frame, metres).

    Attributes:
        position: Estimated centre of the bloom (cluster) [m].
        cut: Where the clipper's cut point is sent [m].
        members: Indices of the vision targets it was made from.
        cameras: Cameras that saw it (union over its members).
        reprojection_error_px: Largest reprojection error among its members [px].
        stem: The cut point was placed on the stem seen in the images (rose), not at the
            prior's place below the head.
    """

    position: tuple[float, float, float]
    cut: tuple[float, float, float]
    members: tuple[int, ...]
    cameras: tuple[int, ...]
    reprojection_error_px: float
    stem: bool = False


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


Views = tuple[Sequence[Segmentation], Rig]


def _stem_cut(t: Target, views: Views, images: Sequence[U8Array], drop: float) -> np.ndarray | None:
    """The cut point on the bloom's stem as the images show it, `drop` below the head along
    the stem's axis; None when fewer than two cameras show the stem."""
    segs, rig = views
    p = np.asarray(t.position, dtype=float)
    lines = []
    for c, px in zip(t.cameras, t.pixels, strict=True):
        k = region_at(segs[c], px)
        depth = float(rig[c].depth(p[None])[0])
        if k < 0 or depth <= 0:
            continue
        line = follow_stem(images[c], segs[c].regions[k], px, float(rig[c].K[0, 0]) / depth, STEM)
        if line is not None:
            lines.append((c, line))
    axis = stem_axis(rig, lines, p, STEM) if len(lines) >= 2 else None
    if axis is None:
        return None
    return np.asarray(axis.point - drop * axis.direction)


def rose_targets(
    targets: Sequence[Target],
    plant: PlantConfig,
    views: Views | None = None,
    images: Sequence[U8Array] | None = None,
) -> list[HarvestTarget]:
    """One harvest target per bloom: the cut point below the bloom centre.

    With `views` and `images`, a bloom whose stem two cameras show is cut on that stem, along
    its axis (a tilted head's stem runs off the vertical, `vision.stem`); the others below the
    centre (stems stand upright).
    """
    r = float(np.mean(plant.bloom_radius_m))
    # Bloom centre -> receptacle -> cut point, as the rose is built (sim/plants/rose.py):
    # receptacle at 0.5 r below the centre, 0.28 r tall, cut 3 cm below it.
    drop = 0.78 * r + CUT_BELOW_RECEPTACLE_M - ROSE_AIM_ABOVE_CUT_M
    out = []
    for i, t in enumerate(targets):
        p = np.asarray(t.position, dtype=float)
        on_stem = None if views is None or images is None else _stem_cut(t, views, images, drop)
        out.append(
            HarvestTarget(
                position=_vec(p),
                cut=_vec(p - np.array([0.0, 0.0, drop]) if on_stem is None else on_stem),
                members=(i,),
                cameras=tuple(t.cameras),
                reprojection_error_px=float(t.reprojection_error_px),
                stem=on_stem is not None,
            )
        )
    return out


def _top_in_view(
    seg: Segmentation,
    cam_index: int,
    rig: Rig,
    members: Sequence[Target],
    others: Sequence[Target],
    centre: np.ndarray,
) -> float | None:
    """World z of the highest fruit pixel of the members' blob in one camera, or None.

    The regions that hold other clusters' fruit (`others`) are taken out of the mask first: a
    cluster in front of this one, or behind it, may overlap it in the image.
    """
    cam = rig[cam_index]
    seeds = [t.pixels[t.cameras.index(cam_index)] for t in members if cam_index in t.cameras]
    if not seeds:
        return None
    depth = float(cam.depth(centre[None])[0])
    if depth <= 0:
        return None
    f = float(cam.K[0, 0])
    reach = TOP_REACH_M * f / depth
    uc = float(cam.project(centre[None])[0][0])
    v_low = max(float(s[1]) for s in seeds)
    x0, x1 = max(0, int(uc - reach)), min(cam.width, int(np.ceil(uc + reach)) + 1)
    y0 = max(0, int(min(float(s[1]) for s in seeds) - reach - TOP_MAX_RAISE_M * f / depth))
    y1 = min(cam.height, int(np.ceil(v_low)) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    window = np.ascontiguousarray(seg.foreground[y0:y1, x0:x1] > 0).astype(np.uint8)
    for t in others:
        if cam_index not in t.cameras:
            continue
        k = region_at(seg, t.pixels[t.cameras.index(cam_index)])
        if k < 0:
            continue
        r = seg.regions[k]
        a0, b0 = max(r.bbox[0], x0), max(r.bbox[1], y0)
        a1, b1 = min(r.bbox[2], x1), min(r.bbox[3], y1)
        if a1 > a0 and b1 > b0:
            sub = r.mask[b0 - r.bbox[1] : b1 - r.bbox[1], a0 - r.bbox[0] : a1 - r.bbox[0]]
            window[b0 - y0 : b1 - y0, a0 - x0 : a1 - x0][sub] = 0
    _, labels = cv2.connectedComponents(window, connectivity=8)
    ids = set()
    for u, v in seeds:
        iu, iv = round(float(u)) - x0, round(float(v)) - y0
        if 0 <= iv < labels.shape[0] and 0 <= iu < labels.shape[1] and labels[iv, iu] > 0:
            ids.add(int(labels[iv, iu]))
    if not ids:
        return None
    rows = np.flatnonzero(np.isin(labels, list(ids)).any(axis=1))
    top_v = float(y0 + rows[0]) - 0.5  # the top edge of the highest row
    top = cam.back_project_depth(np.array([[uc, top_v]]), depth)[0]
    return float(top[2])


def _top_from_views(
    members: Sequence[Target],
    others: Sequence[Target],
    centre: np.ndarray,
    fruit_top: float,
    views: Views,
) -> float:
    """The cluster's top [m]: the matched fruit's, raised to what every view's mask shows."""
    segs, rig = views
    tops = [
        z
        for c, seg in enumerate(segs)
        if (z := _top_in_view(seg, c, rig, members, others, centre)) is not None
    ]
    if len(tops) < 2:
        return fruit_top
    return float(np.clip(min(tops), fruit_top, fruit_top + TOP_MAX_RAISE_M))


def litchi_targets(
    targets: Sequence[Target], plant: PlantConfig, views: Views | None = None
) -> list[HarvestTarget]:
    """Fruit grouped into clusters; the twig is cut above the cluster's highest fruit.

    With `views` (each camera's segmentation, and the rig), the top is raised to the highest
    fruit pixels of the cluster's blob in the fruit masks (see TOP_REACH_M).
    """
    if not targets:
        return []
    pts = np.array([t.position for t in targets], dtype=float)
    labels = (
        fcluster(linkage(pts, method="single"), CLUSTER_LINK_M, criterion="distance")
        if len(pts) > 1
        else np.ones(1, dtype=int)
    )
    r = float(np.mean(plant.bloom_radius_m))
    out = []
    for label in sorted(set(labels.tolist())):
        idx = np.flatnonzero(labels == label)
        members = pts[idx]
        centre = members.mean(axis=0)
        fruit_top = members[:, 2].max() + r
        if views is not None:
            fruit_top = _top_from_views(
                [targets[int(i)] for i in idx],
                [targets[int(i)] for i in np.flatnonzero(labels != label)],
                centre,
                fruit_top,
                views,
            )
        # Rachis top 12 mm above the highest fruit's top, the cut 4 cm above (litchi.py).
        top = fruit_top + 0.012
        cut = np.array([centre[0], centre[1], top + CUT_ABOVE_CLUSTER_M + LITCHI_AIM_UP_M])
        cams = sorted({c for i in idx for c in targets[int(i)].cameras})
        out.append(
            HarvestTarget(
                position=_vec(centre),
                cut=_vec(cut),
                members=tuple(int(i) for i in idx),
                cameras=tuple(cams),
                reprojection_error_px=max(
                    float(targets[int(i)].reprojection_error_px) for i in idx
                ),
            )
        )
    return out


def deeper(t: HarvestTarget, origin: Sequence[float], by: float) -> HarvestTarget:
    """The target with its cut point moved `by` [m] horizontally away from `origin`."""
    cut = np.array(t.cut)
    away = (cut - np.asarray(origin, dtype=float)) * np.array([1.0, 1.0, 0.0])
    norm = float(np.linalg.norm(away))
    if norm < 1e-6:
        return t
    return replace(t, cut=_vec(cut + by * away / norm))


def harvest_targets(
    targets: Sequence[Target],
    crop: str,
    plant: PlantConfig,
    harvester_xyz: Sequence[float],
    views: Views | None = None,
    images: Sequence[U8Array] | None = None,
    depth_bias_m: float | None = None,
) -> list[HarvestTarget]:
    """Harvest targets of a crop from the vision pipeline's targets.

    Args:
        targets: The vision pipeline's targets (world frame).
        crop: "rose" or "litchi".
        plant: The scenario's plant section (nominal bloom size: the harvester's prior).
        harvester_xyz: Where the arm base stands (world frame) [m].
        views: The segmentations the targets came from and the rig (litchi: the cluster's
            top from the fruit masks); None: from the targets alone.
        images: With `views`, the images (BGR) they were segmented from (rose: the cut point
            on the stem the images show).
        depth_bias_m: How much deeper than the seen unit to aim the cut [m]; None: the crop's
            (`DEPTH_BIAS_M`).
    """
    bias = DEPTH_BIAS_M[crop] if depth_bias_m is None else depth_bias_m
    if crop == "rose":
        units = rose_targets(targets, plant, views, images)
    else:
        units = litchi_targets(targets, plant, views)
    # A cut point placed on the seen stem needs no allowance for the stem hidden behind.
    return [t if t.stem else deeper(t, harvester_xyz, bias) for t in units]
