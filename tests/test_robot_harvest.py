"""Harvest motion primitives: the plan's geometry, its duration, and MuJoCo tracking of it."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from robot import (
    SEGMENTS,
    Arm,
    HarvestConfig,
    HarvestPlan,
    PlanningError,
    RobotError,
    approach_direction,
    order_targets,
    path_length,
    plan_carry,
    plan_harvest,
    plan_regrip,
    servo_ctrl,
    solve_ik,
)

#: The scene (sim/scene.py) mounts the arm at the world origin yawed -90 deg: world +x (the
#: plant) is the arm's +y, and the bin at world (0, -0.6, 0) is at the arm's (0.6, 0, 0).
DROP = np.array([0.6, 0.0, 0.55])
BLOOM = np.array([0.0, 0.65, 0.8])  # the middle of the scene's bloom region, arm frame
MAX_TRACKING_ERROR_M = 3e-3  # the issue: the cut point follows the approach within 3 mm
MAX_HARVEST_S = 5.0  # the issue: one bloom in <= 5 s of simulated time


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.load()


@pytest.fixture(scope="module")
def q_drop(arm: Arm) -> np.ndarray:
    return solve_ik(arm, DROP, 0.0, arm.home).q


@pytest.fixture(scope="module")
def plan(arm: Arm, q_drop: np.ndarray) -> HarvestPlan:
    return plan_harvest(arm, q_drop, BLOOM, DROP)


def test_segments_are_continuous_and_in_order(plan: HarvestPlan) -> None:
    assert tuple(s.label for s in plan.segments) == SEGMENTS
    for prev, nxt in itertools.pairwise(plan.segments):
        np.testing.assert_allclose(nxt.trajectory.q[0], prev.trajectory.q[-1], atol=1e-9)
    whole = plan.trajectory()
    assert whole.duration == pytest.approx(plan.duration)
    assert np.all(np.isfinite(whole.q)) and np.all(np.isfinite(whole.qd))


def test_one_bloom_takes_at_most_5_s(plan: HarvestPlan) -> None:
    assert 0.0 < plan.duration <= MAX_HARVEST_S


def test_approach_is_a_straight_line_with_the_clipper_open(arm: Arm, plan: HarvestPlan) -> None:
    approach = plan.segment("approach")
    points = np.array([arm.fk(q)[0] for q in approach.arm.q])
    np.testing.assert_allclose(points[-1], BLOOM, atol=1e-6)
    d = approach_direction(arm, BLOOM, plan.pitch)
    offsets = points - BLOOM
    along = offsets @ d
    np.testing.assert_allclose(offsets - np.outer(along, d), 0.0, atol=2e-6)  # on the line
    assert along[0] == pytest.approx(-HarvestConfig().precut_offset_m, abs=1e-6)
    assert np.all(np.diff(along) >= -1e-9)  # monotone toward the stem
    for q in approach.arm.q[:: max(1, len(approach.arm.q) // 20)]:
        assert arm.pitch(q) == pytest.approx(plan.pitch, abs=1e-5)
        assert arm.within_limits(q)
    assert np.all(approach.clipper == arm.clipper.open)


def test_clipper_closes_before_retract_and_opens_over_the_bin(arm: Arm, plan: HarvestPlan) -> None:
    close = plan.segment("close")
    assert close.clipper[0] == pytest.approx(arm.clipper.open)
    assert close.clipper[-1] == pytest.approx(arm.clipper.closed)
    assert np.array_equal(close.arm.q, np.broadcast_to(plan.q_cut, close.arm.q.shape))  # still
    for label in ("retract", "to_bin"):
        assert np.all(plan.segment(label).clipper == arm.clipper.closed)
    opened = plan.segment("open")
    assert opened.clipper[-1] == pytest.approx(arm.clipper.open)
    np.testing.assert_allclose(arm.fk(plan.q_drop)[0], DROP, atol=1e-4)
    np.testing.assert_allclose(
        arm.fk(plan.segment("retract").arm.q[-1])[0],
        BLOOM - 0.08 * approach_direction(arm, BLOOM, plan.pitch),
        atol=1e-6,
    )


def test_a_regrip_backs_off_narrows_and_closes_deeper(arm: Arm, plan: HarvestPlan) -> None:
    cfg = HarvestConfig()
    regrip = plan_regrip(
        arm,
        plan.q_cut,
        plan.pitch,
        cfg,
        advance_m=0.01,
        back_m=0.05,
        lateral_m=0.004,
        opening_m=0.015,
    )
    assert tuple(s.label for s in regrip) == ("reopen", "back_off", "narrow", "advance", "close")
    for prev, nxt in itertools.pairwise((plan.segment("close"), *regrip)):
        np.testing.assert_allclose(nxt.trajectory.q[0], prev.trajectory.q[-1], atol=1e-9)
    d = approach_direction(arm, BLOOM, plan.pitch)
    segs = {s.label: s for s in regrip}
    np.testing.assert_allclose(arm.fk(segs["back_off"].arm.q[-1])[0], BLOOM - 0.05 * d, atol=1e-6)
    assert np.all(segs["back_off"].clipper == arm.clipper.open)  # out of the stems, jaws open
    assert np.all(segs["advance"].clipper == pytest.approx(0.015))  # in again, narrower
    side = arm.cut_pose(plan.q_cut)[:3, 1]  # the clipper's y axis: horizontal, across d
    assert abs(side[2]) < 1e-9 and abs(side @ d) < 1e-9
    end = BLOOM + 0.01 * d + 0.004 * side
    np.testing.assert_allclose(arm.fk(segs["close"].arm.q[-1])[0], end, atol=1e-6)
    assert segs["close"].clipper[-1] == pytest.approx(arm.clipper.closed)
    # the carry is planned from where the regrip closed, and its retreat runs along the approach
    carry = plan_carry(arm, segs["close"].arm.q[-1], plan.pitch, DROP, cfg)
    assert tuple(s.label for s in carry) == ("retract", "to_bin", "open")
    np.testing.assert_allclose(
        arm.fk(carry[0].arm.q[-1])[0],
        end - cfg.retract_offset_m * approach_direction(arm, end, plan.pitch),
        atol=1e-6,
    )
    np.testing.assert_allclose(arm.fk(carry[-1].arm.q[-1])[0], DROP, atol=1e-4)
    with pytest.raises(RobotError, match="opening_m"):
        plan_regrip(arm, plan.q_cut, plan.pitch, cfg, opening_m=0.5)


def test_a_regrip_closes_nearer_when_asked(arm: Arm, plan: HarvestPlan) -> None:
    """A negative advance reopens, pulls the open jaws straight back and closes there (a
    hanging twig that slipped into the throat behind the pads)."""
    regrip = plan_regrip(arm, plan.q_cut, plan.pitch, HarvestConfig(), advance_m=-0.015)
    assert tuple(s.label for s in regrip) == ("reopen", "advance", "close")
    segs = {s.label: s for s in regrip}
    d = approach_direction(arm, BLOOM, plan.pitch)
    path = np.array([arm.fk(q)[0] for q in segs["advance"].arm.q])
    along = (path - BLOOM) @ d
    assert np.all(np.diff(along) <= 1e-9)  # straight back along the approach, never forward
    np.testing.assert_allclose(path[-1], BLOOM - 0.015 * d, atol=1e-6)
    assert np.all(segs["advance"].clipper == pytest.approx(arm.clipper.open))
    assert segs["close"].clipper[-1] == pytest.approx(arm.clipper.closed)
    with pytest.raises(RobotError, match="back_m"):
        plan_regrip(arm, plan.q_cut, plan.pitch, HarvestConfig(), back_m=-0.01)


def test_the_jaws_approach_with_the_configured_opening(arm: Arm, q_drop: np.ndarray) -> None:
    cfg = HarvestConfig(approach_opening_m=0.02)
    narrow = plan_harvest(arm, q_drop, BLOOM, DROP, config=cfg)
    assert narrow.segment("to_precut").clipper[-1] == pytest.approx(0.02)
    assert np.all(narrow.segment("approach").clipper == pytest.approx(0.02))
    close = narrow.segment("close").clipper
    assert close[0] == pytest.approx(0.02) and close[-1] == pytest.approx(arm.clipper.closed)
    # a narrower opening closes sooner; the bin still opens the jaws fully
    wide = plan_harvest(arm, q_drop, BLOOM, DROP)
    assert narrow.segment("close").duration < wide.segment("close").duration
    assert narrow.segment("open").clipper[-1] == pytest.approx(arm.clipper.open)
    # a regrip without its own opening comes in with the configured one
    regrip = plan_regrip(arm, narrow.q_cut, narrow.pitch, cfg, advance_m=0.01)
    assert {s.label: s for s in regrip}["advance"].clipper[0] == pytest.approx(0.02)
    with pytest.raises(RobotError, match="approach_opening_m"):
        plan_harvest(arm, q_drop, BLOOM, DROP, config=HarvestConfig(approach_opening_m=0.05))
    with pytest.raises(RobotError, match="approach_opening_m"):
        HarvestConfig(approach_opening_m=0.0)


def test_mujoco_tracks_the_plan_within_3_mm(arm: Arm, plan: HarvestPlan) -> None:
    """Play the plan through the position servos of assets/arm/arm.xml (MuJoCo)."""
    model = mujoco.MjModel.from_xml_path(str(arm.mjcf_path))
    data = mujoco.MjData(model)
    sid = model.site("cut_point").id
    first = plan.segments[0].trajectory
    data.qpos[:4] = first.q[0, :4]
    data.qpos[4:6] = first.q[0, 4]
    data.ctrl[:4], data.ctrl[4] = first.q[0, :4], first.q[0, 4]
    mujoco.mj_forward(model, data)
    errors: dict[str, float] = {}
    jaw: dict[str, float] = {}
    for segment in plan.segments:
        traj = segment.trajectory
        assert traj.dt == pytest.approx(model.opt.timestep)
        ctrl = servo_ctrl(arm, traj.q[:, :4], traj.qd[:, :4], traj.qdd[:, :4])
        worst = 0.0
        for i in range(1, traj.t.size):
            data.ctrl[:4] = ctrl[i]
            data.ctrl[4] = traj.q[i, 4]
            mujoco.mj_step(model, data)
            planned, _ = arm.fk(traj.q[i, :4])
            worst = max(worst, float(np.linalg.norm(data.site_xpos[sid] - planned)))
        errors[segment.label] = worst
        jaw[segment.label] = float(data.qpos[4])
    assert errors["approach"] <= MAX_TRACKING_ERROR_M, errors
    assert errors["close"] <= MAX_TRACKING_ERROR_M, errors
    assert max(errors.values()) <= MAX_TRACKING_ERROR_M, errors
    # the jaws really close (to their stop, no stem here) and open again
    assert jaw["close"] < 1e-3 < 0.03 < jaw["open"]
    assert jaw["approach"] > 0.03


def test_plan_from_home_and_with_a_closed_clipper(arm: Arm) -> None:
    plan = plan_harvest(arm, arm.home, BLOOM, DROP, clipper_start=arm.clipper.closed)
    to_pre = plan.segment("to_precut")
    assert to_pre.clipper[0] == pytest.approx(arm.clipper.closed)
    assert to_pre.clipper[-1] == pytest.approx(arm.clipper.open)
    np.testing.assert_allclose(to_pre.arm.q[0], arm.home)


def test_bloom_region_grid_is_planned(arm: Arm, q_drop: np.ndarray) -> None:
    """The scene's bloom region (0.3..0.9 m in front, 0.35..1.2 m high) on a coarse grid."""
    planned = 0
    for y, z in itertools.product((0.45, 0.65, 0.85), (0.45, 0.8, 1.15)):
        plan = plan_harvest(arm, q_drop, (0.0, y, z), DROP)
        assert abs(plan.pitch) <= 0.9
        planned += 1
    assert planned == 9


@pytest.mark.parametrize(
    ("target", "reason"),
    [((0.0, 1.4, 0.8), "out_of_reach"), ((0.0, 0.3, 0.35), "joint_limit")],
)
def test_unreachable_bloom_raises_with_reason(
    arm: Arm, q_drop: np.ndarray, target: tuple[float, float, float], reason: str
) -> None:
    with pytest.raises(PlanningError) as info:
        plan_harvest(arm, q_drop, target, DROP)
    assert info.value.reason == reason


def _two_opt_improvable(points: np.ndarray, order: list[int], start: np.ndarray) -> bool:
    base = path_length(points, order, start)
    for i, k in itertools.combinations(range(len(order)), 2):
        trial = order[:i] + order[i : k + 1][::-1] + order[k + 1 :]
        if path_length(points, trial, start) < base - 1e-9:
            return True
    return False


def test_order_targets_is_a_short_permutation() -> None:
    rng = np.random.default_rng(30)
    start = np.zeros(3)
    for _ in range(20):
        points = rng.uniform([-0.3, 0.3, 0.35], [0.3, 0.9, 1.2], size=(9, 3))
        order = order_targets(points, start)
        assert sorted(order) == list(range(9))
        assert not _two_opt_improvable(points, order, start)
        assert path_length(points, order, start) <= path_length(points, list(range(9)), start)
    # small instances: the brute-force optimum
    points = rng.uniform(0.0, 1.0, size=(6, 3))
    best = min(path_length(points, list(p), start) for p in itertools.permutations(range(6)))
    assert path_length(points, order_targets(points, start), start) <= best * 1.05
    # collinear points come out sorted
    line = np.array([[0.5, 0, 0], [0.1, 0, 0], [0.9, 0, 0], [0.3, 0, 0]])
    assert order_targets(line, np.zeros(3)) == [1, 3, 0, 2]
    assert order_targets(np.empty((0, 3))) == []
