"""Rewrite tests/baselines/success.json from a longer run of each default scenario.

The CI regression test (tests/test_regression.py) runs a few fixed seeds and fails when the
long-run success rate stored here lies above the 95 % Wilson interval of the rate it measures.
Re-run this after a deliberate change to the harvest (and commit the file with the change):

    python scripts/update_baseline.py [--seeds 0:20] [--ci-seeds 0:5] [--workers 2]
        [--scenarios rose_default,litchi_default]
    python scripts/update_baseline.py --from-json rose.json litchi.json [--ci-seeds 0:5]

--from-json takes the episodes of `scripts/bench_episode.py --json` runs instead of running
them again (each file: one scenario, its seeds). Scenarios not run keep their stored entry.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NoReturn

from sim.campaign import CampaignError, parse_seeds
from sim.episode import run_episode
from sim.scenario import load_scenario

BASELINE = Path(__file__).resolve().parent.parent / "tests" / "baselines" / "success.json"


def _episode(args: tuple[str, int]) -> tuple[str, int, int, int]:
    name, seed = args
    summary = run_episode(load_scenario(name), seed).summary
    return name, seed, summary.harvested, summary.total


def _fail(message: str) -> NoReturn:
    """Bad input: one line naming it, exit status 2."""
    print(f"update_baseline: {message}", file=sys.stderr)
    sys.exit(2)


def _seeds(text: str, what: str) -> list[int]:
    try:
        return sorted(parse_seeds(text))
    except CampaignError as exc:
        _fail(str(exc).replace("--seeds", what, 1))


def _run(a: argparse.Namespace) -> dict[str, dict[int, tuple[int, int]]]:
    names = [n for n in a.scenarios.split(",") if n]
    jobs = [(n, s) for n in names for s in _seeds(a.seeds, "--seeds")]
    got: dict[str, dict[int, tuple[int, int]]] = {n: {} for n in names}
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as pool:
        for k, (name, seed, harvested, total) in enumerate(pool.map(_episode, jobs), 1):
            got[name][seed] = (harvested, total)
            print(f"[{k}/{len(jobs)}] {name} seed {seed}: {harvested}/{total}", flush=True)
    return got


def _from_json(paths: list[str]) -> dict[str, dict[int, tuple[int, int]]]:
    got: dict[str, dict[int, tuple[int, int]]] = {}
    for path in paths:
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
            rows = doc["episodes"]
            name = str(doc["scenario"])
        except (OSError, ValueError, KeyError) as exc:
            _fail(f"{path}: not a bench_episode.py --json file ({exc})")
        for r in rows:
            sm = r["summary"]
            got.setdefault(name, {})[int(r["seed"])] = (int(sm["harvested"]), int(sm["total"]))
    return got


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0:20", help="seeds of the long run, start:stop")
    p.add_argument("--ci-seeds", default="0:5", help="seeds the CI test runs, start:stop")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenarios", default="rose_default,litchi_default")
    p.add_argument("--from-json", nargs="+", default=None, metavar="FILE")
    a = p.parse_args()
    ci_seeds = _seeds(a.ci_seeds, "--ci-seeds")
    got = _from_json(a.from_json) if a.from_json else _run(a)
    # a change to one crop's harvest re-runs that crop only; the others keep their entries
    out = json.loads(BASELINE.read_text(encoding="utf-8")) if BASELINE.exists() else {}
    for name, runs in got.items():
        lo, hi = min(runs), max(runs) + 1
        if len(runs) != hi - lo or any(s not in runs for s in ci_seeds):
            _fail(f"{name}: the CI seeds {a.ci_seeds} must lie inside the long run")
        out[name] = {
            "seeds": [lo, hi],
            "harvested": sum(h for h, _ in runs.values()),
            "total": sum(t for _, t in runs.values()),
            "ci_seeds": ci_seeds,
            "ci_total": sum(runs[s][1] for s in ci_seeds),
            "command": f"python scripts/update_baseline.py --seeds {lo}:{hi} "
            f"--ci-seeds {a.ci_seeds}",
        }
        print(f"{name}: {out[name]['harvested']}/{out[name]['total']} over seeds {lo}:{hi}")
    for name in sorted(set(out) - set(got)):
        print(f"{name}: kept ({out[name]['harvested']}/{out[name]['total']}, not re-run)")
    BASELINE.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {BASELINE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
