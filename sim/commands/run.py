"""`harvest run [SCENARIO] [--crop rose|litchi] [--seed N] [--out DIR] [--video] [--quiet]`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sim.commands.scene import add_scenario_arguments, scenario_from_args


def register(subparsers: Any) -> None:
    """Register `harvest run`."""
    p = subparsers.add_parser(
        "run",
        help="run one harvest episode and write result.json",
        description="Perceive, plan, cut, hold, drop and score one harvest episode; write "
        "DIR/result.json, DIR/overlay_<camera>.png and, with --video, DIR/episode.mp4.",
    )
    add_scenario_arguments(p)
    p.add_argument("--out", type=Path, default=Path("out/run"), help="output directory")
    p.add_argument("--video", action="store_true", help="record the overview camera")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    p.set_defaults(run=run)


def _table(result: dict[str, Any]) -> str:
    rows = [("bloom", "harvested", "error mm", "cycle s", "failure")]
    for b in result["blooms"]:
        err = "-" if b["error_mm"] is None else f"{b['error_mm']:.1f}"
        cyc = "-" if b["cycle_time_s"] is None else f"{b['cycle_time_s']:.2f}"
        rows.append((b["id"], "yes" if b["cut"] and b["in_bin"] else "no", err, cyc,
                     b["failure"] or ""))  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    s = result["summary"]
    lines.append(
        f"harvested {s['harvested']}/{s['total']} ({100 * s['success_rate']:.0f} %), "
        f"false targets {s['false_targets']}, mean error "
        + ("-" if s["mean_error_mm"] is None else f"{s['mean_error_mm']:.1f} mm")
        + f", sim {s['sim_time_s']:.1f} s, wall {s['wall_time_s']:.1f} s"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the episode and write its files."""
    from tqdm import tqdm

    from sim.episode import run_episode
    from sim.errors import HarvestError

    scenario = scenario_from_args(args)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HarvestError(f"cannot create output directory {args.out}: {exc}") from None
    bar = None if args.quiet else tqdm(total=scenario.plant.blooms, unit="bloom", leave=False)

    def progress(done: int, total: int, message: str) -> None:
        if bar is not None:
            bar.total = max(bar.total or 0, total)
            bar.update(done - bar.n)
            bar.set_postfix_str(message)

    try:
        result = run_episode(scenario, args.seed, out=args.out, video=args.video, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    doc = result.to_dict()
    path = args.out / "result.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)  # atomic: a crash never leaves a torn result.json
    if not args.quiet:
        changed = f" ({', '.join(args.overrides)})" if args.overrides else ""
        print(f"{scenario.name} seed {args.seed}{changed}")
        print(_table(doc))
        if result.error:
            print(f"episode error: {result.error.splitlines()[-1]}")
        print(f"wrote {path}")
    return 0
