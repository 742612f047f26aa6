"""Rewrite tests/baselines/vision.json from a longer run of rendered scenes.

The CI regression of the vision (tests/test_vision_scenes.py) renders a few fixed seeds of each
scenario, localises with the vision defaults and fails when the long-run recall or precision
stored here lies above the 95 % Wilson interval of what it measures, or its mean error of the
seen units exceeds the stored mean by more than three standard errors. Re-run this after a
deliberate change to the vision or the scenes (and commit the file with the change):

    python scripts/update_vision_baseline.py [--group NAME SEEDS ...] [--ci NAME SEEDS ...]
        [--workers 2]

Defaults: rose_default 0:16, rose_low_light 0:24, rose_dense 0:24, litchi_default 0:24,
rose_multicam 0:16, litchi_multicam 0:16, rose_vertical 0:16, rose_near 0:16, rose_far 0:16
(the long run); CI seeds rose_default 0:4, rose_low_light 0:4, rose_dense 0:2, litchi_default
0:4, rose_multicam 0:2, litchi_multicam 0:2, rose_vertical 0:2, rose_near 0:2, rose_far 0:4.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import NoReturn

from sim.campaign import CampaignError, parse_seeds
from sim.errors import ScenarioError
from sim.experiments.common import parallel_map
from sim.scenario import load_scenario
from sim.vision_score import pool, score_rendered

BASELINE = Path(__file__).resolve().parent.parent / "tests" / "baselines" / "vision.json"
LONG = {"rose_default": "0:16", "rose_low_light": "0:24", "rose_dense": "0:24",
        "litchi_default": "0:24", "rose_multicam": "0:16", "litchi_multicam": "0:16",
        "rose_vertical": "0:16", "rose_near": "0:16", "rose_far": "0:16"}  # fmt: skip
CI = {"rose_default": "0:4", "rose_low_light": "0:4", "rose_dense": "0:2", "litchi_default": "0:4",
      "rose_multicam": "0:2", "litchi_multicam": "0:2", "rose_vertical": "0:2",
      "rose_near": "0:2", "rose_far": "0:4"}  # fmt: skip


def _fail(message: str) -> NoReturn:
    """Bad input: one line naming it, exit status 2."""
    print(f"update_vision_baseline: {message}", file=sys.stderr)
    sys.exit(2)


def _groups(
    pairs: list[list[str]] | None, default: dict[str, str], what: str
) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for name, text in pairs or default.items():
        try:
            load_scenario(name)
            out[name] = sorted(parse_seeds(text))
        except (CampaignError, ScenarioError) as exc:
            _fail(f"{what} {name}: {exc}")
    return out


def _score(job: tuple[str, int]) -> dict[str, float]:
    return score_rendered(*job)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", nargs=2, action="append", metavar=("NAME", "SEEDS"))
    ap.add_argument("--ci", nargs=2, action="append", metavar=("NAME", "SEEDS"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=BASELINE)
    a = ap.parse_args(argv)
    long, ci = _groups(a.group, LONG, "--group"), _groups(a.ci, CI, "--ci")
    if set(ci) - set(long):
        _fail(f"--ci names scenarios without a --group: {', '.join(sorted(set(ci) - set(long)))}")
    jobs = sorted({(n, s) for n, seeds in long.items() for s in seeds}
                  | {(n, s) for n, seeds in ci.items() for s in seeds})  # fmt: skip
    scores = dict(zip(jobs, parallel_map(_score, jobs, a.workers, desc="scenes"), strict=True))
    doc = {}
    for name, seeds in long.items():
        fig = pool(scores[(name, s)] for s in seeds)
        ci_fig = pool(scores[(name, s)] for s in ci.get(name, []))
        doc[name] = {
            "seeds": seeds,
            **dataclasses.asdict(fig),
            "ci_seeds": ci.get(name, []),
            "ci": dataclasses.asdict(ci_fig),
        }
        print(
            f"{name}: recall {fig.recall:.1%} ({fig.found}/{fig.seen}), precision"
            f" {fig.precision:.1%} ({fig.true}/{fig.targets}), seen error {fig.err_mean_mm:.2f}"
            f" mm (sd {fig.err_std_mm:.2f}); CI seeds {ci_fig.found}/{ci_fig.seen},"
            f" {ci_fig.true}/{ci_fig.targets}, {ci_fig.err_mean_mm:.2f} mm"
        )
    cmd = "python scripts/update_vision_baseline.py " + " ".join(
        [f"--group {n} {_span(s)}" for n, s in long.items()]
        + [f"--ci {n} {_span(s)}" for n, s in ci.items()]
    )
    a.out.write_text(json.dumps({"command": cmd, "scenarios": doc}, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


def _span(seeds: list[int]) -> str:
    """Seeds as `parse_seeds` reads them: A:B when they run on without a gap."""
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}:{seeds[-1] + 1}"
    return ",".join(str(s) for s in seeds)


if __name__ == "__main__":
    sys.exit(main())
