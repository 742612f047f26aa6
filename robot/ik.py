"""Inverse kinematics of a cut pose: closed-form seeds, damped least squares, honest failures.

With 4 DOF (yaw, pitch, pitch, pitch) the arm controls the cut point's position and the
approach pitch; the approach's heading follows the base yaw. The closed form: yaw from atan2
(facing the target, or turned half a turn and reaching over the top), then a planar 3-link
problem with the approach pitch fixed (two elbow branches). Every candidate is wrapped into the
joint limits, the one nearest ``q0`` is refined by damped least squares on the Pinocchio model
and verified by forward kinematics: ``success`` is True only for a verified pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.arm import Arm, FloatArray, PlanarGeometry, approach_pitch
from robot.errors import RobotError

#: Reasons an IK solve reports.
OK = "ok"
OUT_OF_REACH = "out_of_reach"
JOINT_LIMIT = "joint_limit"
NOT_CONVERGED = "not_converged"
REASONS = (OK, OUT_OF_REACH, JOINT_LIMIT, NOT_CONVERGED)

_TWO_PI = 2.0 * math.pi
_PITCH_GRID = np.linspace(-math.pi, math.pi, 72, endpoint=False)


@dataclass(frozen=True)
class IKResult:
    """The answer of :func:`solve_ik`.

    Attributes:
        q: Joint values [rad] (within limits; the best attempt when success is False).
        success: True only when q is within limits and reaches the target within tolerance.
        position_error_m: Distance from the cut point at q to the target [m].
        pitch_error_rad: |pitch(q) - pitch| [rad]; 0 when the pitch was left free.
        reason: "ok", "out_of_reach" (no pose reaches it even ignoring joint limits),
            "joint_limit" (poses reach it, but none within the limits) or "not_converged".
    """

    q: FloatArray
    success: bool
    position_error_m: float
    pitch_error_rad: float
    reason: str

    def __post_init__(self) -> None:
        q = np.array(self.q, dtype=float)
        q.setflags(write=False)
        object.__setattr__(self, "q", q)
        if self.reason not in REASONS:
            raise RobotError(f"unknown IK reason {self.reason!r}; valid: {REASONS}")


def wrap_angle(x: FloatArray | float) -> FloatArray:
    """Angles wrapped into [-pi, pi) [rad]."""
    return (np.asarray(x, dtype=float) + math.pi) % _TWO_PI - math.pi


def planar_candidates(
    geometry: PlanarGeometry,
    position: FloatArray,
    pitches: FloatArray,
    heading_fallback: float = 0.0,
) -> tuple[FloatArray, FloatArray, bool]:
    """All closed-form joint solutions for a cut point and a set of approach pitches.

    Joint limits are not applied. Branches: facing the target or reaching over the top (yaw +
    pi), elbow up or down, for every pitch.

    Args:
        geometry: The arm's planar geometry.
        position: Cut point [m], arm frame.
        pitches: Approach pitches [rad] (see :func:`robot.arm.approach_pitch`), shape (K,).
        heading_fallback: Yaw heading [rad] to use when the target is on the yaw axis.

    Returns:
        (q (M, 4) [rad], pitch of each row [rad], any_geometric): the solutions that exist, and
        whether any exists at all.
    """
    pitches = np.asarray(pitches, dtype=float).reshape(-1)
    dx = position[0] - geometry.yaw_axis_xy[0]
    dy = position[1] - geometry.yaw_axis_xy[1]
    r = math.hypot(dx, dy)
    heading = math.atan2(dy, dx) if r > 1e-9 else heading_fallback
    (l1x, l1z), (l2x, l2z), (l3x, l3z) = geometry.links
    a, b = math.hypot(l1x, l1z), math.hypot(l2x, l2z)
    alpha1, alpha2 = math.atan2(l1z, l1x), math.atan2(l2z, l2x)
    s1, s2, s3 = geometry.signs
    rows, row_pitch = [], []
    for facing in (1.0, -1.0):
        yaw = heading if facing > 0 else heading + math.pi
        X = facing * r - geometry.shoulder[0]
        Z = position[2] - geometry.shoulder[1]
        phi = pitches if facing > 0 else math.pi - pitches  # in-plane approach angle
        c, s = np.cos(phi), np.sin(phi)
        wx = X - (l3x * c - l3z * s)
        wz = Z - (l3x * s + l3z * c)
        cos_g = (wx * wx + wz * wz - a * a - b * b) / (2.0 * a * b)
        ok = np.abs(cos_g) <= 1.0 + 1e-12
        if not np.any(ok):
            continue
        g0 = np.arccos(np.clip(cos_g[ok], -1.0, 1.0))
        for elbow in (1.0, -1.0):
            gamma = elbow * g0
            beta1 = np.arctan2(wz[ok], wx[ok]) - np.arctan2(
                b * np.sin(gamma), a + b * np.cos(gamma)
            )
            th1 = beta1 - alpha1
            th2 = gamma + alpha1 - alpha2
            th3 = phi[ok] - th1 - th2
            q = np.empty((th1.size, 4))
            q[:, 0] = geometry.yaw_sign * yaw
            q[:, 1], q[:, 2], q[:, 3] = s1 * th1, s2 * th2, s3 * th3
            rows.append(q)
            row_pitch.append(pitches[ok])
    if not rows:
        return np.empty((0, 4)), np.empty(0), False
    return np.vstack(rows), np.concatenate(row_pitch), True


def planar_branches(
    geometry: PlanarGeometry, points: FloatArray, pitch: float, heading_fallback: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """The four closed-form branches for many cut points at one approach pitch.

    Branches: (facing, elbow) = (+1, +1), (+1, -1), (-1, +1), (-1, -1), as in
    :func:`planar_candidates`; joint limits are not applied and angles are not unwrapped.

    Args:
        geometry: The arm's planar geometry.
        points: Cut points [m], arm frame, shape (N, 3).
        pitch: Approach pitch [rad].
        heading_fallback: Yaw heading [rad] for points on the yaw axis.

    Returns:
        (q (4, N, 4) [rad], valid (4, N) bool: whether the branch exists at that point).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    dx = pts[:, 0] - geometry.yaw_axis_xy[0]
    dy = pts[:, 1] - geometry.yaw_axis_xy[1]
    r = np.hypot(dx, dy)
    heading = np.where(r > 1e-9, np.arctan2(dy, dx), heading_fallback)
    (l1x, l1z), (l2x, l2z), (l3x, l3z) = geometry.links
    a, b = math.hypot(l1x, l1z), math.hypot(l2x, l2z)
    alpha1, alpha2 = math.atan2(l1z, l1x), math.atan2(l2z, l2x)
    s1, s2, s3 = geometry.signs
    q = np.empty((4, pts.shape[0], 4))
    valid = np.empty((4, pts.shape[0]), dtype=bool)
    k = 0
    for facing in (1.0, -1.0):
        yaw = heading if facing > 0 else heading + math.pi
        X = facing * r - geometry.shoulder[0]
        Z = pts[:, 2] - geometry.shoulder[1]
        phi = pitch if facing > 0 else math.pi - pitch
        c, s = math.cos(phi), math.sin(phi)
        wx = X - (l3x * c - l3z * s)
        wz = Z - (l3x * s + l3z * c)
        cos_g = (wx * wx + wz * wz - a * a - b * b) / (2.0 * a * b)
        ok = np.abs(cos_g) <= 1.0 + 1e-12
        g0 = np.arccos(np.clip(cos_g, -1.0, 1.0))
        for elbow in (1.0, -1.0):
            gamma = elbow * g0
            beta1 = np.arctan2(wz, wx) - np.arctan2(b * np.sin(gamma), a + b * np.cos(gamma))
            th1 = beta1 - alpha1
            th2 = gamma + alpha1 - alpha2
            q[k, :, 0] = geometry.yaw_sign * yaw
            q[k, :, 1], q[k, :, 2], q[k, :, 3] = s1 * th1, s2 * th2, s3 * (phi - th1 - th2)
            valid[k] = ok
            k += 1
    return q, valid


def wrap_into_limits(
    q: FloatArray, lower: FloatArray, upper: FloatArray, reference: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Shift each angle by multiples of 2 pi into [lower, upper], nearest ``reference``.

    Returns:
        (wrapped q (M, 4) [rad], feasible (M,) bool).
    """
    # the shift that brings q closest to the reference, then one turn either way
    base = q + _TWO_PI * np.round((reference - q) / _TWO_PI)
    best = base.copy()
    best_in = (base >= lower) & (base <= upper)
    for k in (-1.0, 1.0):
        alt = base + k * _TWO_PI
        alt_in = (alt >= lower) & (alt <= upper)
        take = alt_in & ~best_in
        best = np.where(take, alt, best)
        best_in |= alt_in
    return best, np.all(best_in, axis=1)


def _pitch_row(arm: Arm, q: FloatArray, position: FloatArray) -> tuple[FloatArray, float]:
    """d pitch / dq (4,) and the facing sign (+1 facing the target, -1 over the top)."""
    g = arm.geometry
    heading = g.yaw_sign * q[0]
    radial = position[:2] - np.asarray(g.yaw_axis_xy)
    facing = 1.0 if radial[0] * math.cos(heading) + radial[1] * math.sin(heading) >= 0 else -1.0
    return facing * np.array([0.0, *g.signs]), facing


def pitch_jacobian(arm: Arm, q: FloatArray, position: FloatArray) -> FloatArray:
    """d(approach pitch)/dq (4,) [rad/rad] at ``q`` for a cut point at ``position`` [m]."""
    row, _ = _pitch_row(arm, q, position)
    return row


def _errors(
    arm: Arm, q: FloatArray, target: FloatArray, pitch: float | None
) -> tuple[FloatArray, float]:
    """(position error vector [m], signed pitch error [rad]; 0 when pitch is None)."""
    p, a = arm.fk(q)
    if pitch is None:
        return target - p, 0.0
    heading = arm.geometry.yaw_sign * float(q[0])
    actual = approach_pitch(p, a, arm.geometry.yaw_axis_xy, heading)
    return target - p, float(wrap_angle(pitch - actual))


def refine(
    arm: Arm,
    q_start: FloatArray,
    target: FloatArray,
    pitch: float | None,
    *,
    tolerance_m: float = 1e-5,
    tolerance_rad: float = 1e-4,
    max_iterations: int = 60,
    damping: float = 1e-3,
    pitch_weight_m: float = 0.2,
) -> FloatArray:
    """Damped least squares on position (and pitch) from ``q_start``, clamped to the limits.

    Args:
        arm: The arm.
        q_start: Start joint values [rad].
        target: Cut point [m], arm frame.
        pitch: Approach pitch [rad] or None (position only).
        tolerance_m: Stop when the position error is below this [m].
        tolerance_rad: ... and the pitch error below this [rad].
        max_iterations: Iteration cap.
        damping: DLS damping lambda [m].
        pitch_weight_m: Metres a radian of pitch error weighs against position error.

    Returns:
        The refined joint values [rad] (within limits).
    """
    q = np.clip(q_start, arm.lower, arm.upper)
    lam2 = damping * damping
    for _ in range(max_iterations):
        e_pos, e_pitch = _errors(arm, q, target, pitch)
        if np.linalg.norm(e_pos) < tolerance_m and abs(e_pitch) < tolerance_rad:
            break
        J = arm.position_jacobian(q)
        e = e_pos
        if pitch is not None:
            row, _ = _pitch_row(arm, q, target)
            J = np.vstack([J, pitch_weight_m * row])
            e = np.append(e_pos, pitch_weight_m * e_pitch)
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(J.shape[0]), e)
        q = np.clip(q + dq, arm.lower, arm.upper)
    return q


def solve_ik(
    arm: Arm,
    position: object,
    pitch: float | None = None,
    q0: object | None = None,
    *,
    tolerance_m: float = 1e-4,
    tolerance_rad: float = 1e-3,
) -> IKResult:
    """Joint values that put the cut point at ``position`` with the approach ``pitch``.

    Args:
        arm: The arm.
        position: Cut point [m] in the arm frame (the frame of the arm MJCF), shape (3,).
        pitch: Approach pitch [rad] (0 = horizontal pointing away from the base, + upward;
            see :func:`robot.arm.approach_pitch`); None leaves the approach free.
        q0: Joint values [rad] the answer should be near (e.g. the current state); default:
            the middle of the joint ranges.
        tolerance_m: Largest position error of a successful answer [m].
        tolerance_rad: Largest pitch error of a successful answer [rad].

    Returns:
        The IKResult; success=False with a reason rather than a wrong pose.

    Raises:
        RobotError: position, pitch or q0 are malformed (wrong shape, not finite).
    """
    target = np.asarray(position, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise RobotError(f"position must be 3 finite values [m], got {position!r}")
    if pitch is not None and not math.isfinite(pitch):
        raise RobotError(f"pitch must be finite [rad] or None, got {pitch!r}")
    mid = 0.5 * (arm.lower + arm.upper)
    reference = mid if q0 is None else arm.check_q(q0)
    g = arm.geometry
    heading0 = g.yaw_sign * float(reference[0])
    if pitch is None:
        pitches = _free_pitches(arm, target, reference, heading0)
    else:
        pitches = np.array([float(pitch)])
    cands, _, geometric = planar_candidates(g, target, pitches, heading0)
    if not geometric:
        q_best = np.clip(_pointing_pose(arm, target, heading0), arm.lower, arm.upper)
        return _result(arm, q_best, target, pitch, OUT_OF_REACH, tolerance_m, tolerance_rad)
    wrapped, feasible = wrap_into_limits(cands, arm.lower, arm.upper, reference)
    span = arm.upper - arm.lower
    if np.any(feasible):
        ok = wrapped[feasible]
        cost = np.sum(((ok - reference) / span) ** 2, axis=1)
        for idx in np.argsort(cost)[:3]:
            q = refine(arm, ok[idx], target, pitch)
            res = _result(arm, q, target, pitch, OK, tolerance_m, tolerance_rad)
            if res.success:
                return res
        return _result(arm, q, target, pitch, NOT_CONVERGED, tolerance_m, tolerance_rad)
    # Poses exist but violate limits: the limits may still allow a pose between the sampled
    # pitches (free pitch), so try DLS from the least-violating candidates before giving up.
    violation = np.sum(
        np.maximum(arm.lower - wrapped, 0.0) + np.maximum(wrapped - arm.upper, 0.0), axis=1
    )
    best_q = np.clip(wrapped[int(np.argmin(violation))], arm.lower, arm.upper)
    if pitch is None:
        for idx in np.argsort(violation)[:3]:
            q = refine(arm, wrapped[idx], target, None, max_iterations=40)
            res = _result(arm, q, target, None, OK, tolerance_m, tolerance_rad)
            if res.success:
                return res
    return _result(arm, best_q, target, pitch, JOINT_LIMIT, tolerance_m, tolerance_rad)


def _free_pitches(
    arm: Arm, target: FloatArray, reference: FloatArray, heading: float
) -> FloatArray:
    """Pitches to try when the approach is free: a grid, the reference's, and the edges of
    the geometrically reachable pitch intervals (where a grid can miss a narrow one)."""
    g = arm.geometry
    ref_pitch = arm.pitch(reference)
    extra = [ref_pitch, 0.0]
    (l1x, l1z), (l2x, l2z), (l3x, l3z) = g.links
    a, b, c = math.hypot(l1x, l1z), math.hypot(l2x, l2z), math.hypot(l3x, l3z)
    alpha3 = math.atan2(l3z, l3x)
    dx = target[0] - g.yaw_axis_xy[0]
    dy = target[1] - g.yaw_axis_xy[1]
    r = math.hypot(dx, dy)
    for facing in (1.0, -1.0):
        X = facing * r - g.shoulder[0]
        Z = target[2] - g.shoulder[1]
        t = math.hypot(X, Z)
        if t < 1e-9:
            continue
        ang = math.atan2(Z, X)
        for d in (a + b, abs(a - b)):
            cos_v = (t * t + c * c - d * d) / (2.0 * t * c)
            if abs(cos_v) > 1.0:
                continue
            for sign in (1.0, -1.0):
                for inset in (1e-6, 0.02, 0.06):
                    # in-plane approach angle on the edge, nudged inside the reachable side
                    nudge = inset if d == a + b else -inset
                    phi = ang - alpha3 + sign * (math.acos(cos_v) - nudge)
                    extra.append(phi if facing > 0 else math.pi - phi)
    return np.concatenate([_PITCH_GRID, np.asarray(wrap_angle(np.array(extra)))])


def _pointing_pose(arm: Arm, target: FloatArray, heading: float) -> FloatArray:
    """All links aligned toward the target: the nearest a too-far target can get."""
    g = arm.geometry
    dx, dy = target[0] - g.yaw_axis_xy[0], target[1] - g.yaw_axis_xy[1]
    r = math.hypot(dx, dy)
    yaw = math.atan2(dy, dx) if r > 1e-9 else heading
    elev = math.atan2(target[2] - g.shoulder[1], r - g.shoulder[0])
    return np.array([g.yaw_sign * yaw, g.signs[0] * elev, 0.0, 0.0])


def _result(
    arm: Arm,
    q: FloatArray,
    target: FloatArray,
    pitch: float | None,
    reason: str,
    tolerance_m: float,
    tolerance_rad: float,
) -> IKResult:
    """Verify ``q`` by FK; a claimed success that does not verify becomes not_converged."""
    e_pos, e_pitch = _errors(arm, q, target, pitch)
    pos_err, pitch_err = float(np.linalg.norm(e_pos)), abs(e_pitch)
    good = pos_err <= tolerance_m and pitch_err <= tolerance_rad and arm.within_limits(q)
    if reason == OK and not good:
        reason = NOT_CONVERGED
    return IKResult(
        q=q,
        success=reason == OK,
        position_error_m=pos_err,
        pitch_error_rad=pitch_err,
        reason=reason,
    )
