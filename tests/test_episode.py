"""The harvest episode: physical cutting and holding, scoring, determinism, result.json."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robot import HarvestPlan, plan_harvest
from sim import episode as E  # noqa: N812
from sim.cli import main
from sim.results import FAILURES
from sim.scenario import scenario_from_dict
from sim.strategy import PROBE_STEPS_M
from sim.targets import HarvestTarget
from sim.truth import scene_truth

SMALL = {"plant": {"blooms": 3}, "episode": {"time_limit_s": 40.0}}


def _world(
    seed: int = 0, crop: str = "rose", sections: dict | None = None, **plant: float
) -> tuple[E._World, list]:
    """A small scene's world; `sections` adds scenario tables (e.g. {"clipper": {...}})."""
    scenario = scenario_from_dict(
        {**SMALL, "crop": crop, "plant": {**SMALL["plant"], **plant}, **(sections or {})}
    )
    w = E._setup(scenario, seed, video=False)
    return w, scene_truth(w.model, w.data, w.scene, None)


def _plan(w: E._World, cut_world: np.ndarray) -> HarvestPlan:
    """The harvest plan of one cut point (world frame), from where the arm stands."""
    return plan_harvest(
        w.arm,
        w.q(),
        w.to_arm(cut_world),
        E._drop_position(w),
        clipper_start=float(w.data.ctrl[w.clipper_act]),
        config=w.strategy.first,
    )


def _run_plan(w: E._World, cut_world: np.ndarray) -> tuple[list[int], int]:
    """Plan and execute one harvest; the stems cut and the regrips the encoders asked for."""
    plan = _plan(w, cut_world)
    cuts, finished, regrips = E._execute(w, plan, E._drop_position(w), w.strategy.first, 1e9)
    assert finished
    return cuts + E._hold(w, 0.6), regrips


def _nearest(truth: list) -> int:
    """The unit nearest the harvester: no other stem stands between the jaws and its stem."""
    return min(range(len(truth)), key=lambda k: np.hypot(*truth[k].cut_point[:2]))


def test_closing_on_air_cuts_nothing() -> None:
    w, _ = _world()
    try:
        for _ in range(300):  # close the open clipper where it is parked, over the bin
            w.data.ctrl[w.clipper_act] = w.arm.clipper.closed
            E._step(w, [])
        assert all(w.data.eq_active[w.cutter.weld])
        assert w.data.qpos[w.cutter.jaw_qpos].sum() < 0.002  # the jaws did close
    finally:
        w.renderer.close()


def test_jaws_on_a_stem_cut_it_and_friction_carries_the_bloom_to_the_bin() -> None:
    """Driven to the true cut point (a physics test: the controller never sees the truth)."""
    w, truth = _world()
    try:
        i = _nearest(truth)
        cuts, regrips = _run_plan(w, np.array(truth[i].cut_point))
        assert cuts == [i]  # only that stem, and it is cut
        assert regrips == 0  # the encoders read a stem between the jaws at once
        assert not w.data.eq_active[w.cutter.weld[i]]
        others = [k for k in range(len(truth)) if k != i]
        assert all(w.data.eq_active[w.cutter.weld[k]] for k in others)
        bloom = w.data.body(w.scene.bloom_bodies[i]).xpos.copy()
        assert E._in_bin(w.model, w.data, bloom)
        # No weld or attachment to the clipper exists: only contacts carried it.
        arm_bodies = {b for b in range(w.model.nbody) if w.model.body(b).name.startswith("arm/")}
        for e in range(w.model.neq):
            if w.data.eq_active[e] and w.model.eq_type[e] == mujoco.mjtEq.mjEQ_WELD:
                assert {int(w.model.eq_obj1id[e]), int(w.model.eq_obj2id[e])}.isdisjoint(arm_bodies)
    finally:
        w.renderer.close()


def test_a_drive_too_weak_to_close_on_the_stem_cuts_nothing() -> None:
    """The same close with a clipper drive of 2 N a jaw (`[clipper] grip_force_n`, instead of
    8 N): the pads do not squeeze the stem past the cut rule's closure, nothing is cut, and the
    encoders, reading the jaws wide, ask for the regrips."""
    w, truth = _world(sections={"clipper": {"grip_force_n": 2.0}})
    try:
        i = _nearest(truth)
        cuts, regrips = _run_plan(w, np.array(truth[i].cut_point))
        assert cuts == []
        assert regrips == 2
        assert all(w.data.eq_active[w.cutter.weld])
    finally:
        w.renderer.close()


@pytest.mark.parametrize(("pad_friction", "held"), [(1.2, True), (0.005, False)])
def test_only_the_pads_friction_holds_the_bloom_on_the_carry(
    pad_friction: float, held: bool
) -> None:
    """Cut at the true cut point, carried to the bin with the jaws still closed: rubber pads
    (`[clipper] pad_friction` 1.2, the default) hold the bloom in the jaws; near-frictionless
    ones let its stub slide out and the bloom falls on the way."""
    w, truth = _world(sections={"clipper": {"pad_friction": pad_friction}})
    try:
        i = _nearest(truth)
        plan = _plan(w, np.array(truth[i].cut_point))
        assert plan.segments[-1].label == "open"
        cuts: list[int] = []
        for seg in plan.segments[:-1]:  # all but the opening over the bin
            E._follow(w, seg.trajectory, seg.trajectory.q[:, 4], 1e9, cuts)
        assert cuts == [i]
        site = w.data.site(f"{E.ARM_PREFIX}cut_point").xpos
        gap = np.linalg.norm(w.data.body(w.scene.bloom_bodies[i]).xpos - site)
        assert (gap < 0.1) == held
    finally:
        w.renderer.close()


def test_a_bloom_on_a_bending_cane_is_cut_and_carried_to_the_bin() -> None:
    """Flexible canes (docs/scene.md): the plant that holds the stem can move; the cut, the
    carry and the drop work as on the fixed shrub, and the cane is not dragged along."""
    w, truth = _world(cane_stiffness_nm_per_rad=10.0)
    try:
        i = _nearest(truth)
        part = w.scene.plant.blooms[i].part
        assert part > 0  # the bloom grows from a cane that can bend
        cane = w.model.body(f"cane_{part}").id
        cuts, _ = _run_plan(w, np.array(truth[i].cut_point))
        assert cuts == [i]
        assert E._in_bin(w.model, w.data, w.data.body(w.scene.bloom_bodies[i]).xpos.copy())
        # relieved of the bloom's weight its spring turns it up a little (0.2 deg measured)
        turned = 2.0 * np.arccos(min(1.0, abs(float(w.data.xquat[cane][0]))))
        assert np.deg2rad(0.02) < turned < np.deg2rad(1.0)
    finally:
        w.renderer.close()


def test_a_cut_point_off_the_stem_misses() -> None:
    w, truth = _world()
    try:
        i = 0
        off = np.array(truth[i].cut_point) + np.array([0.0, 0.0, 0.12])  # in the flower head
        cuts, _ = _run_plan(w, off)
        assert i not in cuts
        assert w.data.eq_active[w.cutter.weld[i]]
    finally:
        w.renderer.close()


def test_jaws_shut_on_nothing_reach_deeper_and_cut() -> None:
    """Aimed 3.5 cm short of the stem: the encoders read the jaws shut, a regrip reaches it."""
    w, truth = _world()
    try:
        i = _nearest(truth)
        cut = np.array(truth[i].cut_point)
        toward_arm = -cut * np.array([1.0, 1.0, 0.0]) / np.hypot(*cut[:2])  # arm base at origin
        cuts, regrips = _run_plan(w, cut + 0.035 * toward_arm)
        assert regrips >= 1
        assert cuts == [i]
    finally:
        w.renderer.close()


def _twig_in_the_throat(harvester: dict | None = None) -> tuple[list[int], int, bool]:
    """A litchi cluster aimed 3 cm past its twig: the stems cut, the regrips, whether the
    cluster lies in the bin."""
    w, truth = _world(crop="litchi", sections={"harvester": harvester or {}})
    try:
        i = _nearest(truth)
        cut = np.array(truth[i].cut_point)
        away = cut * np.array([1.0, 1.0, 0.0]) / np.hypot(*cut[:2])  # arm base at origin
        cuts, regrips = _run_plan(w, cut + 0.03 * away)
        in_bin = E._in_bin(w.model, w.data, w.data.body(w.scene.bloom_bodies[i]).xpos.copy())
        return [c - i for c in cuts], regrips, in_bin
    finally:
        w.renderer.close()


def test_a_litchi_twig_in_the_throat_is_closed_on_nearer_and_cut() -> None:
    """Aimed 3 cm past the twig: it ends in the throat behind the pads, the jaws shut on nothing,
    and the litchi probe closes nearer, on it."""
    cuts, regrips, in_bin = _twig_in_the_throat()
    assert regrips == 1  # the first probe found it (probing deeper pushed it further in)
    assert cuts == [0]  # (offsets from the unit's index: its stem alone)
    assert in_bin  # held between the pads, not in the throat


def test_the_scenario_sets_the_regrips() -> None:
    """The same close with no regrip allowed (`[harvester] max_regrips = 0`): the twig in the
    throat is cut there but not held, and the cluster falls short of the bin."""
    cuts, regrips, in_bin = _twig_in_the_throat({"max_regrips": 0})
    assert (cuts, regrips, in_bin) == ([0], 0, False)


def test_regrip_rules_from_the_clipper_encoders() -> None:
    rose = PROBE_STEPS_M["rose"][0]
    assert E._regrip_for(-0.004, -0.004, -0.004, rose) == {"advance_m": rose}  # shut
    # a litchi twig hangs free and mostly slips into the throat: the first probe is nearer
    litchi = PROBE_STEPS_M["litchi"]
    assert litchi[0] < 0 < litchi[0] + litchi[1]
    assert E._regrip_for(-0.004, -0.004, -0.004, litchi[0]) == {"advance_m": litchi[0]}
    assert E._regrip_for(0.0015, 0.010, -0.007, rose) is None  # a stem between the pads
    # Shut, but the left jaw was held 30 mm out while the right one swung across to it: the
    # stem stands on the left; come in again centred there, and deeper.
    how = E._regrip_for(-0.003, 0.030, -0.036, rose)
    assert how == {
        "advance_m": rose,
        "back_m": E.REGRIP_BACK_M,
        "lateral_m": pytest.approx(0.033),
    }
    # Stopped wide: the left pad on a stem 20 mm out, the right pad crossed over onto one
    # near the centre line; come in again centred on that one, opened halfway to the other.
    how = E._regrip_for(0.0085, 0.019, -0.002, rose)
    assert how is not None
    right_face = -(-0.002 + E.PAD_FACE_M)
    assert how["lateral_m"] == pytest.approx(right_face + E.STEM_RADIUS_M)
    left_centre = 0.019 + E.PAD_FACE_M - E.STEM_RADIUS_M
    assert how["opening_m"] == pytest.approx(0.5 * (left_centre - how["lateral_m"]))
    assert how["back_m"] > 0


def test_units_seen_before_stay_targets_until_tried() -> None:
    def target(x: float) -> HarvestTarget:
        return HarvestTarget((x, 0.0, 0.8), (x, 0.0, 0.75), (0,), (0, 1), 0.5)

    memory = [target(0.5), target(0.7)]
    fresh = [target(0.51)]  # the first unit seen again (1 cm off), the second not
    assert E._unseen(memory, fresh) == [target(0.7)]
    assert E._remember(memory, fresh) == [target(0.51), target(0.7)]  # the newest estimate
    assert E._unseen(memory, [target(0.51), target(0.72)]) == []


@pytest.fixture(scope="module")
def small_result(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("run")
    scenario = scenario_from_dict(SMALL)
    result = E.run_episode(scenario, 1, out=out)
    return result.to_dict(), out


def test_result_document(small_result: tuple[dict, Path]) -> None:
    doc, out = small_result
    assert set(doc) >= {"scenario", "seed", "blooms", "summary"}
    assert doc["seed"] == 1 and doc["scenario"]["plant"]["blooms"] == 3
    keys = {"id", "true_position", "estimated_position", "error_mm", "detected", "matched",
            "attempted", "cut", "in_bin", "failure", "cycle_time_s"}  # fmt: skip
    for b in doc["blooms"]:
        assert set(b) >= keys
        assert b["failure"] is None or b["failure"] in FAILURES
        assert (b["failure"] is None) == (b["cut"] and b["in_bin"])
    s = doc["summary"]
    assert s["total"] == 3
    assert s["success_rate"] == pytest.approx(s["harvested"] / s["total"])
    assert s["sim_time_s"] > 0 and s["wall_time_s"] > 0
    assert (out / "overlay_left.png").is_file() and (out / "overlay_right.png").is_file()


def test_same_seed_same_result(small_result: tuple[dict, Path]) -> None:
    doc, _ = small_result
    again = E.run_episode(scenario_from_dict(SMALL), 1).to_dict()
    doc = json.loads(json.dumps(doc))
    again = json.loads(json.dumps(again))
    assert again["blooms"] == doc["blooms"]
    assert again["scenario"] == doc["scenario"]
    summary = {k: v for k, v in again["summary"].items() if "wall" not in k}
    assert summary == {k: v for k, v in doc["summary"].items() if "wall" not in k}


def test_cli_run_set_changes_the_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`harvest run --set`: the episode is the changed scenario's, and the header says so."""
    out = tmp_path / "o"
    sets = ["plant.blooms=2", "episode.time_limit_s=4.0", "harvester.max_attempts=1"]
    assert main(["run", *(a for s in sets for a in ("--set", s)), "--out", str(out)]) == 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["summary"]["total"] == 2
    assert doc["scenario"]["harvester"]["max_attempts"] == 1
    assert f"rose_default seed 0 ({', '.join(sets)})" in capsys.readouterr().out


def test_cli_run_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[episode]\ntime_limit_s = -1\n", encoding="utf-8")
    assert main(["run", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "episode.time_limit_s" in err and "Traceback" not in err


def test_scripted_events_change_the_world_not_the_calibration() -> None:
    scenario = scenario_from_dict(
        {
            **SMALL,
            "events": [
                {"kind": "light", "time_s": 0.01, "intensity": 0.2},
                {"kind": "camera_shift", "time_s": 0.02, "camera": 1,
                 "translation_mm": [3.0, 0.0, 0.0], "rotation_deg": [0.0, 0.0, 1.0]},
            ],
        }
    )  # fmt: skip
    w = E._setup(scenario, 0, video=False)
    try:
        cam = w.model.camera(w.scene.rig_cameras[1]).id
        pos0, light0 = w.model.cam_pos[cam].copy(), w.model.light_diffuse[w.key_light].copy()
        rig0 = w.rig.to_dict()
        for _ in range(round(0.05 / w.model.opt.timestep)):
            E._step(w, [])
        assert np.linalg.norm(w.model.cam_pos[cam] - pos0) == pytest.approx(0.003, abs=1e-9)
        assert w.model.light_diffuse[w.key_light].max() < light0.max()
        assert w.rig.to_dict() == rig0  # the harvester still believes the old calibration
    finally:
        w.renderer.close()
