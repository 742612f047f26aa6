"""Vision targets -> harvest targets (sim.targets), on synthetic fruit targets."""

from __future__ import annotations

import numpy as np

from sim.plants.litchi import CUT_ABOVE_CLUSTER_M
from sim.scenario import PlantConfig, load_scenario
from sim.targets import CLUSTER_LINK_M, litchi_targets
from vision.pipeline import Target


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
