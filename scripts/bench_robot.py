"""Benchmark the robot package: IK, Ruckig, harvest motion duration and MuJoCo tracking.

Figures (medians of repeated runs on this machine; wall-clock ones say "wall"):
- one IK solve (random reachable targets from random joint values, random start), with the
  approach pitch given and left free;
- one 5-DOF Ruckig trajectory (4 joints + clipper; ``ruckig_trajectory`` incl. its Python
  set-up, and the bare ``Ruckig.calculate``);
- FK and the frame Jacobian;
- the simulated duration of the harvest motion for one bloom (pre-cut, approach, close,
  retract, to the bin, open) at the middle of the scene's bloom region, from the drop pose and
  from home, and over a grid of the region; the wall time to plan it;
- the largest cut-point tracking error of MuJoCo's position servos playing that plan.

Usage:
    python scripts/bench_robot.py [--repeat 2000] [--json out.json]
"""

from __future__ import annotations

import sim.gl  # noqa: F401  (first: the headless GL backend is chosen before MuJoCo loads)

# isort: split
import argparse
import itertools
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import ruckig

from robot import (
    Arm,
    HarvestPlan,
    PlanningError,
    plan_harvest,
    ruckig_trajectory,
    servo_ctrl,
    solve_ik,
)

#: The arm frame of the scene (sim/scene.py mounts the arm yawed -90 deg at the world origin):
#: world +x (the plant) is the arm's +y; the bin at world (0, -0.6, 0) is at arm (0.6, 0, 0).
DROP = np.array([0.6, 0.0, 0.55])
BLOOM = np.array([0.0, 0.65, 0.8])


def median_us(fn: Callable[[int], object], repeat: int) -> float:
    """Median wall time of fn(i) over ``repeat`` calls [us]."""
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times)


def track(arm: Arm, plan: HarvestPlan) -> dict[str, float]:
    """Play a plan through MuJoCo's servos; the largest cut-point error per segment [m]."""
    model = mujoco.MjModel.from_xml_path(str(arm.mjcf_path))
    data = mujoco.MjData(model)
    sid = model.site("cut_point").id
    first = plan.segments[0].trajectory
    data.qpos[:4], data.qpos[4:6] = first.q[0, :4], first.q[0, 4]
    data.ctrl[:4], data.ctrl[4] = first.q[0, :4], first.q[0, 4]
    mujoco.mj_forward(model, data)
    out: dict[str, float] = {}
    peak_force = np.zeros(4)
    for seg in plan.segments:
        traj = seg.trajectory
        ctrl = servo_ctrl(arm, traj.q[:, :4], traj.qd[:, :4], traj.qdd[:, :4])
        worst = 0.0
        for i in range(1, traj.t.size):
            data.ctrl[:4], data.ctrl[4] = ctrl[i], traj.q[i, 4]
            mujoco.mj_step(model, data)
            planned, _ = arm.fk(traj.q[i, :4])
            worst = max(worst, float(np.linalg.norm(data.site_xpos[sid] - planned)))
            peak_force = np.maximum(peak_force, np.abs(data.actuator_force[:4]))
        out[seg.label] = worst
    out["peak_force_fraction"] = float(np.max(peak_force / arm.servo.force_limit))
    return out


def _rounded(value: object) -> object:
    """Floats rounded to 4 decimals, in nested dicts and lists (for printing)."""
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print (and optionally write) the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2000, help="calls per timing [count]")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    n = args.repeat
    arm = Arm.load()
    rng = np.random.default_rng(0)

    qs = rng.uniform(arm.lower, arm.upper, size=(n, 4))
    q0s = rng.uniform(arm.lower, arm.upper, size=(n, 4))
    targets = [arm.fk(q)[0] for q in qs]
    pitches = [arm.pitch(q) for q in qs]
    ok_pitch = sum(solve_ik(arm, targets[i], pitches[i], q0s[i]).success for i in range(n))
    ok_free = sum(solve_ik(arm, targets[i], None, q0s[i]).success for i in range(n))

    limits5 = arm.limits.stacked(arm.clipper.limits)
    lo = np.append(arm.lower, arm.clipper.closed)
    hi = np.append(arm.upper, arm.clipper.open)
    starts, goals = rng.uniform(lo, hi, size=(n, 5)), rng.uniform(lo, hi, size=(n, 5))
    otg = ruckig.Ruckig(5)
    traj = ruckig.Trajectory(5)
    inputs = []
    for s, g in zip(starts, goals, strict=True):
        inp = ruckig.InputParameter(5)
        inp.current_position, inp.target_position = s, g
        inp.max_velocity, inp.max_acceleration = limits5.velocity, limits5.acceleration
        inp.max_jerk = limits5.jerk
        inputs.append(inp)

    q_drop = solve_ik(arm, DROP, 0.0, arm.home).q
    plan = plan_harvest(arm, q_drop, BLOOM, DROP)
    plan_home = plan_harvest(arm, arm.home, BLOOM, DROP)
    grid: list[float] = []
    slow: list[dict[str, object]] = []
    unreachable: list[dict[str, object]] = []
    for x, y, z in itertools.product(  # arm frame: x lateral, y out into the plant
        (-0.2, 0.0, 0.2), np.linspace(0.3, 0.9, 4), np.linspace(0.35, 1.2, 4)
    ):
        try:
            grid.append(plan_harvest(arm, q_drop, (x, y, z), DROP).duration)
            if grid[-1] > 5.0:
                slow.append({"target": [x, y, z], "duration_s": grid[-1]})
        except PlanningError as exc:
            unreachable.append({"target": [x, y, z], "reason": exc.reason})
    tracking = track(arm, plan)

    n_plan = max(5, n // 200)
    figures = {
        "ik_success_pitch": ok_pitch / n,
        "ik_success_free_pitch": ok_free / n,
        "ik_solve_pitch_wall_us": median_us(
            lambda i: solve_ik(arm, targets[i], pitches[i], q0s[i]), n
        ),
        "ik_solve_free_pitch_wall_us": median_us(
            lambda i: solve_ik(arm, targets[i], None, q0s[i]), n
        ),
        "ruckig_5dof_wall_us": median_us(
            lambda i: ruckig_trajectory(starts[i], goals[i], limits5), n
        ),
        "ruckig_5dof_calculate_only_wall_us": median_us(
            lambda i: otg.calculate(inputs[i], traj), n
        ),
        "fk_wall_us": median_us(lambda i: arm.fk(qs[i]), n),
        "jacobian_wall_us": median_us(lambda i: arm.jacobian(qs[i]), n),
        "harvest_one_bloom_s": plan.duration,
        "harvest_one_bloom_from_home_s": plan_home.duration,
        "harvest_segments_s": {s.label: s.duration for s in plan.segments},
        "harvest_pitch_rad": plan.pitch,
        "harvest_grid_median_s": statistics.median(grid),
        "harvest_grid_max_s": max(grid),
        "harvest_grid_over_5s": slow,
        "harvest_grid_planned": len(grid),
        "harvest_grid_unreachable": unreachable,
        "harvest_plan_wall_ms": 1e-3
        * median_us(lambda i: plan_harvest(arm, q_drop, BLOOM, DROP), n_plan),
        "tracking_max_error_mm": {
            k: 1e3 * v for k, v in tracking.items() if k != "peak_force_fraction"
        },
        "servo_peak_force_fraction": tracking["peak_force_fraction"],
    }
    print(f"bench_robot (repeat {n}, bloom {BLOOM.tolist()} m, drop {DROP.tolist()} m, arm frame)")
    for key, value in figures.items():
        if isinstance(value, float):
            print(f"  {key:38s} {value:10.4f}")
        else:
            print(f"  {key:38s} {json.dumps(_rounded(value))}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
