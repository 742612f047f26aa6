"""The arm's kinematic model: Pinocchio, loaded from the arm's own MJCF (the single arm model).

The 4 arm joints (base yaw, shoulder, elbow and wrist pitch) are kept; the clipper's two slide
jaws are locked with ``pinocchio.buildReducedModel`` (their mass stays on the wrist). All
positions are in the frame of the arm MJCF (its base: origin on the floor, z up, the arm along
+x at q = 0). The ``cut_point`` site's +x axis is the approach direction.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from robot.errors import RobotError

#: The project's arm asset (assets/arm/arm.xml beside this package).
DEFAULT_MJCF_PATH = Path(__file__).resolve().parent.parent / "assets" / "arm" / "arm.xml"
ARM_JOINTS = ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")
JAW_JOINTS = ("jaw_left", "jaw_right")
CUT_SITE = "cut_point"
CLIPPER_ACTUATOR = "clipper"

FloatArray = np.ndarray


def _frozen(values: object, n: int, name: str) -> FloatArray:
    """A read-only float copy of ``values`` with shape (n,); raises RobotError otherwise."""
    arr = np.array(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise RobotError(f"{name} must have {n} values, got shape {np.shape(np.asarray(values))}")
    if not np.all(np.isfinite(arr)):
        raise RobotError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Kinematic limits of a set of joints, used by the Ruckig trajectories.

    Attributes:
        velocity: Maximum speed per joint [rad/s or m/s].
        acceleration: Maximum acceleration per joint [rad/s^2 or m/s^2].
        jerk: Maximum jerk per joint [rad/s^3 or m/s^3].
    """

    velocity: FloatArray
    acceleration: FloatArray
    jerk: FloatArray

    def __post_init__(self) -> None:
        n = np.size(self.velocity)
        for name in ("velocity", "acceleration", "jerk"):
            arr = _frozen(getattr(self, name), n, name)
            if np.any(arr <= 0):
                raise RobotError(f"{name} limits must be > 0, got {arr.tolist()}")
            object.__setattr__(self, name, arr)

    @property
    def dof(self) -> int:
        """Number of joints these limits cover."""
        return int(self.velocity.size)

    def scaled(self, factor: float) -> JointLimits:
        """Limits for a time scaling: velocity x factor, acceleration x f^2, jerk x f^3."""
        if not factor > 0:
            raise RobotError(f"scale factor must be > 0, got {factor}")
        return JointLimits(
            self.velocity * factor, self.acceleration * factor**2, self.jerk * factor**3
        )

    def stacked(self, other: JointLimits) -> JointLimits:
        """These limits followed by ``other``'s (e.g. the arm joints then the clipper)."""
        return JointLimits(
            np.concatenate([self.velocity, other.velocity]),
            np.concatenate([self.acceleration, other.acceleration]),
            np.concatenate([self.jerk, other.jerk]),
        )


def default_arm_limits() -> JointLimits:
    """Limits of a small electric arm, derated (sources in assets/arm/README.md).

    Speeds are those of small cobot joints (UR3e: 180 deg/s on the large joints, 360 deg/s on
    the wrist), derated to about 2/3; accelerations and jerks are within Franka's published
    joint limits (15 rad/s^2, 7500 rad/s^3) and low enough that a bloom held by friction alone
    stays in the jaws.
    """
    return JointLimits(
        velocity=np.array([2.0, 2.0, 2.5, 3.0]),
        acceleration=np.array([8.0, 8.0, 10.0, 12.0]),
        jerk=np.array([80.0, 80.0, 100.0, 150.0]),
    )


def default_clipper_limits() -> JointLimits:
    """Limits of the clipper command (half-gap [m]): a small servo gripper, ~0.2 s to close."""
    return JointLimits(
        velocity=np.array([0.25]), acceleration=np.array([5.0]), jerk=np.array([150.0])
    )


@dataclass(frozen=True)
class ServoGains:
    """Position-servo gains of MuJoCo ``position`` actuators, read from the MJCF.

    Attributes:
        names: Actuator names, in the order of the arm joints.
        kp: Proportional gain per actuator [N m/rad].
        kv: Velocity damping per actuator [N m s/rad].
        force_limit: Symmetric force limit per actuator [N m] (inf when unlimited).
    """

    names: tuple[str, ...]
    kp: FloatArray
    kv: FloatArray
    force_limit: FloatArray

    def __post_init__(self) -> None:
        n = len(self.names)
        for name in ("kp", "kv", "force_limit"):
            object.__setattr__(self, name, _frozen(getattr(self, name), n, name))
        if np.any(self.kp <= 0):
            raise RobotError(f"servo kp must be > 0, got {self.kp.tolist()}")


@dataclass(frozen=True)
class Clipper:
    """The clipper's command range (actuator ``clipper``: half-gap between the jaws [m]).

    Attributes:
        open: Command of the fully open clipper [m] (the top of the actuator's ctrlrange).
        closed: Command that closes and squeezes [m] (the bottom of the ctrlrange; below 0 so
            that the servo saturates at its force limit on a thin stem).
        limits: Velocity/acceleration/jerk limits of the command [m/s, m/s^2, m/s^3].
    """

    open: float
    closed: float
    limits: JointLimits

    def __post_init__(self) -> None:
        if not self.open > self.closed:
            raise RobotError(f"clipper open ({self.open}) must exceed closed ({self.closed})")
        if self.limits.dof != 1:
            raise RobotError(f"clipper limits must cover 1 DOF, got {self.limits.dof}")


@dataclass(frozen=True)
class PlanarGeometry:
    """Yaw-pitch-pitch-pitch geometry of the arm, extracted from the Pinocchio model [m, rad].

    In the vertical plane of the arm (coordinates rho = along the arm's heading, z = up), the
    shoulder sits at ``shoulder``; links 1..3 are the vectors from shoulder to elbow, elbow to
    wrist and wrist to cut point at zero angle; ``signs`` turn joint angles into in-plane angles
    (+1 when a positive angle raises the link).
    """

    yaw_axis_xy: tuple[float, float]
    yaw_sign: float
    shoulder: tuple[float, float]
    links: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    signs: tuple[float, float, float]

    @property
    def reach(self) -> float:
        """Largest distance from the shoulder to the cut point [m]."""
        return float(sum(math.hypot(*link) for link in self.links))


@dataclass(frozen=True, eq=False)
class Arm:
    """The Pinocchio model of the 4 arm joints with the arm's limits and servo data.

    Build it with :meth:`Arm.load`. It holds one Pinocchio ``Data`` as a scratch buffer, so one
    Arm must not be used from two threads at once (load one per thread).

    Attributes:
        mjcf_path: The MJCF file the model was read from.
        joint_names: The 4 arm joints, as named in the MJCF.
        lower: Lower joint limits [rad].
        upper: Upper joint limits [rad].
        limits: Velocity/acceleration/jerk limits of the arm joints.
        clipper: The clipper's command range and limits.
        servo: Position-servo gains of the 4 arm actuators (from the MJCF).
        home: The ``home`` keyframe's arm joint values [rad] (mid-range when there is none).
        geometry: The planar geometry used by the closed-form IK.
        model: The reduced Pinocchio model (nq = 4).
    """

    mjcf_path: Path
    joint_names: tuple[str, ...]
    lower: FloatArray
    upper: FloatArray
    limits: JointLimits
    clipper: Clipper
    servo: ServoGains
    home: FloatArray
    geometry: PlanarGeometry
    model: pin.Model = field(repr=False)
    _data: pin.Data = field(repr=False)
    _dyn_model: pin.Model = field(repr=False)
    _dyn_data: pin.Data = field(repr=False)
    _site_id: int = field(repr=False)

    @classmethod
    def load(
        cls,
        path: str | Path | None = None,
        limits: JointLimits | None = None,
        clipper_limits: JointLimits | None = None,
    ) -> Arm:
        """Load the arm from its MJCF.

        Args:
            path: The arm MJCF (the arm alone: Pinocchio reads only the first body tree);
                default: the project's assets/arm/arm.xml.
            limits: Arm joint limits; default :func:`default_arm_limits`.
            clipper_limits: Clipper command limits; default :func:`default_clipper_limits`.

        Returns:
            The loaded arm.

        Raises:
            RobotError: The file is missing, or the model is not the expected 4-DOF arm.
        """
        mjcf_path = Path(path) if path is not None else DEFAULT_MJCF_PATH
        mjcf_path = mjcf_path.resolve()
        if not mjcf_path.is_file():
            raise RobotError(f"arm MJCF not found: {mjcf_path}")
        try:
            full = pin.buildModelFromMJCF(str(mjcf_path))
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
            raise RobotError(f"Pinocchio cannot read {mjcf_path}: {exc}") from exc
        names = [full.names[i] for i in range(1, full.njoints)]
        missing = [j for j in (*ARM_JOINTS, *JAW_JOINTS) if j not in names]
        if missing:
            raise RobotError(f"{mjcf_path} lacks joints {missing}; it has {names}")
        extra = [j for j in names if j not in ARM_JOINTS and j not in JAW_JOINTS]
        if extra:
            raise RobotError(f"{mjcf_path}: unexpected joints {extra} (expected {ARM_JOINTS})")
        lock = [full.getJointId(j) for j in JAW_JOINTS]
        model = pin.buildReducedModel(full, lock, pin.neutral(full))
        if tuple(model.names[i] for i in range(1, model.njoints)) != ARM_JOINTS:
            raise RobotError(f"{mjcf_path}: arm joints must be the chain {ARM_JOINTS}")
        if not model.existFrame(CUT_SITE):
            raise RobotError(f"{mjcf_path} lacks the site {CUT_SITE!r}")
        site_id = model.getFrameId(CUT_SITE)
        dyn_model = model.copy()
        dyn_model.gravity.linear[:] = 0.0  # MuJoCo compensates gravity (gravcomp)
        actuators = _read_actuators(mjcf_path)
        servo = _servo_gains(actuators, mjcf_path)
        return cls(
            mjcf_path=mjcf_path,
            joint_names=ARM_JOINTS,
            lower=_frozen(model.lowerPositionLimit, 4, "lower"),
            upper=_frozen(model.upperPositionLimit, 4, "upper"),
            limits=limits if limits is not None else default_arm_limits(),
            clipper=_clipper(actuators, clipper_limits or default_clipper_limits(), mjcf_path),
            servo=servo,
            home=_home(mjcf_path, model),
            geometry=_planar_geometry(model, site_id, mjcf_path),
            model=model,
            _data=model.createData(),
            _dyn_model=dyn_model,
            _dyn_data=dyn_model.createData(),
            _site_id=site_id,
        )

    @property
    def dof(self) -> int:
        """Number of arm joints (4)."""
        return len(self.joint_names)

    def check_q(self, q: object) -> FloatArray:
        """``q`` as a float array of shape (4,) [rad]; raises RobotError otherwise."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.dof,):
            raise RobotError(f"q must have shape ({self.dof},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"q must be finite, got {arr.tolist()}")
        return arr

    def within_limits(self, q: object, tol: float = 1e-9) -> bool:
        """Whether ``q`` [rad] lies within the joint limits (with a tolerance [rad])."""
        arr = self.check_q(q)
        return bool(np.all(arr >= self.lower - tol) and np.all(arr <= self.upper + tol))

    def fk(self, q: object) -> tuple[FloatArray, FloatArray]:
        """Cut point and approach direction for joint values ``q`` [rad].

        Returns:
            (cut_point [m], approach unit vector), both in the arm frame.
        """
        arr = self.check_q(q)
        pin.framesForwardKinematics(self.model, self._data, arr)
        placement = self._data.oMf[self._site_id]
        return placement.translation.copy(), placement.rotation[:, 0].copy()

    def cut_pose(self, q: object) -> FloatArray:
        """The cut_point frame as a 4x4 homogeneous transform in the arm frame [m]."""
        arr = self.check_q(q)
        pin.framesForwardKinematics(self.model, self._data, arr)
        return np.asarray(self._data.oMf[self._site_id].homogeneous).copy()

    def jacobian(self, q: object) -> FloatArray:
        """Frame Jacobian (6, 4) of the cut point: rows vx, vy, vz [m/s], wx, wy, wz [rad/s].

        Velocities are of the cut point, expressed in the arm frame (LOCAL_WORLD_ALIGNED).
        """
        arr = self.check_q(q)
        return np.asarray(
            pin.computeFrameJacobian(
                self.model, self._data, arr, self._site_id, pin.LOCAL_WORLD_ALIGNED
            )
        ).copy()

    def position_jacobian(self, q: object) -> FloatArray:
        """Jacobian (3, 4) of the cut point's position [m/rad], in the arm frame."""
        return self.jacobian(q)[:3]

    def pitch(self, q: object) -> float:
        """Approach pitch of ``q`` [rad] (see :func:`approach_pitch`)."""
        position, approach = self.fk(q)
        heading = float(np.asarray(q, dtype=float)[0]) * self.geometry.yaw_sign
        return approach_pitch(position, approach, self.geometry.yaw_axis_xy, heading)

    def inverse_dynamics(self, q: object, qd: object, qdd: object) -> FloatArray:
        """Joint torques M(q) qdd + C(q, qd) qd without gravity [N m] (MuJoCo compensates it).

        Includes the joints' armature (rotor inertia) as read from the MJCF.
        """
        arr = self.check_q(q)
        return np.asarray(
            pin.rnea(
                self._dyn_model,
                self._dyn_data,
                arr,
                np.asarray(qd, dtype=float),
                np.asarray(qdd, dtype=float),
            )
        ).copy()

    @property
    def damping(self) -> FloatArray:
        """Viscous joint damping from the MJCF [N m s/rad]."""
        return np.asarray(self.model.damping, dtype=float).copy()


def approach_pitch(
    position: object,
    approach: object,
    yaw_axis_xy: tuple[float, float] = (0.0, 0.0),
    heading: float = 0.0,
) -> float:
    """Approach pitch [rad] of a cut pose: the elevation of the approach, signed by direction.

    The approach of a yaw-pitch-pitch-pitch arm lies in the vertical plane through the base's
    yaw axis and the cut point. The pitch is the approach's angle in that plane, measured from
    the horizontal pointing away from the yaw axis ("outward"), positive upward: 0 = horizontal
    outward, pi/2 = straight up, +-pi = horizontal toward the base, -pi/2 = straight down.

    Args:
        position: Cut point [m] in the arm frame.
        approach: Approach direction (unit vector) in the arm frame.
        yaw_axis_xy: Where the yaw axis crosses the xy plane [m].
        heading: Fallback outward heading [rad] when the cut point is on the yaw axis.

    Returns:
        The pitch in (-pi, pi] [rad].
    """
    p = np.asarray(position, dtype=float)
    a = np.asarray(approach, dtype=float)
    radial = p[:2] - np.asarray(yaw_axis_xy, dtype=float)
    r = float(np.hypot(radial[0], radial[1]))
    u = radial / r if r > 1e-9 else np.array([math.cos(heading), math.sin(heading)])
    return float(math.atan2(a[2], float(a[0] * u[0] + a[1] * u[1])))


def servo_ctrl(
    arm: Arm, q: object, qd: object, qdd: object | None = None, *, feedforward: bool = True
) -> FloatArray:
    """Commands for the arm's MuJoCo position servos that track a joint trajectory.

    A MuJoCo ``position`` actuator applies kp (ctrl - q) - kv qd. Commanding
    ctrl = q_ref + ((kv + damping) qd_ref + tau_ff) / kp turns it into a PD servo about the
    reference velocity too, with tau_ff = M qdd + C qd (Pinocchio, gravity left to gravcomp),
    which removes the lag kv qd / kp that a plain position command would leave.

    Args:
        arm: The arm (servo gains and damping come from its MJCF).
        q: Reference joint values [rad], shape (4,) or (N, 4).
        qd: Reference joint velocities [rad/s], same shape.
        qdd: Reference joint accelerations [rad/s^2], same shape; None skips inertia.
        feedforward: False returns ``q`` itself (a plain position command).

    Returns:
        Actuator commands [rad], the shape of ``q``, clipped to the joint limits.
    """
    q_arr = np.asarray(q, dtype=float)
    qd_arr = np.asarray(qd, dtype=float)
    if q_arr.shape != qd_arr.shape or q_arr.shape[-1] != arm.dof:
        raise RobotError(
            f"q and qd must have shape (..., {arm.dof}): {q_arr.shape}, {qd_arr.shape}"
        )
    if not feedforward:
        return q_arr.copy()
    tau = (arm.servo.kv + arm.damping) * qd_arr
    if qdd is not None:
        qdd_arr = np.asarray(qdd, dtype=float)
        if qdd_arr.shape != q_arr.shape:
            raise RobotError(f"qdd must have shape {q_arr.shape}, got {qdd_arr.shape}")
        rows_q = q_arr.reshape(-1, arm.dof)
        rows_qd = qd_arr.reshape(-1, arm.dof)
        rows_qdd = qdd_arr.reshape(-1, arm.dof)
        tau_ff = np.array(
            [
                arm.inverse_dynamics(a, b, c)
                for a, b, c in zip(rows_q, rows_qd, rows_qdd, strict=True)
            ]
        )
        tau = tau + tau_ff.reshape(q_arr.shape)
    ctrl = q_arr + tau / arm.servo.kp
    return np.clip(ctrl, arm.lower, arm.upper)


# --- reading the MJCF -----------------------------------------------------------------------


def _defaults(root: ET.Element) -> dict[str, tuple[str | None, ET.Element]]:
    """Default classes by name: (parent class name, element)."""
    out: dict[str, tuple[str | None, ET.Element]] = {}

    def walk(elem: ET.Element, parent: str | None) -> None:
        name = elem.get("class", "main")
        out[name] = (parent, elem)
        for child in elem.findall("default"):
            walk(child, name)

    for top in root.findall("default"):
        walk(top, None)
    return out


def _resolved(elem: ET.Element, tag: str, cls: str, defaults: dict) -> dict[str, str]:
    """Attributes of ``elem`` with those of its default class chain for ``tag`` filled in."""
    chain: list[ET.Element] = []
    name: str | None = cls
    while name is not None and name in defaults:
        parent, d = defaults[name]
        chain.append(d)
        name = parent
    attrs: dict[str, str] = {}
    for d in reversed(chain):
        sub = d.find(tag)
        if sub is not None:
            attrs.update(sub.attrib)
    attrs.update(elem.attrib)
    return attrs


def _read_actuators(path: Path) -> dict[str, dict[str, str]]:
    """The ``position`` actuators of the MJCF by name, default classes resolved."""
    root = ET.parse(path).getroot()
    defaults = _defaults(root)
    out: dict[str, dict[str, str]] = {}
    for block in root.findall("actuator"):
        for elem in block.findall("position"):
            attrs = _resolved(elem, "position", elem.get("class", "main"), defaults)
            out[attrs.get("name", attrs.get("joint", ""))] = attrs
    return out


def _floats(text: str | None, default: list[float]) -> list[float]:
    return [float(v) for v in text.split()] if text else default


def _servo_gains(actuators: dict[str, dict[str, str]], path: Path) -> ServoGains:
    kp, kv, force = [], [], []
    for joint in ARM_JOINTS:
        match = [a for a in actuators.values() if a.get("joint") == joint]
        if len(match) != 1:
            raise RobotError(f"{path}: need exactly one position actuator on {joint!r}")
        attrs = match[0]
        kp.append(float(attrs.get("kp", "1")))
        kv.append(float(attrs.get("kv", "0")))
        lo, hi = _floats(attrs.get("forcerange"), [-math.inf, math.inf])
        force.append(min(-lo, hi) if attrs.get("forcelimited", "auto") != "false" else math.inf)
    return ServoGains(
        names=ARM_JOINTS, kp=np.array(kp), kv=np.array(kv), force_limit=np.array(force)
    )


def _clipper(actuators: dict[str, dict[str, str]], limits: JointLimits, path: Path) -> Clipper:
    attrs = actuators.get(CLIPPER_ACTUATOR)
    if attrs is None:
        raise RobotError(f"{path} lacks the position actuator {CLIPPER_ACTUATOR!r}")
    rng = _floats(attrs.get("ctrlrange"), [])
    if len(rng) != 2:
        raise RobotError(f"{path}: actuator {CLIPPER_ACTUATOR!r} needs a ctrlrange")
    return Clipper(open=rng[1], closed=rng[0], limits=limits)


def _home(path: Path, model: pin.Model) -> FloatArray:
    root = ET.parse(path).getroot()
    for key in root.iter("key"):
        if key.get("name") == "home" and key.get("qpos"):
            return _frozen(_floats(key.get("qpos"), [])[:4], 4, "home qpos")
    return _frozen(0.5 * (model.lowerPositionLimit + model.upperPositionLimit), 4, "home")


def _planar_geometry(model: pin.Model, site_id: int, path: Path) -> PlanarGeometry:
    """Extract and check the yaw-pitch-pitch-pitch structure the closed-form IK relies on."""
    eps = 1e-9

    def fail(msg: str) -> RobotError:
        return RobotError(f"{path}: not a planar yaw-pitch-pitch-pitch arm ({msg})")

    yaw_axis = _joint_axis(model, 1)
    if np.linalg.norm(np.abs(yaw_axis) - [0, 0, 1]) > eps:
        raise fail(f"base_yaw axis {yaw_axis.tolist()} is not vertical")
    placements = [model.jointPlacements[i] for i in range(1, 5)]
    site = model.frames[site_id].placement
    for i, placement in enumerate([*placements, site]):
        if np.linalg.norm(placement.rotation - np.eye(3)) > eps:
            raise fail(f"placement {i + 1} is rotated")
    for i, placement in enumerate([*placements[1:], site]):
        if abs(placement.translation[1]) > eps:
            raise fail(f"placement {i + 2} has a lateral (y) offset")
    signs = []
    for i in range(2, 5):
        axis = _joint_axis(model, i)
        if np.linalg.norm(np.abs(axis) - [0, 1, 0]) > eps:
            raise fail(f"{model.names[i]} axis {axis.tolist()} is not along y")
        signs.append(-float(np.sign(axis[1])))  # about -y, a positive angle raises the link
    t0, t1 = placements[0].translation, placements[1].translation
    links = tuple(
        (float(p.translation[0]), float(p.translation[2])) for p in (placements[2], placements[3])
    )
    return PlanarGeometry(
        yaw_axis_xy=(float(t0[0]), float(t0[1])),
        yaw_sign=float(np.sign(yaw_axis[2])),
        shoulder=(float(t1[0]), float(t0[2] + t1[2])),
        links=(links[0], links[1], (float(site.translation[0]), float(site.translation[2]))),
        signs=(signs[0], signs[1], signs[2]),
    )


def _joint_axis(model: pin.Model, joint_id: int) -> FloatArray:
    """Unit rotation axis of a revolute joint in its parent-placement frame."""
    joint = model.joints[joint_id]
    short = joint.shortname()
    if short.startswith("JointModelRevoluteUnaligned"):
        return np.asarray(joint.extract().axis, dtype=float)
    for letter, axis in (("X", [1, 0, 0]), ("Y", [0, 1, 0]), ("Z", [0, 0, 1])):
        if short == f"JointModelR{letter}":
            return np.array(axis, dtype=float)
    raise RobotError(f"joint {model.names[joint_id]!r} is {short}, not revolute")
