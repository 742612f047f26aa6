"""Benchmark the scene: build time, mj_step time, render time per camera at 640x480.

    python scripts/bench_scene.py [--repeats 5] [--json out.json]

Medians over repeats and seeds. Rendering is off-screen (EGL; llvmpipe on a machine without GPU).
"""

from __future__ import annotations

import sim.gl  # noqa: F401  (first: the headless GL backend is chosen before MuJoCo loads)

# isort: split
import argparse
import json
import statistics
import sys
import time

import mujoco

from sim.render import SceneRenderer
from sim.scenario import scenario_from_dict
from sim.scene import build_scene
from sim.snapshot import settle


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    out: dict[str, dict[str, float]] = {}
    for crop in ("rose", "litchi"):
        build, compile_, step, render = [], [], [], {}
        for seed in range(a.repeats):
            scenario = scenario_from_dict({"crop": crop})
            t0 = time.perf_counter()
            scene = build_scene(scenario, seed)
            t1 = time.perf_counter()
            model = scene.compile()
            t2 = time.perf_counter()
            build.append(t1 - t0)
            compile_.append(t2 - t1)
            data = mujoco.MjData(model)
            settle(model, data, 0.1)
            t0 = time.perf_counter()
            n = 500
            for _ in range(n):
                mujoco.mj_step(model, data)
            step.append((time.perf_counter() - t0) / n)
            for shadows in (True, False):
                for msaa in (4, 0):
                    model.vis.quality.offsamples = msaa
                    with SceneRenderer(model, 640, 480, shadows=shadows) as r:
                        r.rgb(data, scene.rig_cameras[0])  # warm-up
                        t0 = time.perf_counter()
                        for cam in scene.rig_cameras:
                            r.rgb(data, cam)
                        key = f"render_s_shadows{int(shadows)}_msaa{msaa}"
                        render.setdefault(key, []).append(
                            (time.perf_counter() - t0) / len(scene.rig_cameras)
                        )
        out[crop] = {
            "build_s": statistics.median(build),
            "compile_s": statistics.median(compile_),
            "mj_step_us": statistics.median(step) * 1e6,
            **{k: statistics.median(v) for k, v in render.items()},
        }
        print(crop, json.dumps({k: round(v, 4) for k, v in out[crop].items()}), flush=True)
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
