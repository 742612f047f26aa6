"""Vision targets -> harvest targets (sim.targets), on synthetic fruit targets."""

from __future__ import annotations

import numpy as np

from sim.plants.litchi import CUT_ABOVE_CLUSTER_M
from sim.scenario import PlantConfig, load_scenario
from sim.targets import CLUSTER_LINK_M, litchi_targets
from vision.camera import Rig
from vision.pipeline import Target
from vision.segment import Region, Segmentation
from vision.synthetic import line_rig


def _fruit(*points: tuple[float, float, float]) -> list[Target]:
    return [Target(np.array(p), (0, 1), np.zeros((2, 2)), 0.5) for p in points]


def _plant() -> PlantConfig:
    return load_scenario("litchi_default").plant


def test_fruit_found_either_side_of_a_hidden_one_are_one_cluster() -> None:
    # a cluster whose middle fruit (r ~ 16 mm) went unmatched: the two found lie ~2 diameters
    # (64 mm) apart, and the cluster's cut point is above the higher of them
    got = litchi_targets(_fruit((0.6, 0.0, 1.0), (0.6, 0.03, 0.943)), _plant())
    assert len(got) == 1
    assert got[0].members == (0, 1)
    r = float(np.mean(_plant().bloom_radius_m))
    assert np.isclose(got[0].cut[2], 1.0 + r + 0.012 + CUT_ABOVE_CLUSTER_M)
    assert np.allclose(got[0].cut[:2], (0.6, 0.015))


def test_neighbouring_clusters_stay_apart() -> None:
    # two clusters at the scenario's minimum spacing (13 cm), their facing fruit ~9 cm apart
    assert CLUSTER_LINK_M < 0.09
    left = [(0.6, -0.065, 1.0), (0.6, -0.045, 0.97), (0.61, -0.08, 0.97)]
    right = [(0.6, 0.065, 1.0), (0.6, 0.045, 0.97), (0.59, 0.08, 0.97)]
    got = litchi_targets(_fruit(*left, *right), _plant())
    assert sorted(t.members for t in got) == [(0, 1, 2), (3, 4, 5)]


def _disc_views(rig: Rig, discs: list[tuple[np.ndarray, float]]) -> list[Segmentation]:
    """Per camera: one region per fruit disc (nearer discs cover farther ones)."""
    segs = []
    for cam in rig.cameras:
        owner = np.full((cam.height, cam.width), -1)
        order = sorted(range(len(discs)), key=lambda k: -float(cam.depth(discs[k][0][None])[0]))
        vv, uu = np.mgrid[0 : cam.height, 0 : cam.width]
        for k in order:
            c, r = discs[k]
            (u, v), z = cam.project(c[None])[0], float(cam.depth(c[None])[0])
            owner[(uu - u) ** 2 + (vv - v) ** 2 <= (r * cam.K[0, 0] / z) ** 2] = k
        regions = []
        for k in range(len(discs)):
            ys, xs = np.nonzero(owner == k)
            x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
            regions.append(
                Region(
                    centroid=np.array([xs.mean(), ys.mean()]),
                    bbox=(int(x0), int(y0), int(x1), int(y1)),
                    area=len(xs),
                    mask=(owner[y0:y1, x0:x1] == k),
                    radius=float(np.sqrt(len(xs) / np.pi)),
                )
            )
        segs.append(Segmentation(tuple(regions), ((owner >= 0) * 255).astype(np.uint8)))
    return segs


def _seen(rig: Rig, *points: np.ndarray) -> list[Target]:
    return [
        Target(p, (0, 1), np.vstack([c.project(p[None])[0] for c in rig.cameras]), 0.1)
        for p in points
    ]


def test_the_views_raise_the_top_to_an_unmatched_fruit_above() -> None:
    # camera rig looking along +y; a cluster of three fruit 1 m away whose top one no camera
    # matched: its pixels join the matched fruit's in both fruit masks
    rig = line_rig(2, baseline=0.1)
    r = 0.016
    low, mid, top = (np.array([0.0, 1.0, z]) for z in (-0.03, 0.0, 0.03))
    segs = _disc_views(rig, [(low, r), (mid, r), (top, r)])
    plant = _plant()
    plain = litchi_targets(_seen(rig, low, mid), plant)
    seen = litchi_targets(_seen(rig, low, mid), plant, (segs, rig))
    assert len(plain) == len(seen) == 1
    prior_r = float(np.mean(plant.bloom_radius_m))
    assert np.isclose(plain[0].cut[2], 0.0 + prior_r + 0.012 + CUT_ABOVE_CLUSTER_M)
    # the top fruit's upper edge (0.03 + r), within about a pixel (1.25 mm at 1 m)
    assert abs(seen[0].cut[2] - (0.03 + r + 0.012 + CUT_ABOVE_CLUSTER_M)) < 0.002
    assert np.allclose(seen[0].cut[:2], plain[0].cut[:2])


def test_another_clusters_fruit_above_in_the_image_does_not_raise_the_top() -> None:
    # a second cluster 15 cm nearer the cameras overlaps this one's top in the image; its
    # matched fruit's regions are not this cluster's
    rig = line_rig(2, baseline=0.1)
    r = 0.016
    low, mid = np.array([0.0, 1.0, -0.03]), np.array([0.0, 1.0, 0.0])
    front = np.array([0.0, 0.85, 0.026])
    segs = _disc_views(rig, [(low, r), (mid, r), (front, r)])
    got = litchi_targets(_seen(rig, low, mid, front), _plant(), (segs, rig))
    assert sorted(t.members for t in got) == [(0, 1), (2,)]
    ours = next(t for t in got if t.members == (0, 1))
    prior_r = float(np.mean(_plant().bloom_radius_m))
    # the mid fruit's own upper edge, within about a pixel; the front fruit's reaches 5 cm higher
    assert abs(ours.cut[2] - (0.0 + prior_r + 0.012 + CUT_ABOVE_CLUSTER_M)) < 0.0015
