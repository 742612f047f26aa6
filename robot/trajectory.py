"""Time-optimal, jerk-limited joint trajectories (Ruckig), sampled at the control rate.

Ruckig's community version plans one segment from any state to any target state; a sequence
of waypoints is a chain of such segments that stops at each waypoint unless given waypoint
velocities (intermediate waypoints inside one Ruckig call need its paid/cloud version).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import ruckig

from robot.arm import FloatArray, JointLimits
from robot.errors import RobotError

#: Default control period [s]: the physics step of the scene (500 Hz).
CONTROL_DT = 0.002


@dataclass(frozen=True)
class JointTrajectory:
    """A joint trajectory sampled every ``dt``; the last sample is the exact final state.

    Attributes:
        dt: Sample period [s].
        t: Sample times from 0 [s], shape (N,); t[-1] is the duration.
        q: Positions, shape (N, dof) [rad or m].
        qd: Velocities, shape (N, dof) [rad/s or m/s].
        qdd: Accelerations, shape (N, dof) [rad/s^2 or m/s^2].
    """

    dt: float
    t: FloatArray
    q: FloatArray
    qd: FloatArray
    qdd: FloatArray

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise RobotError(f"dt must be > 0 [s], got {self.dt}")
        t = np.array(self.t, dtype=float).reshape(-1)
        arrays = {}
        for name in ("q", "qd", "qdd"):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim != 2 or arr.shape[0] != t.size:
                raise RobotError(f"{name} must have shape ({t.size}, dof), got {arr.shape}")
            arrays[name] = arr
        if len({a.shape for a in arrays.values()}) != 1:
            raise RobotError("q, qd, qdd must have the same shape")
        if t.size == 0 or np.any(np.diff(t) <= 0):
            raise RobotError("t must be non-empty and strictly increasing")
        for name, arr in (("t", t), *arrays.items()):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    def columns(self, index: slice | Sequence[int]) -> JointTrajectory:
        """The trajectory of a subset of the joints."""
        return JointTrajectory(
            self.dt, self.t, self.q[:, index], self.qd[:, index], self.qdd[:, index]
        )


def hold(q: object, duration: float, dt: float = CONTROL_DT) -> JointTrajectory:
    """Stand still at ``q`` for ``duration`` [s] (at least one sample)."""
    qa = np.asarray(q, dtype=float).reshape(1, -1)
    n = max(1, math.ceil(duration / dt - 1e-9))
    t = np.arange(n + 1) * dt
    t[-1] = max(duration, dt) if n > 0 else dt
    q_all = np.repeat(qa, n + 1, axis=0)
    return JointTrajectory(dt, t, q_all, np.zeros_like(q_all), np.zeros_like(q_all))


def _vector(value: object | None, n: int, name: str) -> FloatArray:
    if value is None:
        return np.zeros(n)
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise RobotError(f"{name} must be {n} finite values, got {value!r}")
    return arr


def ruckig_trajectory(
    q_start: object,
    q_goal: object,
    limits: JointLimits,
    *,
    v_start: object | None = None,
    a_start: object | None = None,
    v_goal: object | None = None,
    a_goal: object | None = None,
    min_duration: float | None = None,
) -> ruckig.Trajectory:
    """Plan one time-optimal, jerk-limited segment (all joints end together).

    Args:
        q_start: Start positions [rad or m], shape (dof,).
        q_goal: Goal positions, shape (dof,).
        limits: Velocity/acceleration/jerk limits of these joints.
        v_start: Start velocities (default 0).
        a_start: Start accelerations (default 0).
        v_goal: Goal velocities (default 0).
        a_goal: Goal accelerations (default 0).
        min_duration: Stretch the segment to at least this long [s].

    Returns:
        The Ruckig trajectory (``at_time(t)`` -> position, velocity, acceleration).

    Raises:
        RobotError: Malformed input, or Ruckig finds no trajectory (e.g. a goal velocity
            above the limits).
    """
    n = limits.dof
    inp = ruckig.InputParameter(n)
    inp.current_position = _vector(q_start, n, "q_start")
    inp.current_velocity = _vector(v_start, n, "v_start")
    inp.current_acceleration = _vector(a_start, n, "a_start")
    inp.target_position = _vector(q_goal, n, "q_goal")
    inp.target_velocity = _vector(v_goal, n, "v_goal")
    inp.target_acceleration = _vector(a_goal, n, "a_goal")
    inp.max_velocity = limits.velocity
    inp.max_acceleration = limits.acceleration
    inp.max_jerk = limits.jerk
    if min_duration is not None:
        inp.minimum_duration = float(min_duration)
    traj = ruckig.Trajectory(n)
    try:
        result = _calculate(inp, traj)
    except (RuntimeError, ruckig.RuckigError) as exc:  # raised on invalid input
        raise RobotError(f"Ruckig rejected the input: {exc}") from exc
    if result != ruckig.Result.Working:
        raise RobotError(f"Ruckig found no trajectory ({result}) from {inp.current_position}")
    return traj


# Ruckig 0.19.4 fails on some inputs that lie exactly on the border between two profile types
# (a rest-to-rest move of 2 a^3 / j^2, e.g. 10 mm at a = 2 m/s^2, j = 40 m/s^3): a jerk limit
# this much lower moves the input off the border and changes nothing measurable.
_BORDER_JERK_SCALE = 1.0 - 1e-6


def _calculate(inp: ruckig.InputParameter, traj: ruckig.Trajectory) -> ruckig.Result:
    try:
        return ruckig.Ruckig(inp.degrees_of_freedom).calculate(inp, traj)
    except (RuntimeError, ruckig.RuckigError):
        inp.max_jerk = [j * _BORDER_JERK_SCALE for j in inp.max_jerk]
        return ruckig.Ruckig(inp.degrees_of_freedom).calculate(inp, traj)


def sample(traj: ruckig.Trajectory, dt: float = CONTROL_DT) -> JointTrajectory:
    """Sample a Ruckig trajectory every ``dt`` [s]; the last sample is at its exact end."""
    if not dt > 0:
        raise RobotError(f"dt must be > 0 [s], got {dt}")
    duration = float(traj.duration)
    n = math.ceil(duration / dt - 1e-9)
    t = np.arange(n + 1) * dt
    if n == 0:
        t = np.array([0.0, dt])  # a zero-length move still yields a 2-sample hold
    t[-1] = max(duration, t[-2] + 1e-9) if n > 0 else dt
    rows = [traj.at_time(min(float(ti), duration)) for ti in t]
    q = np.array([r[0] for r in rows], dtype=float)
    qd = np.array([r[1] for r in rows], dtype=float)
    qdd = np.array([r[2] for r in rows], dtype=float)
    return JointTrajectory(dt, t, q, qd, qdd)


def plan_trajectory(
    q_start: object,
    q_goal: object,
    limits: JointLimits,
    *,
    dt: float = CONTROL_DT,
    v_start: object | None = None,
    a_start: object | None = None,
    v_goal: object | None = None,
    min_duration: float | None = None,
    align: bool = True,
) -> JointTrajectory:
    """A time-optimal, jerk-limited trajectory from a state to a goal, sampled every ``dt``.

    Args:
        q_start: Start positions [rad or m].
        q_goal: Goal positions.
        limits: Limits of these joints.
        dt: Control period [s].
        v_start: Start velocities (default 0).
        a_start: Start accelerations (default 0).
        v_goal: Goal velocities (default 0, i.e. stop).
        min_duration: Stretch to at least this long [s].
        align: Stretch the duration up to the next multiple of ``dt`` (at most one period
            longer), so that every sample, the last included, lies on the control grid.

    Returns:
        The sampled trajectory.
    """
    traj = ruckig_trajectory(
        q_start,
        q_goal,
        limits,
        v_start=v_start,
        a_start=a_start,
        v_goal=v_goal,
        min_duration=min_duration,
    )
    if align:
        on_grid = math.ceil(float(traj.duration) / dt - 1e-9) * dt
        if on_grid - float(traj.duration) > 1e-12:
            traj = ruckig_trajectory(
                q_start,
                q_goal,
                limits,
                v_start=v_start,
                a_start=a_start,
                v_goal=v_goal,
                min_duration=on_grid,
            )
    return sample(traj, dt)


def trajectory_duration(q_start: object, q_goal: object, limits: JointLimits) -> float:
    """Duration [s] of the rest-to-rest time-optimal trajectory (no sampling)."""
    return float(ruckig_trajectory(q_start, q_goal, limits).duration)


def concatenate(parts: Sequence[JointTrajectory]) -> JointTrajectory:
    """Join trajectories end to start (the first sample of each later part is dropped).

    Raises:
        RobotError: The parts differ in dt or dof, or a part does not start where the previous
            one ended (within 1e-9).
    """
    if not parts:
        raise RobotError("nothing to concatenate")
    first = parts[0]
    ts, qs, qds, qdds = [first.t], [first.q], [first.qd], [first.qdd]
    end = first.t[-1]
    for prev, part in itertools.pairwise(parts):
        if part.dof != first.dof or abs(part.dt - first.dt) > 1e-12:
            raise RobotError("trajectories to concatenate must share dt and dof")
        if np.max(np.abs(part.q[0] - prev.q[-1])) > 1e-9:
            raise RobotError("a trajectory does not start where the previous one ended")
        ts.append(part.t[1:] - part.t[0] + end)
        qs.append(part.q[1:])
        qds.append(part.qd[1:])
        qdds.append(part.qdd[1:])
        end = ts[-1][-1] if part.t.size > 1 else end
    return JointTrajectory(
        first.dt, np.concatenate(ts), np.vstack(qs), np.vstack(qds), np.vstack(qdds)
    )


def plan_waypoints(
    q_start: object,
    waypoints: Sequence[object],
    limits: JointLimits,
    *,
    dt: float = CONTROL_DT,
    velocities: Sequence[object | None] | None = None,
    blend_s: float = 0.0,
) -> JointTrajectory:
    """A trajectory through a sequence of waypoints, sampled every ``dt``.

    Each leg is time-optimal between its end states. By default the arm stops at every
    waypoint; ``velocities[i]`` gives a pass-through velocity at waypoint i instead (the last
    waypoint always stops). With ``blend_s``, each leg into an intermediate waypoint is left
    that long before its end, from its state there (position, velocity, acceleration), for a
    time-optimal leg to the next waypoint: the corner is cut, within the limits, by what the
    arm moves in the last ``blend_s`` of the leg.

    Args:
        q_start: Start positions (at rest) [rad or m].
        waypoints: Positions to pass, in order.
        limits: Joint limits.
        dt: Control period [s].
        velocities: Optional velocity at each waypoint (None entries = stop).
        blend_s: Time before reaching an intermediate waypoint at which the next leg starts
            [s] (>= 0; rounded down to the control grid).

    Returns:
        The sampled trajectory.
    """
    if blend_s < 0:
        raise RobotError(f"blend_s must be >= 0 [s], got {blend_s}")
    if not waypoints:
        raise RobotError("plan_waypoints needs at least one waypoint")
    if velocities is not None and len(velocities) != len(waypoints):
        raise RobotError(
            f"velocities must have one entry per waypoint ({len(waypoints)}), got {len(velocities)}"
        )
    parts = []
    q = np.asarray(q_start, dtype=float)
    v: object | None = None
    a: object | None = None
    for i, goal in enumerate(waypoints):
        last = i == len(waypoints) - 1
        v_goal = None if (velocities is None or last) else velocities[i]
        part = plan_trajectory(q, goal, limits, dt=dt, v_start=v, a_start=a, v_goal=v_goal)
        cut = 0 if last else min(math.floor(blend_s / dt + 1e-9), part.t.size - 2)
        if cut > 0:
            n = part.t.size - cut
            part = JointTrajectory(dt, part.t[:n], part.q[:n], part.qd[:n], part.qdd[:n])
        parts.append(part)
        q, v, a = part.q[-1], part.qd[-1], (part.qdd[-1] if cut > 0 else None)
    return concatenate(parts)
