"""Ruckig trajectories: limits respected, goals reached, samples on the control grid."""

from __future__ import annotations

import numpy as np
import pytest

from robot import (
    CONTROL_DT,
    Arm,
    JointLimits,
    JointTrajectory,
    RobotError,
    concatenate,
    hold,
    plan_trajectory,
    plan_waypoints,
    trajectory_duration,
)


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.load()


def _limits5(arm: Arm) -> JointLimits:
    return arm.limits.stacked(arm.clipper.limits)


def _assert_within(traj: JointTrajectory, limits: JointLimits) -> None:
    assert np.all(np.isfinite(traj.q)) and np.all(np.isfinite(traj.qd))
    assert np.all(np.abs(traj.qd) <= limits.velocity * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(traj.qdd) <= limits.acceleration * (1 + 1e-6) + 1e-9)
    # jerk from the sampled accelerations (piecewise linear within a sample period)
    jerk = np.diff(traj.qdd, axis=0) / traj.dt
    assert np.all(np.abs(jerk) <= limits.jerk * (1 + 1e-6) + 1e-6)


def test_random_5dof_trajectories_respect_limits_and_reach_goal(arm: Arm) -> None:
    limits = _limits5(arm)
    lo = np.append(arm.lower, arm.clipper.closed)
    hi = np.append(arm.upper, arm.clipper.open)
    rng = np.random.default_rng(20)
    for _ in range(100):
        start, goal = rng.uniform(lo, hi), rng.uniform(lo, hi)
        traj = plan_trajectory(start, goal, limits)
        _assert_within(traj, limits)
        np.testing.assert_allclose(traj.q[0], start, atol=1e-12)
        np.testing.assert_allclose(traj.q[-1], goal, atol=1e-9)
        np.testing.assert_allclose(traj.qd[[0, -1]], 0.0, atol=1e-9)
        # on the control grid, at most one period longer than the time-optimal duration
        np.testing.assert_allclose(np.diff(traj.t), CONTROL_DT, atol=1e-12)
        optimal = trajectory_duration(start, goal, limits)
        assert optimal - 1e-9 <= traj.duration <= optimal + CONTROL_DT + 1e-9


def test_moving_start_state(arm: Arm) -> None:
    limits = arm.limits
    v0 = 0.5 * limits.velocity
    traj = plan_trajectory(np.zeros(4), np.ones(4), limits, v_start=v0)
    np.testing.assert_allclose(traj.qd[0], v0)
    _assert_within(traj, limits)


def test_time_optimal_duration_of_a_single_joint() -> None:
    """A long move saturates the speed: T = d/v + v/a + a/j (rest to rest, jerk-limited)."""
    v, a, j, d = 2.0, 8.0, 80.0, 3.0
    limits = JointLimits(np.array([v]), np.array([a]), np.array([j]))
    assert trajectory_duration([0.0], [d], limits) == pytest.approx(d / v + v / a + a / j)


def test_a_move_on_the_border_of_two_profile_types_is_planned() -> None:
    """Ruckig 0.19.4 raises on a rest-to-rest move a hair longer than 2 a^3 / j^2 (a regrip's
    10 mm advance on the Cartesian line limits); the planner must still give that move."""
    a, j = 2.0, 40.0
    limits = JointLimits(np.array([0.25]), np.array([a]), np.array([j]))
    d = 0.01000000000000001  # 2 a^3 / j^2 = 0.01, as 0.05 + 0.01 - 0.05 gives it
    traj = plan_trajectory([0.0], [d], limits)
    assert traj.q[-1, 0] == pytest.approx(d, abs=1e-9)
    # jerk up, down, down, up: 4 a / j (the sampled trajectory ends within a control period)
    assert trajectory_duration([0.0], [d], limits) == pytest.approx(4 * a / j, rel=1e-4)
    assert traj.duration == pytest.approx(4 * a / j, abs=1.5 * CONTROL_DT)
    _assert_within(traj, limits)


def test_waypoints_pass_every_waypoint(arm: Arm) -> None:
    limits = arm.limits
    waypoints = [np.array([0.5, 0.3, -0.5, 0.2]), np.array([-0.5, 1.0, -1.0, 0.0]), np.zeros(4)]
    traj = plan_waypoints(arm.home, waypoints, limits)
    _assert_within(traj, limits)
    for w in waypoints:
        assert np.min(np.max(np.abs(traj.q - w), axis=1)) < 1e-9
    v_pass = 0.3 * limits.velocity
    through = plan_waypoints(arm.home, waypoints, limits, velocities=[v_pass, None, None])
    _assert_within(through, limits)
    i = int(np.argmin(np.max(np.abs(through.q - waypoints[0]), axis=1)))
    np.testing.assert_allclose(through.q[i], waypoints[0], atol=1e-9)
    np.testing.assert_allclose(through.qd[i], v_pass, atol=1e-9)
    np.testing.assert_allclose(through.q[-1], waypoints[-1], atol=1e-9)


def test_blended_waypoints_cut_the_corner_within_the_limits(arm: Arm) -> None:
    limits = arm.limits
    waypoints = [np.array([0.5, 0.3, -0.5, 0.2]), np.array([-0.5, 1.0, -1.0, 0.0])]
    stop = plan_waypoints(arm.home, waypoints, limits)
    blend = plan_waypoints(arm.home, waypoints, limits, blend_s=0.2)
    _assert_within(blend, limits)
    np.testing.assert_allclose(np.diff(blend.t), CONTROL_DT, atol=1e-12)
    np.testing.assert_allclose(blend.q[-1], waypoints[-1], atol=1e-9)  # ends at rest there
    np.testing.assert_allclose(blend.qd[-1], 0.0, atol=1e-9)
    assert blend.duration < stop.duration  # the stop at the waypoint is saved
    # it never stops on the way, and passes near (not through) the intermediate waypoint
    assert np.all(np.max(np.abs(blend.qd[1:-1]), axis=1) > 1e-6)
    gap = np.min(np.max(np.abs(blend.q - waypoints[0]), axis=1))
    assert 1e-6 < gap < 0.2
    with pytest.raises(RobotError, match="blend_s"):
        plan_waypoints(arm.home, waypoints, limits, blend_s=-0.1)


def test_concatenate_and_hold() -> None:
    limits = JointLimits(np.ones(2), np.ones(2) * 4, np.ones(2) * 40)
    a = plan_trajectory([0.0, 0.0], [1.0, 0.5], limits)
    b = hold(a.q[-1], 0.1)
    c = plan_trajectory(a.q[-1], [0.0, 0.0], limits)
    joined = concatenate([a, b, c])
    assert joined.duration == pytest.approx(a.duration + b.duration + c.duration)
    assert np.all(np.diff(joined.t) > 0)
    with pytest.raises(RobotError, match="does not start"):
        concatenate([a, a])


def test_bad_inputs_raise(arm: Arm) -> None:
    with pytest.raises(RobotError):
        plan_trajectory(np.zeros(3), np.zeros(4), arm.limits)
    with pytest.raises(RobotError):
        plan_trajectory(np.zeros(4), np.zeros(4), arm.limits, v_goal=10 * arm.limits.velocity)
    with pytest.raises(RobotError):
        JointLimits(np.ones(2), np.ones(2), np.array([1.0, 0.0]))
    with pytest.raises(RobotError):
        plan_waypoints(np.zeros(4), [], arm.limits)
