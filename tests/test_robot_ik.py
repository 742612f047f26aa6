"""IK: success rate and accuracy on reachable targets, honest failures on unreachable ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robot import Arm, IKResult, RobotError, solve_ik
from robot.ik import wrap_angle

#: The issue's figures: >= 99.5 % success with <= 0.5 mm error on reachable targets.
MIN_SUCCESS = 0.995
MAX_ERROR_M = 0.5e-3


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.load()


def _check_success(arm: Arm, res: IKResult, target: np.ndarray, pitch: float | None) -> bool:
    if not res.success:
        return False
    position, _ = arm.fk(res.q)
    # the reported error is the true one, and the pose is within the joint limits
    assert np.linalg.norm(position - target) == pytest.approx(res.position_error_m, abs=1e-12)
    assert res.position_error_m <= MAX_ERROR_M
    assert arm.within_limits(res.q)
    if pitch is not None:
        assert abs(wrap_angle(arm.pitch(res.q) - pitch)) <= 1e-3
    return True


@pytest.mark.parametrize("with_pitch", [True, False])
def test_reachable_targets_from_random_q(arm: Arm, with_pitch: bool) -> None:
    rng = np.random.default_rng(10 if with_pitch else 11)
    n, ok = 1000, 0
    for _ in range(n):
        q = rng.uniform(arm.lower, arm.upper)
        target, _ = arm.fk(q)
        pitch = arm.pitch(q) if with_pitch else None
        q0 = rng.uniform(arm.lower, arm.upper)  # a start that knows nothing of the answer
        ok += _check_success(arm, solve_ik(arm, target, pitch, q0), target, pitch)
    assert ok / n >= MIN_SUCCESS, f"IK success {ok / n:.4f} < {MIN_SUCCESS}"


def test_answer_stays_near_q0(arm: Arm) -> None:
    """When q0 itself solves the target, IK returns (a pose equal to) q0."""
    rng = np.random.default_rng(12)
    for _ in range(100):
        q = rng.uniform(arm.lower, arm.upper)
        target, _ = arm.fk(q)
        res = solve_ik(arm, target, arm.pitch(q), q0=q)
        assert res.success
        np.testing.assert_allclose(res.q, q, atol=1e-6)


def test_out_of_reach_fails_every_time(arm: Arm) -> None:
    rng = np.random.default_rng(13)
    shoulder = np.array([arm.geometry.yaw_axis_xy[0], arm.geometry.yaw_axis_xy[1], 0.0])
    shoulder[2] = arm.geometry.shoulder[1]
    for i in range(300):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        target = shoulder + direction * rng.uniform(arm.geometry.reach + 1e-3, 3.0)
        pitch = None if i % 2 else float(rng.uniform(-np.pi, np.pi))
        res = solve_ik(arm, target, pitch, rng.uniform(arm.lower, arm.upper))
        assert not res.success
        assert res.reason == "out_of_reach"
        assert res.position_error_m > 1e-3
        assert arm.within_limits(res.q)


@pytest.mark.parametrize(
    ("target", "pitch"),
    [
        ((0.2, 0.0, 0.35), 0.0),  # near and low: the elbow would fold past its limit
        ((0.05, 0.0, 0.47), 0.0),  # almost on the yaw axis at shoulder height
        ((0.0, 0.3, 0.35), 0.0),
        ((0.0, 0.0, 1.2), -np.pi / 2),  # straight above, pointing down: the wrist limit
        ((0.5, 0.0, 0.47), np.pi),  # pointing back at the base
    ],
)
def test_joint_limited_targets_fail_with_reason(
    arm: Arm, target: tuple[float, float, float], pitch: float
) -> None:
    res = solve_ik(arm, target, pitch)
    assert not res.success
    assert res.reason == "joint_limit"
    assert arm.within_limits(res.q)


def test_random_unreachable_pitch_targets_never_succeed_wrongly(arm: Arm) -> None:
    """Random targets with random pitches: whatever IK answers, a success is a true one."""
    rng = np.random.default_rng(14)
    fails = 0
    for _ in range(300):
        target = rng.uniform([-1.3, -1.3, -0.5], [1.3, 1.3, 1.8])
        pitch = float(rng.uniform(-np.pi, np.pi))
        res = solve_ik(arm, target, pitch)
        if not _check_success(arm, res, target, pitch):
            fails += 1
            assert res.reason in ("out_of_reach", "joint_limit", "not_converged")
    assert fails > 0  # the sample does contain unreachable targets


def test_result_is_frozen_and_inputs_are_checked(arm: Arm) -> None:
    res = solve_ik(arm, (0.6, 0.0, 0.8), 0.0)
    assert res.success and res.reason == "ok"
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.success = False  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.q[0] = 1.0
    with pytest.raises(RobotError):
        solve_ik(arm, (0.6, 0.0), 0.0)
    with pytest.raises(RobotError):
        solve_ik(arm, (0.6, 0.0, 0.8), float("nan"))
    with pytest.raises(RobotError):
        IKResult(
            q=np.zeros(4),
            success=False,
            position_error_m=1.0,
            pitch_error_rad=0.0,
            reason="bad luck",
        )
