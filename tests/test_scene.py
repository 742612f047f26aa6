"""The procedural scene: plants, arm, welds (stems), rig export, truth, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from sim.render import SceneRenderer, camera_from_model
from sim.scenario import default_scenario, load_scenario, scenario_from_dict
from sim.scene import ARM_PREFIX, build_scene
from sim.snapshot import settle, take_snapshot, write_snapshot
from sim.truth import in_frame_fractions, isolated_segmentation, target_geoms
from vision.camera import Rig

CROPS = ("rose", "litchi")


@pytest.mark.parametrize("crop", CROPS)
@pytest.mark.parametrize("seed", range(6))
def test_scene_builds_and_compiles(crop: str, seed: int) -> None:
    scenario = default_scenario(crop)
    scene = build_scene(scenario, seed)
    model = scene.compile()
    assert len(scene.bloom_bodies) == scenario.plant.blooms
    # One weld per harvestable unit, each joining the plant to that unit at its cut point.
    assert len(scene.welds) == len(scene.bloom_bodies)
    for weld, body in zip(scene.welds, scene.bloom_bodies, strict=True):
        eq = model.equality(weld)
        assert eq.type[0] == mujoco.mjtEq.mjEQ_WELD
        assert model.body(int(eq.obj2id[0])).name == body
        assert model.body(int(eq.obj1id[0])).name == "plant"
    # Rose blooms and litchi fruit lie in the scenario's height band (before settling).
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lo, hi = scenario.plant.bloom_height_m
    z = np.array([data.body(b).xpos[2] for b in scene.bloom_bodies])
    assert np.all(z > lo - 0.1) and np.all(z < hi + 0.1)


def test_arm_has_four_dof_and_a_clipper() -> None:
    model = build_scene(default_scenario("rose"), 0).compile()
    arm_joints = [
        model.joint(j).name
        for j in range(model.njnt)
        if model.joint(j).name.startswith(ARM_PREFIX)
        and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    ]
    assert arm_joints == [
        f"{ARM_PREFIX}{n}" for n in ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")
    ]
    actuators = [model.actuator(a).name for a in range(model.nu)]
    assert actuators == [
        f"{ARM_PREFIX}{n}"
        for n in ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "clipper")
    ]
    assert model.site(f"{ARM_PREFIX}cut_point").id >= 0
    for j in arm_joints:  # every arm joint is limited
        assert model.jnt_limited[model.joint(j).id]


def test_the_scenario_sets_the_clippers_drive_and_pads() -> None:
    """`[clipper]`: each jaw's force limit and the pads' friction reach the compiled model;
    the defaults are the arm file's."""

    def compiled(clipper: dict) -> tuple[np.ndarray, np.ndarray]:
        model = build_scene(scenario_from_dict({"clipper": clipper}), 0).compile()
        drive = model.actuator(f"{ARM_PREFIX}clipper").forcerange
        pad = model.geom(f"{ARM_PREFIX}pad_left").friction
        return drive, pad

    drive, pad = compiled({})
    assert drive.tolist() == [-16.0, 16.0] and pad.tolist() == [1.2, 0.02, 0.001]  # arm.xml
    drive, pad = compiled({"grip_force_n": 3.0, "pad_friction": 0.7})
    assert drive.tolist() == [-6.0, 6.0] and pad.tolist() == [0.7, 0.02, 0.001]


@pytest.mark.parametrize("crop", CROPS)
def test_releasing_one_weld_drops_only_that_bloom(crop: str) -> None:
    scene = build_scene(default_scenario(crop), 1)
    model = scene.compile()
    data = mujoco.MjData(model)
    settle(model, data, 0.2)
    before = np.array([data.body(b).xpos.copy() for b in scene.bloom_bodies])
    cut = 2
    data.eq_active[model.equality(scene.welds[cut]).id] = False
    settle(model, data, 0.4)
    after = np.array([data.body(b).xpos.copy() for b in scene.bloom_bodies])
    moved = np.linalg.norm(after - before, axis=1)
    assert before[cut, 2] - after[cut, 2] > 0.2  # it falls (free fall: 0.78 m in 0.4 s)
    assert np.delete(moved, cut).max() < 1e-3  # the others stay on their stems


@pytest.mark.parametrize("name", ["rose_default", "litchi_default", "rose_dense", "rose_multicam"])
def test_every_scene_steps_one_second_under_random_controls(name: str) -> None:
    scene = build_scene(load_scenario(name), 3)
    model = scene.compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange.T
    for step in range(round(1.0 / model.opt.timestep)):
        if step % 50 == 0:
            data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    warnings = {mujoco.mjtWarning(i).name: int(w) for i, w in enumerate(data.warning.number) if w}
    assert not warnings


def _isolated_centroid(
    renderer: SceneRenderer, data: mujoco.MjData, camera: str, ids: np.ndarray
) -> np.ndarray | None:
    """Centroid [u, v] of the geoms `ids` rendered alone, None if cut by the image border."""
    seg = isolated_segmentation(renderer, data, camera, ids)
    v, u = np.nonzero(np.isin(seg, ids))
    if u.size < 20 or u.min() == 0 or v.min() == 0:
        return None
    if u.max() == renderer.width - 1 or v.max() == renderer.height - 1:
        return None
    return np.array([u.mean(), v.mean()])


@pytest.mark.parametrize("crop", CROPS)
def test_true_centres_project_onto_segmentation_centroids(crop: str, tmp_path: Path) -> None:
    """rig.json (derived from the MuJoCo cameras) maps truth.json onto what is rendered."""
    snap = take_snapshot(default_scenario(crop), 2, overview=False, truth=False)
    write_snapshot(snap, tmp_path)
    rig = Rig.load(tmp_path / "rig.json")
    truth = json.loads((tmp_path / "truth.json").read_text())["blooms"]
    model, data = snap.model, snap.data
    groups = target_geoms(model, snap.scene)
    errors = []
    with SceneRenderer(model, rig[0].width, rig[0].height) as renderer:
        for c, cam in enumerate(snap.scene.rig_cameras):
            for record, ids in zip(truth, groups, strict=True):
                if crop == "rose":  # a bloom's centre
                    targets = [(np.array(record["position"]), ids)]
                else:  # a cluster's fruit: each fruit's centre (fruit_positions)
                    targets = [
                        (np.array(p), np.array([g]))
                        for p, g in zip(record["fruit_positions"], ids, strict=True)
                    ]
                for centre, gids in targets:
                    seen = _isolated_centroid(renderer, data, cam, gids)
                    if seen is not None:
                        errors.append(np.linalg.norm(rig[c].project(centre[None])[0] - seen))
    assert len(errors) >= 10
    assert max(errors) <= 1.5, f"max {max(errors):.2f} px over {len(errors)} projections"


def test_rig_json_matches_the_scenario(tmp_path: Path) -> None:
    scenario = scenario_from_dict({"cameras": {"baseline_mm": 150.0, "width": 320, "height": 240}})
    snap = take_snapshot(scenario, 0, overview=False, truth=False)
    write_snapshot(snap, tmp_path)
    rig = Rig.load(tmp_path / "rig.json")
    assert rig.names == ("left", "right")
    assert np.linalg.norm(rig[0].centre - rig[1].centre) == pytest.approx(0.150, abs=1e-6)
    fy = 0.5 * 240 / np.tan(np.deg2rad(scenario.cameras.fovy_deg) / 2)
    assert rig[0].K[1, 1] == pytest.approx(fy, rel=1e-6)
    assert (rig[0].width, rig[0].height) == (320, 240)
    # The scene file stands alone: MuJoCo loads it from disk.
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "scene.xml"))
    assert model.ncam == snap.model.ncam


def test_multicam_rig_has_layers() -> None:
    snap = take_snapshot(load_scenario("rose_multicam"), 0, overview=False, truth=False)
    centres = np.array([cam.centre for cam in snap.rig.cameras])
    assert len(centres) == 4
    assert len(np.unique(np.round(centres[:, 2], 4))) == 2  # two layers in height


def test_same_seed_same_files(tmp_path: Path) -> None:
    scenario = scenario_from_dict({"cameras": {"width": 320, "height": 240}})
    paths = []
    for k, seed in enumerate((4, 4, 5)):
        out = tmp_path / str(k)
        write_snapshot(take_snapshot(scenario, seed, overview=False), out)
        paths.append(out)
    for name in ("scene.xml", "rig.json", "truth.json", "left.png", "right.png"):
        assert (paths[0] / name).read_bytes() == (paths[1] / name).read_bytes(), name
    assert (paths[0] / "truth.json").read_bytes() != (paths[2] / "truth.json").read_bytes()
    truth = json.loads((paths[0] / "truth.json").read_text())
    for record in truth["blooms"]:
        assert set(record) >= {"id", "body", "position", "cut_point", "radius", "visible"}
        assert len(record["visible"]) == 2
        assert all(0.0 <= v <= 1.0 for v in record["visible"])


def test_leaves_occlude_blooms() -> None:
    """Dense foliage really hides blooms: rose_dense sees less of them than a leafless shrub."""
    dense = take_snapshot(load_scenario("rose_dense"), 0, overview=False)
    bare = take_snapshot(
        scenario_from_dict({"name": "bare", "plant": {"blooms": 16, "leaves": 0}}),
        0,
        overview=False,
    )
    mean_visible = [np.mean([np.mean(t.visible) for t in s.truth]) for s in (dense, bare)]
    assert mean_visible[0] < mean_visible[1] - 0.15


def test_a_bloom_the_image_border_cuts_is_only_partly_visible() -> None:
    """The truth's visible fraction counts the part of a bloom beyond the image as unseen: a
    bloom centred on the border is about half in the image, one beyond it not at all."""
    w, h = 320, 240
    scenario = scenario_from_dict({"cameras": {"width": w, "height": h}, "plant": {"leaves": 0}})
    scene = build_scene(scenario, 0)
    model = scene.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = scene.rig_cameras[0]
    cid = model.camera(cam).id
    group = target_geoms(model, scene)[:1]
    c = camera_from_model(model, data, cam, w, h)
    x_cam = c.R @ data.body(scene.bloom_bodies[0]).xpos + c.t
    base = model.cam_pos[cid].copy()

    def in_frame_at(u: float, renderer: SceneRenderer) -> float:
        # slide the camera in its image plane until the bloom centre projects to (u, cy)
        x_to = (u - c.K[0, 2]) / c.K[0, 0] * x_cam[2]
        model.cam_pos[cid] = base + c.R[0] * (x_cam[0] - x_to) + c.R[1] * x_cam[1]
        mujoco.mj_forward(model, data)
        return float(in_frame_fractions(renderer, data, cam, group)[0])

    with SceneRenderer(model, w, h) as renderer:
        inside, border, beyond = (in_frame_at(u, renderer) for u in (c.K[0, 2], -0.5, -150.0))
    assert inside == 1.0
    assert 0.35 < border < 0.65
    assert beyond == 0.0
    assert model.cam_fovy[cid] == pytest.approx(scenario.cameras.fovy_deg)  # restored
