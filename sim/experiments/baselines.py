"""`harvest experiment baselines`: harvest success per stereo baseline (the rose paper's Table 8).

Full harvest episodes (`sim.episode.run_episode`: perceive, plan, cut, hold, drop, score) of the
default rose scenario with `cameras.baseline_mm` swept over 50 / 100 / 200 mm, run as a
campaign (`sim.campaign`: spawn pool, resumable OUT/episodes/episodes.jsonl, so an interrupted
run picks up where it stopped). The paper harvested 180 flowers per baseline with the rig
500..750 mm from the shrub; the default rig stands 0.92 m from the shrub's axis, 0.67 m from
the front of its 0.25 m canopy. Success = blooms cut and in the bin / blooms in the scene,
with a Wilson 95 % interval.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sim.experiments.common import (
    Options,
    Outcome,
    Row,
    format_table,
    new_figure,
    save_figure,
)
from sim.stats import wilson_interval

BASELINES_MM = (50.0, 100.0, 200.0)
BLOOMS_PER_BASELINE = 180  # rose paper, Table 8
# Rose paper, Table 8: successfully harvested (number, rate %) of 180 flowers per baseline.
PAPER = {50.0: (137, 76.11), 100.0: (148, 82.22), 200.0: (134, 74.44)}
QUICK_PLANT = {"blooms": 2, "leaves": 120}


def run(options: Options) -> Outcome:
    """Run (or resume) the episodes and count harvested blooms per baseline."""
    from sim.campaign import EPISODES_FILE, Sweep, load_records, make_plan, run_campaign
    from sim.scenario import default_scenario, scenario_from_dict

    if options.quick:
        scenario = scenario_from_dict({"name": "baselines_quick", "plant": QUICK_PLANT})
        seeds = tuple(range(options.reps or 1))
    else:
        scenario = default_scenario("rose")
        per_episode = scenario.plant.blooms
        seeds = tuple(range(options.reps or int(np.ceil(BLOOMS_PER_BASELINE / per_episode))))
    plan = make_plan([scenario], seeds, [Sweep("cameras.baseline_mm", BASELINES_MM)])
    tmp = None
    if options.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="harvest_baselines_")
        camp = Path(tmp.name)
    else:
        camp = options.out / "episodes"
    try:
        summary = run_campaign(
            plan,
            camp,
            workers=options.workers,
            progress=options.progress,
            command=["harvest", "experiment", "baselines"],
        )
        records = load_records(camp / EPISODES_FILE)
    finally:
        if tmp is not None:
            tmp.cleanup()
    keys = {e.key for e in plan.episodes}
    latest: dict[str, dict[str, Any]] = {}
    for r in records:
        if r.get("key") in keys:
            latest[r["key"]] = r
    rows: list[Row] = []
    for b in BASELINES_MM:
        eps = [
            r
            for r in latest.values()
            if float(dict(r["overrides"]).get("cameras.baseline_mm", -1)) == b
        ]
        ok = [r for r in eps if r.get("status") == "ok"]
        total = sum(r["summary"]["total"] for r in ok)
        harvested = sum(r["summary"]["harvested"] for r in ok)
        lo, hi = wilson_interval(harvested, total)
        errs = [r["summary"]["mean_error_mm"] for r in ok if r["summary"]["mean_error_mm"]]
        failures: dict[str, int] = {}
        for r in ok:
            for bl in r["blooms"]:
                if bl.get("failure"):
                    failures[bl["failure"]] = failures.get(bl["failure"], 0) + 1
        paper_n, paper_rate = PAPER[b]
        plo, phi = wilson_interval(paper_n, BLOOMS_PER_BASELINE)
        rows.append(
            {
                "baseline_mm": b,
                "episodes": len(ok),
                "episode_errors": len(eps) - len(ok),
                "blooms": total,
                "detected": sum(r["summary"]["detected"] for r in ok),
                "matched": sum(r["summary"]["matched"] for r in ok),
                "harvested": harvested,
                "success_pct": 100.0 * harvested / total if total else float("nan"),
                "ci95_low_pct": 100.0 * lo,
                "ci95_high_pct": 100.0 * hi,
                "mean_error_mm": float(np.mean(errs)) if errs else float("nan"),
                "false_targets": sum(r["summary"]["false_targets"] for r in ok),
                "failures": failures,
                "paper_harvested": paper_n,
                "paper_success_pct": paper_rate,
                "paper_ci95_low_pct": 100.0 * plo,
                "paper_ci95_high_pct": 100.0 * phi,
            }
        )
    doc = {
        "experiment": "baselines",
        "design": {
            "scenario": scenario.to_dict(),
            "seeds": list(seeds),
            "baselines_mm": list(BASELINES_MM),
        },
        "rows": rows,
        "campaign": {
            "dir": str(camp) if tmp is None else None,
            "ran": summary.ran,
            "skipped": summary.skipped,
            "errors": summary.errors,
        },
    }
    table = format_table(
        rows,
        [
            ("baseline_mm", "b mm", ".0f"),
            ("episodes", "episodes", "d"),
            ("blooms", "blooms", "d"),
            ("harvested", "harvested", "d"),
            ("success_pct", "success %", ".1f"),
            ("ci95_low_pct", "95% lo", ".1f"),
            ("ci95_high_pct", "95% hi", ".1f"),
            ("paper_success_pct", "paper %", ".1f"),
            ("mean_error_mm", "err mm", ".1f"),
            ("false_targets", "false", "d"),
        ],
    )
    return Outcome("baselines", doc, tuple(rows), table)


def plot(outcome: Outcome, path: Path) -> None:
    """Success rate per baseline with Wilson 95 % intervals, simulator beside the paper."""
    rows = list(outcome.rows)
    fig, axes = new_figure(1, 5.0, 3.6)
    ax = axes[0]
    x = np.arange(len(rows))
    for off, key, lab in ((-0.18, "", "simulator"), (0.18, "paper_", "paper (Table 8)")):
        y = np.array([r[f"{key}success_pct"] for r in rows], float)
        lo = y - np.array([r[f"{key}ci95_low_pct"] for r in rows], float)
        hi = np.array([r[f"{key}ci95_high_pct"] for r in rows], float) - y
        ax.bar(x + off, y, 0.34, yerr=[lo, hi], capsize=4, label=lab)
    ax.set_xticks(x, [f"{r['baseline_mm']:.0f} mm" for r in rows])
    ax.set_ylabel("harvested [%] (95 % Wilson interval)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    save_figure(fig, path)
