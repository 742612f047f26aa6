"""`harvest campaign SCENARIO... --seeds S [--set KEY=V,...] --out DIR`; `harvest report DIR`."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    """Register `harvest campaign` and `harvest report`."""
    p = subparsers.add_parser(
        "campaign",
        help="run scenarios x seeds x swept parameters as episodes (resumable; pool or Ray)",
        description="Run the cross product of scenarios, seeds and swept parameters as independent "
        "harvest episodes, on a local process pool or a Ray cluster. Each finished episode is one "
        "line of DIR/episodes.jsonl; rerunning the same command on DIR skips the episodes already "
        "done. Exit status 1 if an episode raised (it is recorded with its traceback).",
    )
    p.add_argument(
        "scenarios", nargs="+", metavar="SCENARIO",
        help="scenario TOML files or names of shipped scenarios (scenarios/*.toml)",
    )  # fmt: skip
    p.add_argument(
        "--seeds", required=True,
        help="START:STOP[:STEP] (STOP exclusive) and/or seeds separated by commas: 0:200, 3,5,7",
    )  # fmt: skip
    p.add_argument(
        "--set", dest="sweeps", action="append", default=[], metavar="KEY=V1[,V2...]",
        help="sweep a scenario parameter by dotted key, e.g. cameras.baseline_mm=50,100,200 "
        "(values are TOML: [0.5, 1.0], true, multi); repeat for a cross product",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="campaign directory")
    p.add_argument(
        "--workers", type=int, default=None, metavar="N",
        help=f"worker processes (default: one per core, {os.cpu_count()} here); with --ray and no "
        "ADDRESS, the CPUs of the local Ray instance",
    )  # fmt: skip
    p.add_argument(
        "--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
        help="run each episode as a Ray task: on the cluster at ADDRESS (HOST:6379, or 'auto' for "
        "the one `ray start` runs on this machine), or, with no ADDRESS, on a local Ray instance "
        "started for the run (needs pip install 'harvester[ray]')",
    )  # fmt: skip
    p.add_argument(
        "--threads-per-worker", type=int, default=None, metavar="T",
        help="thread cap of numpy/BLAS, OpenCV and llvmpipe in each worker "
        "(default: 1; set OMP_NUM_THREADS etc. yourself to override per library)",
    )  # fmt: skip
    p.add_argument(
        "--timeout", type=float, default=None, metavar="S",
        help="kill an episode that runs longer than S seconds of wall time and record it as an "
        "error (pool only; default: no limit)",
    )  # fmt: skip
    p.add_argument("--retry-errors", action="store_true", help="rerun episodes recorded as errors")
    p.add_argument(
        "--episode-fn", default=None, metavar="MODULE:FUNCTION",
        help="the episode function (default: sim.episode:run_episode)",
    )  # fmt: skip
    p.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(run=run_campaign_command)

    r = subparsers.add_parser(
        "report",
        help="success rates of a campaign with 95 %% Wilson intervals; CSV and PNG plots",
        description="Summarise DIR/episodes.jsonl: harvest success per scenario and per swept "
        "value with 95 %% Wilson intervals, failure reasons, cycle times and localisation errors. "
        "Prints a table and writes DIR/report.csv and DIR/success_vs_<key>.png.",
    )
    r.add_argument("out", type=Path, metavar="DIR", help="campaign directory")
    r.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    r.add_argument("--quiet", action="store_true", help="print nothing on success")
    r.set_defaults(run=run_report_command)


def run_campaign_command(args: argparse.Namespace) -> int:
    """Plan and run (or resume) the campaign."""
    from sim.campaign import (
        DEFAULT_EPISODE_FN,
        CampaignError,
        make_plan,
        parse_seeds,
        parse_sweep,
        ray_available,
        run_campaign,
    )

    if args.ray is not None and not ray_available():
        raise CampaignError("--ray needs Ray, which is not installed: pip install 'harvester[ray]'")
    seeds = parse_seeds(args.seeds)
    sweeps = [parse_sweep(s) for s in args.sweeps]
    plan = make_plan(args.scenarios, seeds, sweeps)
    # `kill PID` stops like Ctrl-C: the workers are terminated, finished episodes are on disk.
    signal.signal(signal.SIGTERM, _interrupt)
    if args.dry_run:
        print(f"{len(plan.episodes)} episodes: {len(plan.names)} scenario(s) x {len(seeds)} seed(s)"
              + "".join(f" x {len(s.values)} {s.key}" for s in sweeps))  # fmt: skip
        for e in plan.episodes:
            print(f"  {e.key}")
        return 0
    summary = run_campaign(
        plan,
        args.out,
        workers=args.workers,
        ray=args.ray is not None,
        ray_address=args.ray,
        episode_fn=args.episode_fn or DEFAULT_EPISODE_FN,
        retry_errors=args.retry_errors,
        threads_per_worker=args.threads_per_worker,
        timeout_s=args.timeout,
        progress=not args.quiet,
        command=["harvest", *sys.argv[1:]] if sys.argv[0].endswith("harvest") else None,
    )
    if not args.quiet:
        print(
            f"{summary.planned} planned, {summary.skipped} already done, {summary.ran} run "
            f"({summary.errors} raised) in {summary.wall_time_s:.1f} s"
            f" -> {args.out / 'episodes.jsonl'}"
        )
        print(f"report: harvest report {args.out}")
    return 1 if summary.errors else 0


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_report_command(args: argparse.Namespace) -> int:
    """Print the table and write report.csv and the plots."""
    from sim.report import format_table, write_report

    report, files = write_report(args.out, plots=not args.no_plots)
    if not args.quiet:
        print(format_table(report))
        for f in files:
            print(f"  wrote {f}")
    return 0
