"""`harvest scene [SCENARIO] [--crop rose|litchi] [--seed N] --out DIR`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim.scenario import Scenario


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario / crop / seed arguments shared by scene-building subcommands."""
    parser.add_argument(
        "scenario", nargs="?", default=None,
        help="a scenario TOML file or the name of one in scenarios/ "
        "(default: the crop's embedded default)",
    )  # fmt: skip
    parser.add_argument(
        "--crop", choices=("rose", "litchi"), default=None, help="crop (default: rose)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="change one value of the scenario, e.g. harvester.max_attempts=3 or "
        "plant.blooms=6 (a TOML value; repeatable; sweeps: harvest campaign)",
    )  # fmt: skip


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario the arguments name, with their `--set` values; the seed checked."""
    from sim.campaign import apply_overrides, parse_sweep
    from sim.errors import ScenarioError
    from sim.scenario import load_scenario

    if args.seed < 0:
        raise ScenarioError(f"--seed must be >= 0, got {args.seed}")
    scenario = load_scenario(args.scenario, args.crop)
    pairs = []
    for text in args.overrides:
        sweep = parse_sweep(text)
        if len(sweep.values) != 1:
            raise ScenarioError(f"--set {text!r}: one value here (harvest campaign sweeps them)")
        pairs.append((sweep.key, sweep.values[0]))
    return apply_overrides(scenario, pairs) if pairs else scenario


def register(subparsers: Any) -> None:
    """Register `harvest scene`."""
    p = subparsers.add_parser(
        "scene",
        help="build a scene and write scene.xml, rig.json, camera PNGs and truth.json",
        description="Build the procedural scene of a scenario and seed, let it settle, and write "
        "DIR/scene.xml, DIR/rig.json, DIR/<camera>.png, DIR/overview.png and DIR/truth.json.",
    )
    add_scenario_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Build, settle, render and write the scene."""
    from sim.snapshot import take_snapshot, write_snapshot

    scenario = scenario_from_args(args)
    t0 = time.perf_counter()
    snap = take_snapshot(scenario, args.seed)
    files = write_snapshot(snap, args.out)
    if not args.quiet:
        seen = sum(1 for t in snap.truth if sum(v >= 0.5 for v in t.visible) >= 2)
        units = "blooms" if scenario.crop == "rose" else "clusters"
        print(
            f"{scenario.name} seed {args.seed}: {len(snap.truth)} {units}"
            f" ({seen} at least half visible in two cameras), {len(snap.rig.cameras)} rig cameras,"
            f" {time.perf_counter() - t0:.1f} s"
        )
        for f in files:
            print(f"  wrote {f}")
    return 0
