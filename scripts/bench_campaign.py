"""Campaign throughput against the number of pool workers (target: 2 workers >= 1.7x one).

Runs the same small campaign (real episodes) with 1 and 2 workers, several times each, in fresh
directories, and prints the median throughput [episodes/min] and the speed-up. Wall time is the
whole `run_campaign` call, worker start-up included, as a user sees it.

    .venv/bin/python scripts/bench_campaign.py                      # defaults below
    .venv/bin/python scripts/bench_campaign.py --episodes 8 --repeats 3 --workers 1,2
    .venv/bin/python scripts/bench_campaign.py --set plant.blooms=2 --set cameras.width=320
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from sim.campaign import load_records, make_plan, parse_sweep, run_campaign
from sim.scenario import load_scenario

DEFAULT_SETS = ("plant.blooms=3",)


def main() -> int:
    """Benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="rose_default")
    parser.add_argument(
        "--set", dest="sets", action="append", default=None,
        help=f"fixed override KEY=VALUE (default: {' '.join(DEFAULT_SETS)})",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=6, help="episodes per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per worker count")
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args()

    sweeps = [parse_sweep(s) for s in (args.sets or DEFAULT_SETS)]
    scenario = load_scenario(args.scenario)
    plan = make_plan([scenario], tuple(range(args.episodes)), sweeps)
    counts = [int(w) for w in args.workers.split(",")]
    results: dict[int, list[float]] = {w: [] for w in counts}
    episode_wall: dict[int, list[float]] = {w: [] for w in counts}
    # Interleave worker counts so that a change in machine load hits both alike.
    for repeat in range(args.repeats):
        for workers in counts:
            load = os.getloadavg()[0]
            with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
                t0 = time.perf_counter()
                summary = run_campaign(plan, Path(tmp), workers=workers, progress=False)
                wall = time.perf_counter() - t0
                records = load_records(Path(tmp) / "episodes.jsonl")
            if summary.errors:
                print(f"{summary.errors} episodes raised", file=sys.stderr)
                return 1
            rate = 60.0 * len(plan.episodes) / wall
            results[workers].append(rate)
            episode_wall[workers] += [r["summary"]["wall_time_s"] for r in records]
            print(
                f"repeat {repeat + 1}: {workers} worker(s): {wall:6.1f} s, {rate:5.1f} episodes/min"
                f" (load average before: {load:.1f})"
            )

    base = statistics.median(results[counts[0]])
    print()
    print(f"scenario {scenario.name} with {', '.join(args.sets or DEFAULT_SETS)}; "
          f"{len(plan.episodes)} episodes a run, median of {args.repeats}")  # fmt: skip
    print("workers  episodes/min  speed-up  median episode wall s")
    figures = {}
    for w in counts:
        med = statistics.median(results[w])
        ep = statistics.median(episode_wall[w])
        print(f"{w:7d}  {med:12.1f}  {med / base:7.2f}x  {ep:21.2f}")
        figures[w] = {"episodes_per_min": med, "speedup": med / base, "episode_wall_s": ep}
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n", encoding="utf-8")
    if 2 in figures and counts[0] == 1:
        ok = figures[2]["speedup"] >= 1.7
        print(f"target 2 workers >= 1.7x one: {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
