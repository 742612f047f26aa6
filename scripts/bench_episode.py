"""Benchmark harvest episodes: success, cycle time, and wall time split (physics, rendering,
vision, planning), with the real-time factor. Medians over seeds.

    python scripts/bench_episode.py [--scenario rose_default] [--seeds 0:5] [--json out.json]

--json writes the summary and, under "episodes", every episode's result.json record.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter

from sim.episode import run_episode
from sim.scenario import load_scenario
from sim.stats import wilson_interval


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="rose_default")
    p.add_argument("--seeds", default="0:5", help="start:stop")
    p.add_argument("--json", default=None)
    a = p.parse_args()
    lo, hi = (int(x) for x in a.seeds.split(":"))
    scenario = load_scenario(a.scenario)
    rows = []
    for seed in range(lo, hi):
        s = run_episode(scenario, seed).to_dict()
        rows.append(s)
        sm = s["summary"]
        print(f"seed {seed}: {sm['harvested']}/{sm['total']} sim {sm['sim_time_s']:.1f} s "
              f"wall {sm['wall_time_s']:.1f} s {sm['wall_split_s']}", flush=True)  # fmt: skip
    harvested = sum(r["summary"]["harvested"] for r in rows)
    total = sum(r["summary"]["total"] for r in rows)
    ci = wilson_interval(harvested, total)
    cycles = [b["cycle_time_s"] for r in rows for b in r["blooms"] if b["cycle_time_s"]]
    rtf = [r["summary"]["sim_time_s"] / r["summary"]["wall_time_s"] for r in rows]
    split = {
        k: statistics.median(r["summary"]["wall_split_s"][k] for r in rows)
        for k in rows[0]["summary"]["wall_split_s"]
    }
    failures = Counter(b["failure"] for r in rows for b in r["blooms"] if b["failure"])
    out = {
        "scenario": a.scenario,
        "seeds": [lo, hi],
        "harvested": harvested,
        "total": total,
        "success_rate": harvested / total,
        "wilson95": ci,
        "mean_cycle_time_s": statistics.mean(cycles) if cycles else None,
        "median_real_time_factor": statistics.median(rtf),
        "median_wall_split_s": split,
        "failures": dict(failures),
    }
    print(json.dumps(out, indent=2))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump({**out, "episodes": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
