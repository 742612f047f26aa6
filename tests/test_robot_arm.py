"""Arm model: Pinocchio against MuJoCo on the same MJCF (FK, Jacobians, inertia, limits)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robot import Arm, RobotError, servo_ctrl
from robot.arm import DEFAULT_MJCF_PATH


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.load()


@pytest.fixture(scope="module")
def mj() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_MJCF_PATH))
    return model, mujoco.MjData(model)


def _set(mj: tuple[mujoco.MjModel, mujoco.MjData], q: np.ndarray, jaw: float = 0.0) -> None:
    model, data = mj
    data.qpos[:4] = q
    data.qpos[4:6] = jaw
    mujoco.mj_forward(model, data)


def test_load_names_limits_and_path(arm: Arm, mj: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, _ = mj
    assert arm.mjcf_path == DEFAULT_MJCF_PATH
    assert arm.joint_names == ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")
    for i, name in enumerate(arm.joint_names):
        np.testing.assert_allclose(model.joint(name).range, [arm.lower[i], arm.upper[i]])
    assert arm.clipper.open == pytest.approx(model.actuator("clipper").ctrlrange[1])
    assert arm.clipper.closed == pytest.approx(model.actuator("clipper").ctrlrange[0])
    assert arm.within_limits(arm.home)


def test_fk_equals_mujoco_site_for_random_q(
    arm: Arm, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    model, data = mj
    sid = model.site("cut_point").id
    rng = np.random.default_rng(0)
    for _ in range(300):
        q = rng.uniform(arm.lower, arm.upper)
        _set(mj, q, jaw=rng.uniform(0.0, 0.035))  # the jaws do not move the cut point
        position, approach = arm.fk(q)
        assert np.linalg.norm(position - data.site_xpos[sid]) <= 1e-6
        np.testing.assert_allclose(approach, data.site_xmat[sid].reshape(3, 3)[:, 0], atol=1e-9)
        assert np.linalg.norm(approach) == pytest.approx(1.0)


def test_jacobian_equals_mujoco_and_finite_differences(
    arm: Arm, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    model, data = mj
    sid = model.site("cut_point").id
    rng = np.random.default_rng(1)
    for _ in range(30):
        q = rng.uniform(arm.lower, arm.upper)
        _set(mj, q)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        J = arm.jacobian(q)
        np.testing.assert_allclose(J[:3], jacp[:, :4], atol=1e-9)
        np.testing.assert_allclose(J[3:], jacr[:, :4], atol=1e-9)
        h = 1e-6
        fd = np.column_stack(
            [(arm.fk(q + h * e)[0] - arm.fk(q - h * e)[0]) / (2 * h) for e in np.eye(4)]
        )
        np.testing.assert_allclose(arm.position_jacobian(q), fd, atol=1e-7)


def test_inverse_dynamics_matches_mujoco_inertia(
    arm: Arm, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    """The jaw masses are explicit in the MJCF so that Pinocchio reads the same inertia."""
    model, data = mj
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = rng.uniform(arm.lower, arm.upper)
        _set(mj, q)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        qdd = rng.normal(size=4)
        # with qd = 0 the torque is M qdd (gravity left to MuJoCo's gravcomp)
        np.testing.assert_allclose(
            arm.inverse_dynamics(q, np.zeros(4), qdd), M[:4, :4] @ qdd, rtol=1e-6, atol=1e-9
        )


def test_servo_gains_come_from_the_mjcf(arm: Arm, mj: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, _ = mj
    for i, name in enumerate(arm.joint_names):
        act = model.actuator(name)
        assert arm.servo.kp[i] == pytest.approx(act.gainprm[0])
        assert arm.servo.kv[i] == pytest.approx(-act.biasprm[2])
        assert arm.servo.force_limit[i] == pytest.approx(act.forcerange[1])
    np.testing.assert_allclose(arm.damping, model.dof_damping[:4])


def test_servo_ctrl_plain_and_feedforward(arm: Arm) -> None:
    q = np.array([0.1, 0.5, -0.8, 0.2])
    assert np.array_equal(servo_ctrl(arm, q, np.ones(4), feedforward=False), q)
    still = servo_ctrl(arm, q, np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(still, q)
    moving = servo_ctrl(arm, q, np.ones(4))
    np.testing.assert_allclose(moving - q, (arm.servo.kv + arm.damping) / arm.servo.kp)


def test_bad_inputs_raise(arm: Arm, tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RobotError, match="not found"):
        Arm.load(tmp_path / "missing.xml")
    with pytest.raises(RobotError, match="shape"):
        arm.fk([0.0, 0.0, 0.0])
    with pytest.raises(RobotError, match="finite"):
        arm.fk([0.0, np.nan, 0.0, 0.0])
    other = tmp_path / "one_joint.xml"
    other.write_text(
        '<mujoco><worldbody><body name="b"><joint name="j" axis="0 0 1"/>'
        '<geom size="0.1" mass="1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(RobotError, match="lacks joints"):
        Arm.load(other)
