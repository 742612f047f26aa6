"""Motion primitives for harvesting one bloom, and an order for many.

One harvest is six labelled segments, each a 5-DOF trajectory (the 4 arm joints, then the
clipper command, the half-gap between the jaws [m]) sampled on the control grid:

1. ``to_precut``: time-optimal joint move (Ruckig) to the pre-cut pose, a few cm back along the
   approach from the cut point; the clipper opens on the way.
2. ``approach``: straight Cartesian line from the pre-cut point to the cut point at a fixed
   approach pitch, so that the open jaws slide around the stem.
3. ``close``: the arm holds still while the clipper closes (and squeezes) on the stem.
4. ``retract``: straight line back along the approach, the bloom held in the jaws.
5. ``to_bin``: time-optimal joint move to the drop pose over the bin.
6. ``open``: the clipper opens and the arm waits for the bloom to fall.

When the clipper's encoder says a close went wrong (jaws shut on nothing, or stopped wide on
more than one stem), :func:`plan_regrip` opens and closes again, deeper or with the jaws
narrower; :func:`plan_carry` then plans the last three segments from where the regrip ended.

Positions are in the frame of the arm MJCF. Nothing here touches MuJoCo: the episode plays the
samples through :func:`robot.arm.servo_ctrl` (arm) and the clipper actuator (column 4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from robot.arm import Arm, FloatArray, JointLimits
from robot.errors import RobotError
from robot.ik import IKResult, planar_branches, solve_ik
from robot.trajectory import (
    CONTROL_DT,
    JointTrajectory,
    concatenate,
    plan_trajectory,
    plan_waypoints,
    trajectory_duration,
)

#: Segment labels, in the order a harvest plays them.
SEGMENTS = ("to_precut", "approach", "close", "retract", "to_bin", "open")
#: Segment labels of a regrip (:func:`plan_regrip`), in order; back_off and narrow are optional.
REGRIP_SEGMENTS = ("reopen", "back_off", "narrow", "advance", "close")
LABELS = SEGMENTS + REGRIP_SEGMENTS[:4]


class PlanningError(RobotError):
    """No harvest motion exists for a target; ``reason`` says why.

    Attributes:
        reason: An IK reason ("out_of_reach", "joint_limit", "not_converged") of the pose that
            failed, or "path" when the straight approach line leaves the limits.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class CartesianLimits:
    """Limits of the cut point's speed along a straight line.

    Attributes:
        velocity: Largest speed [m/s].
        acceleration: Largest acceleration [m/s^2].
        jerk: Largest jerk [m/s^3].
    """

    velocity: float = 0.25
    acceleration: float = 2.0
    jerk: float = 40.0

    def __post_init__(self) -> None:
        for name in ("velocity", "acceleration", "jerk"):
            if not getattr(self, name) > 0:
                raise RobotError(f"Cartesian {name} limit must be > 0, got {getattr(self, name)}")

    def as_joint_limits(self) -> JointLimits:
        """The same limits as a 1-DOF JointLimits (on the path length [m])."""
        return JointLimits(
            np.array([self.velocity]), np.array([self.acceleration]), np.array([self.jerk])
        )


@dataclass(frozen=True)
class HarvestConfig:
    """How one bloom is harvested.

    Attributes:
        precut_offset_m: Distance of the pre-cut point back along the approach [m]; the jaws
            reach 0.046 m beyond the cut point, so 0.08 keeps their tips 3 cm off the stem.
        retract_offset_m: Distance of the straight retreat back along the approach [m].
        pitches: Approach pitches to try, in order [rad] (0 = horizontal, pointing away from
            the base; + upward); the first that gives a whole motion is taken. A vertical stem
            passes between the jaws for any of them.
        line: Limits of the cut point along the approach and retreat lines.
        cut_dwell_s: Time the closed clipper holds still before retracting [s].
        drop_dwell_s: Time the open clipper waits over the bin [s].
        drop_pitch: Approach pitch at the drop pose [rad]; None leaves it free.
        pitch_penalty_s_per_rad: Pitches are tried quickest first by the estimated duration
            of the joint moves plus this penalty per radian of tilt [s/rad], which keeps the
            approach horizontal unless a tilt saves more time.
        dt: Control period of the samples [s].
        transit_radius_m: Moves between the bin and a plant swing the arm sideways; with a
            radius, they pass through a folded pose whose cut point is this far from the yaw
            axis (inside the plant's front face), so that the extended arm never sweeps
            through the plant [m]. None moves directly.
        carry_acceleration_scale: Acceleration (and jerk) limits of the move to the bin, as
            a fraction of the arm's: a unit held by friction alone swings in the jaws when the
            arm accelerates hard, and a swing can tear it out.
        transit_blend_s: With a transit radius, the move leaves for the next pose this long
            before it would come to rest in the transit pose (see
            :func:`robot.trajectory.plan_waypoints`), so the arm does not stop there [s].
        approach_opening_m: Half-gap the jaws approach the stem with [m]; None: fully open.
            Narrower jaws let fewer neighbouring stems in with the target's.
    """

    precut_offset_m: float = 0.08
    retract_offset_m: float = 0.08
    pitches: tuple[float, ...] = (0.0, 0.3, -0.3, 0.6, -0.6, 0.9)
    line: CartesianLimits = field(default_factory=CartesianLimits)
    cut_dwell_s: float = 0.1
    drop_dwell_s: float = 0.2
    drop_pitch: float | None = 0.0
    pitch_penalty_s_per_rad: float = 0.5
    dt: float = CONTROL_DT
    transit_radius_m: float | None = None
    carry_acceleration_scale: float = 1.0
    transit_blend_s: float = 0.0
    approach_opening_m: float | None = None

    def __post_init__(self) -> None:
        if self.approach_opening_m is not None and not self.approach_opening_m > 0:
            raise RobotError("approach_opening_m must be > 0 [m] or None")
        if self.transit_blend_s < 0:
            raise RobotError("transit_blend_s must be >= 0 [s]")
        if not 0 < self.carry_acceleration_scale <= 1:
            raise RobotError("carry_acceleration_scale must be in (0, 1]")
        if self.transit_radius_m is not None and not self.transit_radius_m > 0:
            raise RobotError("transit_radius_m must be > 0 [m] or None")
        if not self.precut_offset_m > 0 or not self.retract_offset_m > 0:
            raise RobotError("precut_offset_m and retract_offset_m must be > 0 [m]")
        if not self.pitches:
            raise RobotError("pitches must list at least one approach pitch [rad]")
        if self.cut_dwell_s < 0 or self.drop_dwell_s < 0:
            raise RobotError("dwell times must be >= 0 [s]")
        if not self.dt > 0:
            raise RobotError(f"dt must be > 0 [s], got {self.dt}")


@dataclass(frozen=True)
class Segment:
    """One labelled part of a harvest motion.

    Attributes:
        label: One of :data:`SEGMENTS` or :data:`REGRIP_SEGMENTS`.
        trajectory: 5 columns: the arm joints [rad] and the clipper half-gap command [m].
            Sample 0 repeats the last sample of the previous segment.
    """

    label: str
    trajectory: JointTrajectory

    def __post_init__(self) -> None:
        if self.label not in LABELS:
            raise RobotError(f"unknown segment label {self.label!r}; valid: {LABELS}")
        if self.trajectory.dof != 5:
            raise RobotError(
                f"a segment has 5 columns (4 joints + clipper), got {self.trajectory.dof}"
            )

    @property
    def arm(self) -> JointTrajectory:
        """The arm joints' part [rad]."""
        return self.trajectory.columns(slice(0, 4))

    @property
    def clipper(self) -> FloatArray:
        """Clipper half-gap commands [m], one per sample."""
        return self.trajectory.q[:, 4]

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return self.trajectory.duration


@dataclass(frozen=True)
class HarvestPlan:
    """The whole motion for one bloom.

    Attributes:
        segments: The six segments, in :data:`SEGMENTS` order.
        cut_position: The cut point aimed at [m], arm frame.
        pitch: The approach pitch used [rad].
        q_precut: Pre-cut pose [rad].
        q_cut: Cut pose [rad].
        q_drop: Drop pose over the bin [rad].
    """

    segments: tuple[Segment, ...]
    cut_position: FloatArray
    pitch: float
    q_precut: FloatArray
    q_cut: FloatArray
    q_drop: FloatArray

    def __post_init__(self) -> None:
        labels = tuple(s.label for s in self.segments)
        if labels != SEGMENTS:
            raise RobotError(f"segments must be {SEGMENTS}, got {labels}")

    @property
    def duration(self) -> float:
        """Total duration [s]."""
        return float(sum(s.duration for s in self.segments))

    def segment(self, label: str) -> Segment:
        """The segment called ``label``."""
        for s in self.segments:
            if s.label == label:
                return s
        raise RobotError(f"no segment {label!r}; valid: {SEGMENTS}")

    def trajectory(self) -> JointTrajectory:
        """All segments joined into one 5-column trajectory."""
        return concatenate([s.trajectory for s in self.segments])


def approach_direction(arm: Arm, position: object, pitch: float, yaw: float = 0.0) -> FloatArray:
    """Unit approach vector at a cut point for an approach pitch, in the arm frame.

    Args:
        arm: The arm (its yaw axis).
        position: Cut point [m].
        pitch: Approach pitch [rad] (see :func:`robot.arm.approach_pitch`).
        yaw: Heading [rad] used when the point is on the yaw axis.

    Returns:
        The unit vector: outward from the yaw axis, tilted up by ``pitch``.
    """
    p = np.asarray(position, dtype=float)
    radial = p[:2] - np.asarray(arm.geometry.yaw_axis_xy)
    r = float(np.hypot(*radial))
    u = radial / r if r > 1e-9 else np.array([math.cos(yaw), math.sin(yaw)])
    return np.array([math.cos(pitch) * u[0], math.cos(pitch) * u[1], math.sin(pitch)])


def cartesian_line(
    arm: Arm,
    q_start: object,
    goal: object,
    pitch: float,
    limits: CartesianLimits,
    dt: float = CONTROL_DT,
    tolerance_m: float = 1e-6,
) -> JointTrajectory:
    """A straight line of the cut point from FK(q_start) to ``goal`` at a fixed pitch.

    The path length follows a rest-to-rest jerk-limited Ruckig profile; every sample is solved
    in closed form on the IK branch ``q_start`` is on (so the branch never jumps), verified by
    FK; joint velocities and accelerations are central differences of the samples.

    Args:
        arm: The arm.
        q_start: Start pose [rad], on the line's start point with the given pitch.
        goal: End point of the cut point [m], arm frame.
        pitch: Approach pitch held along the line [rad].
        limits: Speed limits along the line.
        dt: Sample period [s].
        tolerance_m: Largest deviation of a sample from the line [m].

    Returns:
        The 4-joint trajectory.

    Raises:
        PlanningError: A sample leaves the joint limits or the line, or needs joint speeds
            above the arm's limits (reason "path").
        RobotError: ``q_start`` does not have the given pitch.
    """
    q0 = arm.check_q(q_start)
    start, _ = arm.fk(q0)
    end = np.asarray(goal, dtype=float)
    length = float(np.linalg.norm(end - start))
    if length < 1e-9:
        return JointTrajectory(
            dt, np.array([0.0, dt]), np.vstack([q0, q0]), np.zeros((2, 4)), np.zeros((2, 4))
        )
    direction = (end - start) / length
    s_traj = plan_trajectory([0.0], [length], limits.as_joint_limits(), dt=dt)
    points = start + np.outer(s_traj.q[:, 0], direction)
    heading = arm.geometry.yaw_sign * float(q0[0])
    branches, valid = planar_branches(arm.geometry, points, pitch, heading)
    # follow the branch q_start is on: unwrap each joint along the line, then shift by whole
    # turns so that the first sample is q_start
    unwrapped = np.unwrap(branches, axis=1)
    turns = np.round((q0[None, :] - unwrapped[:, 0, :]) / (2.0 * math.pi))
    unwrapped = unwrapped + 2.0 * math.pi * turns[:, None, :]
    gap = np.max(np.abs(unwrapped[:, 0, :] - q0[None, :]), axis=1)
    k = int(np.argmin(gap))
    if gap[k] > 1e-4 or not valid[k, 0]:
        raise RobotError(
            f"q_start is not on the line's start with pitch {pitch:.4f} rad "
            f"(nearest branch {gap[k]:.2e} rad away)"
        )
    qs = unwrapped[k]
    qs[0] = q0
    inside = np.all((qs >= arm.lower - 1e-9) & (qs <= arm.upper + 1e-9), axis=1) & valid[k]
    if not np.all(inside):
        first = int(np.argmin(inside))
        raise PlanningError(
            "path",
            f"the straight line from {start.round(4).tolist()} to {end.round(4).tolist()} "
            f"leaves the joint limits (or the workspace) at s = {s_traj.q[first, 0]:.4f} m",
        )
    for i in range(qs.shape[0]):  # verify the closed form by FK
        p, _ = arm.fk(qs[i])
        if np.linalg.norm(p - points[i]) > tolerance_m:
            raise PlanningError("path", f"line sample {i} is at {p}, not {points[i]} [m]")
    qds = np.asarray(np.gradient(qs, dt, axis=0))
    qds[0] = qds[-1] = 0.0  # the path parameter starts and ends at rest
    if np.any(np.abs(qds) > arm.limits.velocity * (1.0 + 1e-3)):
        worst = np.max(np.abs(qds) / arm.limits.velocity)
        raise PlanningError(
            "path", f"the straight line needs {worst:.2f}x the joint speed limits (singularity)"
        )
    qdds = np.asarray(np.gradient(qds, dt, axis=0))
    qdds[0] = qdds[-1] = 0.0
    return JointTrajectory(dt, s_traj.t, qs, qds, qdds)


def _with_clipper(arm_traj: JointTrajectory, clipper: FloatArray | float) -> JointTrajectory:
    """Append a clipper column (a constant or one value per sample) to an arm trajectory."""
    n = arm_traj.t.size
    c = np.broadcast_to(np.asarray(clipper, dtype=float), (n,)).reshape(n, 1)
    z = np.zeros((n, 1))
    return JointTrajectory(
        arm_traj.dt,
        arm_traj.t,
        np.hstack([arm_traj.q, c]),
        np.hstack([arm_traj.qd, z]),
        np.hstack([arm_traj.qdd, z]),
    )


def _clipper_move(
    arm: Arm, q: FloatArray, start: float, goal: float, dwell_s: float, dt: float
) -> JointTrajectory:
    """The arm holds ``q`` while the clipper moves from ``start`` to ``goal`` [m], then waits."""
    c = plan_trajectory([start], [goal], arm.clipper.limits, dt=dt)
    n_extra = math.ceil(dwell_s / dt - 1e-9)
    t = np.concatenate([c.t, c.t[-1] + dt * np.arange(1, n_extra + 1)])
    cq = np.concatenate([c.q[:, 0], np.full(n_extra, goal)])
    cqd = np.concatenate([c.qd[:, 0], np.zeros(n_extra)])
    cqdd = np.concatenate([c.qdd[:, 0], np.zeros(n_extra)])
    qs = np.repeat(q.reshape(1, 4), t.size, axis=0)
    zeros = np.zeros_like(qs)
    return JointTrajectory(
        dt,
        t,
        np.hstack([qs, cq[:, None]]),
        np.hstack([zeros, cqd[:, None]]),
        np.hstack([zeros, cqdd[:, None]]),
    )


def _require(result: IKResult, what: str, position: FloatArray) -> FloatArray:
    if not result.success:
        raise PlanningError(
            result.reason,
            f"no {what} pose for {np.round(position, 4).tolist()} [m]: {result.reason} "
            f"(best error {result.position_error_m * 1e3:.1f} mm)",
        )
    return result.q


def plan_harvest(
    arm: Arm,
    q_start: object,
    cut_position: object,
    drop_position: object,
    *,
    clipper_start: float | None = None,
    config: HarvestConfig | None = None,
) -> HarvestPlan:
    """Plan the whole motion for one bloom, from a pose at rest to the drop pose.

    Args:
        arm: The arm.
        q_start: Current joint values [rad] (at rest).
        cut_position: Where the stem is cut [m], arm frame.
        drop_position: Where the cut point opens over the bin [m], arm frame.
        clipper_start: Current clipper command [m]; default: open.
        config: Offsets, pitches, speeds and dwells; default :class:`HarvestConfig`.

    Returns:
        The plan (see :data:`SEGMENTS`).

    Raises:
        PlanningError: No approach pitch of the config gives a whole motion (the reason of the
            first pitch's failure is reported), or the drop pose is unreachable.
        RobotError: Malformed input.
    """
    cfg = config if config is not None else HarvestConfig()
    q0 = arm.check_q(q_start)
    cut = np.asarray(cut_position, dtype=float)
    drop = np.asarray(drop_position, dtype=float)
    for name, v in (("cut_position", cut), ("drop_position", drop)):
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise RobotError(f"{name} must be 3 finite values [m], got {v.tolist()}")
    c_open = arm.clipper.open
    c0 = c_open if clipper_start is None else float(clipper_start)
    # fail early when the bin is out of reach (each plan re-solves the drop pose on the branch
    # nearest its retreat pose, which keeps the move to the bin short)
    _require(solve_ik(arm, drop, cfg.drop_pitch, q0), "drop", drop)

    first_error: PlanningError | None = None
    for pitch in _pitch_order(arm, q0, cut, drop, cfg):
        try:
            return _plan_with_pitch(arm, q0, c0, cut, drop, pitch, cfg)
        except PlanningError as exc:
            first_error = first_error or exc
    assert first_error is not None
    raise PlanningError(
        first_error.reason,
        f"no harvest motion for {np.round(cut, 4).tolist()} at pitches {list(cfg.pitches)}: "
        f"{first_error}",
    )


def _pitch_order(
    arm: Arm, q0: FloatArray, cut: FloatArray, drop: FloatArray, cfg: HarvestConfig
) -> list[float]:
    """The config's pitches, quickest estimated motion first (plus the tilt penalty).

    The estimate is the time-optimal durations start -> pre-cut -> drop (the lines and the
    clipper take the same time at every pitch); pitches whose pre-cut pose has no IK go last,
    in config order, so that the first failure's reason is still reported.
    """
    scored: list[tuple[float, int, float]] = []
    for i, pitch in enumerate(float(p) for p in cfg.pitches):
        precut = cut - cfg.precut_offset_m * approach_direction(arm, cut, pitch, float(q0[0]))
        pre = solve_ik(arm, precut, pitch, q0)
        cost = math.inf
        if pre.success:
            back = solve_ik(arm, drop, cfg.drop_pitch, pre.q)
            to_drop = trajectory_duration(pre.q, back.q, arm.limits) if back.success else 0.0
            cost = (
                trajectory_duration(q0, pre.q, arm.limits)
                + to_drop
                + cfg.pitch_penalty_s_per_rad * abs(pitch)
            )
        scored.append((cost, i, pitch))
    return [p for _, _, p in sorted(scored)]


def _carry_limits(arm: Arm, cfg: HarvestConfig) -> JointLimits:
    f = cfg.carry_acceleration_scale
    lim = arm.limits
    return JointLimits(lim.velocity, lim.acceleration * f, lim.jerk * f)


def _transit_pose(arm: Arm, point: FloatArray, q_near: FloatArray, radius: float) -> FloatArray:
    """A folded pose at the same yaw and height as ``point``, its cut point ``radius`` out."""
    xy = point[:2]
    r = float(np.linalg.norm(xy))
    if r <= radius:
        return q_near
    fold = np.array([xy[0] * radius / r, xy[1] * radius / r, point[2]])
    return _require(solve_ik(arm, fold, None, q_near), "transit", fold)


def _plan_with_pitch(
    arm: Arm,
    q0: FloatArray,
    c0: float,
    cut: FloatArray,
    drop: FloatArray,
    pitch: float,
    cfg: HarvestConfig,
) -> HarvestPlan:
    c_closed, dt = arm.clipper.closed, cfg.dt
    c_open = _approach_opening(arm, cfg)
    d = approach_direction(arm, cut, pitch, yaw=float(q0[0]))
    precut = cut - cfg.precut_offset_m * d
    q_pre = _require(solve_ik(arm, precut, pitch, q0), "pre-cut", precut)
    _require(solve_ik(arm, cut, pitch, q_pre), "cut", cut)  # names the reason if unreachable
    approach = cartesian_line(arm, q_pre, cut, pitch, cfg.line, dt)
    q_cut = approach.q[-1]  # the IK branch continuous with the line
    limits5 = arm.limits.stacked(arm.clipper.limits)
    if cfg.transit_radius_m is None:
        to_pre = plan_trajectory(np.append(q0, c0), np.append(q_pre, c_open), limits5, dt=dt)
    else:
        q_in = _transit_pose(arm, precut, q_pre, cfg.transit_radius_m)
        to_pre = plan_waypoints(
            np.append(q0, c0),
            [np.append(q_in, c_open), np.append(q_pre, c_open)],
            limits5,
            dt=dt,
            blend_s=cfg.transit_blend_s,
        )
    carry = plan_carry(arm, q_cut, pitch, drop, cfg)
    segments = (
        Segment("to_precut", to_pre),
        Segment("approach", _with_clipper(approach, c_open)),
        Segment("close", _clipper_move(arm, q_cut, c_open, c_closed, cfg.cut_dwell_s, dt)),
        *carry,
    )
    return HarvestPlan(
        segments=segments,
        cut_position=cut,
        pitch=pitch,
        q_precut=q_pre,
        q_cut=q_cut,
        q_drop=carry[-1].trajectory.q[-1, :4].copy(),
    )


def _approach_opening(arm: Arm, cfg: HarvestConfig) -> float:
    """The clipper command the jaws approach with [m]."""
    opening = arm.clipper.open if cfg.approach_opening_m is None else cfg.approach_opening_m
    if not arm.clipper.closed < opening <= arm.clipper.open:
        raise RobotError(
            f"approach_opening_m must be in ({arm.clipper.closed}, {arm.clipper.open}] [m], "
            f"got {opening}"
        )
    return opening


def _closed_pose(
    arm: Arm, q_closed: object, pitch: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The pose the jaws closed in, its cut point and the approach direction there."""
    q = arm.check_q(q_closed)
    cut, _ = arm.fk(q)
    return q, cut, approach_direction(arm, cut, pitch, yaw=float(q[0]))


def plan_carry(
    arm: Arm, q_cut: object, pitch: float, drop_position: object, config: HarvestConfig
) -> tuple[Segment, Segment, Segment]:
    """Retreat along the approach with the jaws closed, carry to the bin and open there.

    Args:
        arm: The arm.
        q_cut: The pose the jaws closed in [rad], on a line of the given pitch (a planned pose:
            the end of ``approach`` or of a probe's ``advance``).
        pitch: The approach pitch [rad].
        drop_position: Where the cut point opens over the bin [m], arm frame.
        config: Offsets, speeds and dwells.

    Returns:
        The ``retract``, ``to_bin`` and ``open`` segments.

    Raises:
        PlanningError: The retreat or the drop pose is out of reach.
    """
    cfg = config
    c_open, c_closed, dt = arm.clipper.open, arm.clipper.closed, cfg.dt
    q, cut, d = _closed_pose(arm, q_cut, pitch)
    drop = np.asarray(drop_position, dtype=float)
    retreat_goal = cut - cfg.retract_offset_m * d
    retract = cartesian_line(arm, q, retreat_goal, pitch, cfg.line, dt)
    q_drop = _require(solve_ik(arm, drop, cfg.drop_pitch, retract.q[-1]), "drop", drop)
    if cfg.transit_radius_m is None:
        to_bin = plan_trajectory(retract.q[-1], q_drop, _carry_limits(arm, cfg), dt=dt)
    else:
        q_out = _transit_pose(arm, retreat_goal, retract.q[-1], cfg.transit_radius_m)
        to_bin = plan_waypoints(
            retract.q[-1],
            [q_out, q_drop],
            _carry_limits(arm, cfg),
            dt=dt,
            blend_s=cfg.transit_blend_s,
        )
    return (
        Segment("retract", _with_clipper(retract, c_closed)),
        Segment("to_bin", _with_clipper(to_bin, c_closed)),
        Segment("open", _clipper_move(arm, q_drop, c_closed, c_open, cfg.drop_dwell_s, dt)),
    )


def plan_regrip(
    arm: Arm,
    q_closed: object,
    pitch: float,
    config: HarvestConfig,
    *,
    advance_m: float = 0.0,
    back_m: float = 0.0,
    lateral_m: float = 0.0,
    opening_m: float | None = None,
) -> tuple[Segment, ...]:
    """Open the jaws and close them again on the stem, after a close that went wrong.

    The clipper's encoder tells two failures apart: jaws shut on nothing (the stem stands
    deeper than estimated, or nearer, in the throat behind the pads: ``advance_m`` reaches for
    it) and jaws stopped wide (a neighbouring stem is between them as well: back off ``back_m``
    out of the stems, come in again centred ``lateral_m`` to the side with the jaws only
    ``opening_m`` open, so that they pass outside it).

    Args:
        arm: The arm.
        q_closed: The pose the jaws closed in [rad] (a planned pose on a line of ``pitch``).
        pitch: The approach pitch [rad].
        config: Speeds and dwells.
        advance_m: How much deeper than before the jaws close [m]; negative: nearer.
        back_m: How far to back off along the approach before coming in again [m] (>= 0).
        lateral_m: Where the jaws close, to the side of the last close [m], along the
            clipper's y axis (towards the left jaw); needs ``back_m`` > 0.
        opening_m: Half-gap the jaws come in with [m]; None: the config's approach opening.

    Returns:
        The segments: ``reopen``, then ``back_off`` and ``narrow`` when asked, ``advance``,
        ``close``.

    Raises:
        PlanningError: A point of the lines is out of reach.
        RobotError: A negative back-off, or an opening outside the clipper's range.
    """
    if back_m < 0:
        raise RobotError(f"back_m must be >= 0 [m], got {back_m}")
    if lateral_m != 0 and not back_m > 0:
        raise RobotError("a sideways regrip (lateral_m) must back off first (back_m > 0)")
    cfg = config
    c_closed, dt = arm.clipper.closed, cfg.dt
    c_open = _approach_opening(arm, cfg)
    opening = c_open if opening_m is None else float(opening_m)
    if not c_closed < opening <= arm.clipper.open:
        raise RobotError(
            f"opening_m must be in ({c_closed}, {arm.clipper.open}] [m], got {opening}"
        )
    q, cut, d = _closed_pose(arm, q_closed, pitch)
    side = arm.cut_pose(q)[:3, 1]
    goal = cut + advance_m * d + lateral_m * side
    segments = [Segment("reopen", _clipper_move(arm, q, c_closed, c_open, 0.0, dt))]
    if back_m > 0:
        back = cartesian_line(arm, q, cut - back_m * d, pitch, cfg.line, dt)
        q = back.q[-1]
        segments.append(Segment("back_off", _with_clipper(back, c_open)))
    if opening != c_open:
        segments.append(Segment("narrow", _clipper_move(arm, q, c_open, opening, 0.0, dt)))
    advance = cartesian_line(arm, q, goal, pitch, cfg.line, dt)
    q_end = advance.q[-1]
    segments += [
        Segment("advance", _with_clipper(advance, opening)),
        Segment("close", _clipper_move(arm, q_end, opening, c_closed, cfg.cut_dwell_s, dt)),
    ]
    return tuple(segments)


def order_targets(
    points: Sequence[object] | FloatArray, start: object | None = None, *, passes: int = 10
) -> list[int]:
    """An order of the targets that shortens the open path through them.

    Nearest neighbour from ``start`` (or from the first point), improved by 2-opt moves until
    none shortens the path (at most ``passes`` sweeps). Euclidean distance: pass cut points
    [m], or joint values [rad] for a joint-space order.

    Args:
        points: Targets, shape (N, d).
        start: Where the path starts, shape (d,); None starts at the best first target.
        passes: Largest number of 2-opt sweeps.

    Returns:
        Indices into ``points``, in harvest order.
    """
    pts = np.asarray(points, dtype=float)
    if pts.size == 0:
        return []
    if pts.ndim != 2 or not np.all(np.isfinite(pts)):
        raise RobotError(f"points must be finite with shape (N, d), got {pts.shape}")
    n = pts.shape[0]
    nodes = pts if start is None else np.vstack([np.asarray(start, dtype=float), pts])
    dist = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
    off = 0 if start is None else 1
    # nearest neighbour from the start node (or from the first point)
    current = 0
    path = [0]
    left = set(range(1, n + off))
    while left:
        nxt = min(left, key=lambda j: dist[current, j])
        path.append(nxt)
        left.remove(nxt)
        current = nxt
    fixed = 1 if start is not None else 0  # a given start stays first
    for _ in range(passes):
        improved = False
        for i in range(fixed, len(path) - 1):
            for k in range(i + 1, len(path)):
                a = dist[path[i - 1], path[i]] if i > 0 else 0.0
                b = dist[path[k], path[k + 1]] if k + 1 < len(path) else 0.0
                a2 = dist[path[i - 1], path[k]] if i > 0 else 0.0
                b2 = dist[path[i], path[k + 1]] if k + 1 < len(path) else 0.0
                if a2 + b2 < a + b - 1e-12:
                    path[i : k + 1] = path[i : k + 1][::-1]
                    improved = True
        if not improved:
            break
    return [j - off for j in path[fixed:]]


def path_length(
    points: Sequence[object] | FloatArray, order: Sequence[int], start: object | None = None
) -> float:
    """Length of the open path through ``points`` in ``order`` (from ``start`` if given)."""
    pts = np.asarray(points, dtype=float)[list(order)]
    if start is not None:
        pts = np.vstack([np.asarray(start, dtype=float), pts])
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
