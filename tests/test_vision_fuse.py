"""Fusing the targets of a rig's stereo pairs and the multi-camera matcher (vision.fuse)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.vision_score import score_scene
from vision.camera import Rig, look_at
from vision.fuse import along_rows, fuse_targets, stereo_pairs
from vision.synthetic import line_rig
from vision.target import Target


def _layers() -> Rig:
    """Two layers of two cameras, 100 mm apart in a layer, the layers 120 mm apart (as in
    scenarios/rose_multicam.toml): cam0 cam1 above cam2 cam3."""
    centres = [(-0.05, 0.0, 0.06), (0.05, 0.0, 0.06), (-0.05, 0.0, -0.06), (0.05, 0.0, -0.06)]
    return Rig(
        tuple(look_at(f"cam{k}", c, np.add(c, (0.0, 1.0, 0.0))) for k, c in enumerate(centres))
    )


def _seen_by(rig: Rig, X: np.ndarray, cams: tuple[int, ...]) -> Target:
    pix = np.array([rig.cameras[c].project(X[None])[0] for c in cams])
    return Target(np.asarray(X, float), cams, pix, 0.0)


def test_stereo_pairs_are_the_nearest_cameras_until_each_is_in_one() -> None:
    assert stereo_pairs(_layers()) == [(0, 1), (2, 3)]
    assert stereo_pairs(line_rig(3)) == [(0, 1), (1, 2)]
    assert stereo_pairs(line_rig(2)) == [(0, 1)]


def test_a_bloom_is_placed_by_the_pairs_along_the_image_rows_when_they_found_it() -> None:
    rig = _layers()
    assert along_rows(rig, (0, 1)) and along_rows(rig, (2, 3))
    assert not along_rows(rig, (0, 2)) and not along_rows(rig, (1, 3))
    a = np.array([0.0, 0.8, 0.0])
    dx = np.array([0.006, 0.0, 0.0])
    rows, column, multi = [_seen_by(rig, a, (0, 1))], [_seen_by(rig, a + dx, (0, 2))], []
    ranked = fuse_targets(rig, [rows, column, multi], rank=[0, 1, 2])
    assert len(ranked) == 1
    np.testing.assert_allclose(ranked[0].position, a, atol=1e-9)
    np.testing.assert_allclose(fuse_targets(rig, [rows, column, multi])[0].position, a + dx / 2)
    with pytest.raises(ValueError, match="ranks"):
        fuse_targets(rig, [rows, column, multi], rank=[0, 1])


def test_fusing_keeps_each_bloom_once_and_every_bloom_any_source_found() -> None:
    rig = _layers()
    a, b, c = np.array([0.0, 0.8, 0.0]), np.array([0.2, 0.9, 0.1]), np.array([-0.2, 0.7, 0.0])
    dx, dy = np.array([0.004, 0.0, 0.0]), np.array([0.0, 0.01, 0.0])
    top = [_seen_by(rig, a + dx, (0, 1)), _seen_by(rig, b, (0, 1))]
    bottom = [_seen_by(rig, a - dx, (2, 3))]
    multi = [_seen_by(rig, a + dy, (0, 1, 2, 3)), _seen_by(rig, c, (0, 1, 2, 3))]
    fused = fuse_targets(rig, [top, bottom, multi])
    assert len(fused) == 3
    pos = np.array([f.position for f in fused])
    # bloom a: the pairs' mean (they place blooms better than the multi-camera matcher)
    near_a = fused[int(np.argmin(np.linalg.norm(pos - a, axis=1)))]
    np.testing.assert_allclose(near_a.position, a, atol=1e-9)
    assert near_a.cameras == (0, 1, 2, 3)
    assert near_a.reprojection_error_px > 0
    # b (one pair only) and c (the multi-camera matcher only) are kept where they were found
    assert np.linalg.norm(pos - b, axis=1).min() < 1e-9
    assert np.linalg.norm(pos - c, axis=1).min() < 1e-9


def test_a_target_on_the_rays_of_a_better_found_bloom_at_another_depth_is_dropped() -> None:
    rig = _layers()
    a = np.array([0.0, 0.8, 0.0])
    # the top pair matched the bloom 5 cm too deep: on camera 0's ray through a, nearly on 1's
    ray = a - rig.cameras[0].centre
    wrong = a + 0.05 * ray / np.linalg.norm(ray)
    top = [_seen_by(rig, wrong, (0, 1))]
    bottom = [_seen_by(rig, a, (2, 3))]
    multi = [_seen_by(rig, a, (0, 1, 2, 3))]
    fused = fuse_targets(rig, [top, bottom, multi])
    assert len(fused) == 1
    np.testing.assert_allclose(fused[0].position, a, atol=1e-9)
    # with no second source for the right depth, it is one against one: both stay
    assert len(fuse_targets(rig, [top, bottom, []])) == 2


@pytest.mark.slow
def test_four_cameras_find_more_blooms_than_their_stereo_pair() -> None:
    from sim.scenario import load_scenario
    from sim.snapshot import take_snapshot
    from vision.pipeline import run_pipeline

    scenario = load_scenario("rose_multicam")
    found = {"pair": 0, "multi": 0, "fused": 0}
    for seed in (0, 1):
        snap = take_snapshot(scenario, seed, overview=False)
        images, rig = snap.rig_images_bgr(), snap.rig
        truth = [t.to_dict() for t in snap.truth]
        runs = {
            "pair": run_pipeline(images[:2], rig.subset([0, 1]), "rose"),
            "multi": run_pipeline(images, rig, "rose", "multi"),
            "fused": run_pipeline(images, rig, "rose"),  # the default for 3+ cameras
        }
        for k, loc in runs.items():
            s = score_scene(np.array([t.position for t in loc.targets]), truth, "rose")
            found[k] += s["true"] - s["duplicates"]
            if k == "fused":
                assert s["false"] <= 1, s
    assert found["fused"] > max(found["pair"], found["multi"]), found


@pytest.mark.slow
def test_every_camera_added_finds_as_many_blooms_or_more_up_to_six() -> None:
    """rose_multicam6, nested subsets of the same renders (docs/vision.md, "Five and six
    cameras"): the top pair, then the second layer's two, then the third camera of each layer."""
    from sim.scenario import load_scenario
    from sim.snapshot import take_snapshot
    from vision.pipeline import run_pipeline

    subsets = ([0, 1], [0, 1, 3, 4], [0, 1, 2, 3, 4, 5])
    found = [0, 0, 0]
    for seed in (0, 1):
        snap = take_snapshot(load_scenario("rose_multicam6"), seed, overview=False)
        images, rig = snap.rig_images_bgr(), snap.rig
        truth = [t.to_dict() for t in snap.truth]
        for i, cams in enumerate(subsets):
            loc = run_pipeline([images[c] for c in cams], rig.subset(cams), "rose")
            s = score_scene(np.array([t.position for t in loc.targets]), truth, "rose")
            found[i] += s["true"] - s["duplicates"]
    assert found[0] < found[1] <= found[2], found
