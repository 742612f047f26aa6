"""Campaign throughput against the number of pool workers (target: 2 workers >= 1.7x one).

Runs the same small campaign (real episodes) with 1 and 2 workers, alternately, several times
each, in fresh directories, and prints the median throughput [episodes/min] and the speed-up.
Wall time is the whole `run_campaign` call, worker start-up included, as a user sees it.

On a shared machine other processes steal cores and make the figures meaningless, so each run
first waits (up to --wait-idle seconds) for the CPUs to be idle, measures the CPU time other
processes used meanwhile ("foreign", in cores: 0 = the machine was ours), and is rerun (up to
--attempts times) when that exceeds --max-foreign.

    .venv/bin/python scripts/bench_campaign.py                      # defaults below
    .venv/bin/python scripts/bench_campaign.py --episodes 8 --repeats 3 --workers 1,1x2,2
    .venv/bin/python scripts/bench_campaign.py --set plant.blooms=2 --set cameras.width=320
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

from sim.campaign import load_records, make_plan, parse_sweep, run_campaign
from sim.scenario import load_scenario

DEFAULT_SETS = ("plant.blooms=3",)
_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_busy_s() -> float:
    """CPU time all processes of the machine have used since boot [core-seconds]."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    return (sum(fields[:8]) - idle) / _TICK


def _own_cpu_s() -> float:
    """CPU time of this process and its reaped children (the pool workers) [s]."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _stamp(times: list[float], outcome: object) -> None:
    times.append(time.perf_counter())


def _wait_idle(limit_s: float, busy_cores: float = 0.15) -> float:
    """Wait until the machine is idle (< busy_cores used over 3 s) or limit_s passes."""
    t0 = time.monotonic()
    while True:
        b0 = _cpu_busy_s()
        time.sleep(3.0)
        busy = (_cpu_busy_s() - b0) / 3.0
        if busy < busy_cores or time.monotonic() - t0 > limit_s:
            return busy


def main() -> int:
    """Benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="rose_default")
    parser.add_argument(
        "--set", dest="sets", action="append", default=None,
        help=f"fixed override KEY=VALUE (default: {' '.join(DEFAULT_SETS)})",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=12, help="episodes per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per worker count")
    parser.add_argument(
        "--workers", default="1,2",
        help="worker counts, comma-separated; WxT also fixes T threads a worker (1x1,1x2,2x1)",
    )  # fmt: skip
    parser.add_argument(
        "--wait-idle", type=float, default=300.0, help="wait up to this for idle CPUs [s]"
    )
    parser.add_argument(
        "--max-foreign", type=float, default=0.1,
        help="rerun a run during which other processes used more cores than this",
    )  # fmt: skip
    parser.add_argument("--attempts", type=int, default=4, help="tries per run when disturbed")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args()

    sets = tuple(args.sets or DEFAULT_SETS)
    sweeps = [parse_sweep(s) for s in sets]
    scenario = load_scenario(args.scenario)
    plan = make_plan([scenario], tuple(range(args.episodes)), sweeps)
    counts = [c.strip() for c in args.workers.split(",")]
    rates: dict[str, list[float]] = {c: [] for c in counts}
    episode_wall: dict[str, list[float]] = {c: [] for c in counts}
    foreign: dict[str, list[float]] = {c: [] for c in counts}
    steadies: dict[str, list[float]] = {c: [] for c in counts}
    print(f"{os.cpu_count()} cores; scenario {scenario.name} with {', '.join(sets)}; "
          f"{len(plan.episodes)} episodes a run")  # fmt: skip
    # Alternate worker counts so that a change in machine load hits both alike.
    for repeat in range(args.repeats):
        for config in counts:
            w_text, _, t_text = config.partition("x")
            workers, threads = int(w_text), int(t_text) if t_text else None
            for attempt in range(1, args.attempts + 1):
                before = _wait_idle(args.wait_idle)
                with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
                    done_at: list[float] = []
                    busy0, own0, t0 = _cpu_busy_s(), _own_cpu_s(), time.perf_counter()
                    summary = run_campaign(
                        plan, Path(tmp), workers=workers, threads_per_worker=threads,
                        progress=False, on_outcome=partial(_stamp, done_at),
                    )  # fmt: skip
                    wall = time.perf_counter() - t0
                    busy, own = _cpu_busy_s() - busy0, _own_cpu_s() - own0
                    records = load_records(Path(tmp) / "episodes.jsonl")
                if summary.errors:
                    print(f"{summary.errors} episodes raised", file=sys.stderr)
                    return 1
                rate = 60.0 * len(plan.episodes) / wall
                # Steady state: episodes finished after the first round (which carries the
                # workers' start-up), over the time they took.
                n = len(done_at)
                steady = 60.0 * (n - workers) / (done_at[-1] - done_at[workers - 1])
                other = max(0.0, busy - own) / wall
                clean = other <= args.max_foreign
                print(
                    f"repeat {repeat + 1}.{attempt}: {config:>4} workers: {wall:6.1f} s,"
                    f" {rate:5.1f} episodes/min (steady {steady:5.1f}),"
                    f" ours {own / wall:.2f} cores, foreign {other:.2f} cores"
                    f" (before: {before:.2f})" + ("" if clean else "  [disturbed]")
                )
                if clean:
                    break
            rates[config].append(rate)
            steadies[config].append(steady)
            foreign[config].append(other)
            episode_wall[config] += [r["summary"]["wall_time_s"] for r in records]

    base = statistics.median(rates[counts[0]])
    base_steady = statistics.median(steadies[counts[0]])
    print()
    print(f"median of {args.repeats} runs")
    print("workers(xthreads)  episodes/min  speed-up  steady/min  speed-up  episode wall s"
          "  foreign cores")  # fmt: skip
    figures: dict[str, dict[str, float]] = {}
    for c in counts:
        med = statistics.median(rates[c])
        ep = statistics.median(episode_wall[c])
        fo = statistics.median(foreign[c])
        st = statistics.median(steadies[c])
        print(f"{c:>17}  {med:12.1f}  {med / base:7.2f}x  {st:10.1f}  {st / base_steady:7.2f}x"
              f"  {ep:14.2f}  {fo:13.2f}")  # fmt: skip
        figures[c] = {
            "episodes_per_min": med, "speedup": med / base, "episode_wall_s": ep,
            "steady_episodes_per_min": st, "steady_speedup": st / base_steady,
            "foreign_cores": fo,
        }  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n", encoding="utf-8")
    if "2" in figures and counts[0] == "1":
        for what in ("speedup", "steady_speedup"):
            ok = figures["2"][what] >= 1.7
            print(f"target 2 workers >= 1.7x one ({what}): {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
