"""`harvest experiment {stereo-error,baselines,multicam,litchi} [--quick] [--reps N] ...`."""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path
from typing import Any

from sim.experiments import EXPERIMENTS


def register(subparsers: Any) -> None:
    """Register `harvest experiment`."""
    p = subparsers.add_parser(
        "experiment",
        help="rerun one of the papers' experiments; table, JSON, CSV and a PNG plot",
        description="Rerun an experiment of the three papers in the simulator (docs/RESULTS.md): "
        "print its table and write OUT/<name>.json, OUT/<name>.csv and OUT/<name>.png.",
    )
    p.add_argument("name", choices=tuple(EXPERIMENTS), help="the experiment")
    p.add_argument("--quick", action="store_true", help="a reduced design that runs in seconds")
    p.add_argument(
        "--reps",
        type=int,
        default=None,
        help="replications per cell (stereo-error: 21; multicam: trials per configuration; "
        "baselines: episodes per baseline; litchi: scenes per distance)",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the JSON document here")
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: out/experiments/<name>)"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: one per core)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the experiment, print its table, write its files."""
    from sim.errors import HarvestError
    from sim.experiments.common import Options, default_workers, write_outputs

    if args.reps is not None and args.reps < 1:
        raise HarvestError(f"--reps must be >= 1, got {args.reps}")
    if args.workers is not None and args.workers < 1:
        raise HarvestError(f"--workers must be >= 1, got {args.workers}")
    module = importlib.import_module(EXPERIMENTS[args.name])
    out = args.out or Path("out/experiments") / args.name
    options = Options(
        quick=args.quick,
        reps=args.reps,
        workers=args.workers or default_workers(),
        progress=not args.quiet,
        out=out,
    )
    t0 = time.perf_counter()
    outcome = module.run(options)
    files = write_outputs(outcome, out, args.json, module.plot)
    print(outcome.table)
    print(f"{args.name}: {time.perf_counter() - t0:.1f} s wall")
    for f in files:
        print(f"  wrote {f}")
    return 0
