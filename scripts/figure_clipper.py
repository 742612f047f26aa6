"""Figure: the clipper on one bloom (approach, close, retract, carry), seen from close by.

    python scripts/figure_clipper.py [--scenario rose_default] [--seed 3] [--target 2] \
        [--out docs/img/clipper_sequence.png]

The target comes from the vision pipeline, as in an episode; the frames are rendered from a free
camera that follows the clipper's cut point.
"""

from __future__ import annotations

import sim.gl  # noqa: F401  (first: the headless GL backend is chosen before MuJoCo loads)

# isort: split
import argparse
import sys

import cv2
import mujoco
import numpy as np

from robot import plan_harvest
from robot.arm import servo_ctrl
from sim import episode as E  # noqa: N812
from sim.scenario import load_scenario
from sim.targets import harvest_targets

SHOWN = ("approach", "close", "retract", "to_bin")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="rose_default")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--target", type=int, default=2)
    p.add_argument("--out", default="docs/img/clipper_sequence.png")
    a = p.parse_args()
    sc = load_scenario(a.scenario)
    w = E._setup(sc, a.seed, False)
    loc, _ = E._perceive(w, sc.crop, sc)
    targets = harvest_targets(loc.targets, sc.crop, sc.plant, tuple(w.T_world_arm[1]))
    t = targets[a.target]
    plan = plan_harvest(
        w.arm, w.q(), w.to_arm(np.array(t.cut)), E._drop_position(w),
        clipper_start=float(w.data.ctrl[w.clipper_act]), config=w.strategy.first,
    )  # fmt: skip
    renderer = mujoco.Renderer(w.model, 480, 640)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    frames, cuts = [], []
    for seg in plan.segments:
        tr = seg.trajectory
        ctrl = servo_ctrl(w.arm, tr.q[:, :4], tr.qd[:, :4], tr.qdd[:, :4])
        for k in range(1, len(tr.t)):
            w.data.ctrl[w.act] = ctrl[k]
            w.data.ctrl[w.clipper_act] = tr.q[k, 4]
            E._step(w, cuts)
        if seg.label in SHOWN:
            cam.lookat[:] = w.data.site_xpos[w.model.site("arm/cut_point").id]
            cam.distance, cam.azimuth, cam.elevation = 0.25, 200.0, -15.0
            renderer.update_scene(w.data, cam)
            img = renderer.render().copy()
            label = seg.label + (" - stem cut" if cuts else "")
            cv2.putText(img, label, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
            frames.append(cv2.resize(img, (320, 240)))
    renderer.close()
    w.renderer.close()
    grid = np.vstack([np.hstack(frames[:2]), np.hstack(frames[2:4])])
    cv2.imwrite(a.out, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"wrote {a.out} (cut: {cuts})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
