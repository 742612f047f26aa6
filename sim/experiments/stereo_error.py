"""`harvest experiment stereo-error`: the rose paper's factorial design (its Tables 1-7).

Depth-error trials (Tables 1-6): one bloom, no leaves, the stereo rig (baseline b) standing
`distance` in front of it and looking at it; the bloom is moved about the image per replication
(laterally within +-25 % and vertically within +-15 % of the half field of view at that
distance). The rendered pair is localised by the vision pipeline (`run_pipeline`, the
stereo default matcher "epipolar" with silhouette alignment); errors are the absolute
differences between the estimate and the truth in the left camera's frame: depth (its z),
X (horizontal) and Y (vertical) [mm]. A bloom the pipeline does not localise counts as missed
(reported, not part of the means).

Matching trials (Table 7): a whole shrub (`SHRUB` blooms and leaves) with the rig `distance`
from the shrub's axis; a bloom the left camera sees at least half of (the paper's objects:
flowers found in the image) is unmatched when no target lies within 25 mm of it (as
scripts/bench_vision.py scores). `unmatched_both_pct` counts only blooms both cameras see at
least half of (occlusion in the right view left out).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.experiments.common import (
    Options,
    Outcome,
    Row,
    format_table,
    new_figure,
    parallel_map,
    save_figure,
    tukey_groups,
    two_way_anova,
)

BASELINES_MM = (50.0, 100.0, 200.0)  # rose paper, factor 1
DISTANCES_MM = (500.0, 750.0, 1000.0, 1250.0)  # rose paper, factor 2
REPS = 21  # rose paper: 21 replications per cell
SHRUB_REPS = 6  # whole-shrub scenes per cell (Table 7)
MATCH_RADIUS_M = 0.025  # a target within 25 mm of a bloom matches it (bench_vision.py)
RIG_X_M = -0.3  # the rig's x in the depth-error scenes (the default rig position) [m]
RIG_Z_M = 0.8  # rig height [m]
HALF_FOV_X = 320.0 / 800.0  # tan of the half horizontal field of view (640 px, f = 800 px)
HALF_FOV_Y = 240.0 / 800.0
SHRUB: dict[str, Any] = {"blooms": 14, "canopy_radius_m": 0.2, "leaves": 320, "min_spacing_m": 0.08}
QUICK_SHRUB: dict[str, Any] = {
    "blooms": 6,
    "canopy_radius_m": 0.2,
    "leaves": 100,
    "min_spacing_m": 0.08,
}
SHRUB_X_M = 0.62  # the shrub's axis (default plant distance from the arm) [m]
UNOCCLUDED = 0.98  # visible fraction above which a bloom counts as not hidden by a cane
F_PX = 800.0  # focal length of the default rig (640 x 480, fovy 33.4 deg) [px]

# Rose paper, Tables 2-7 (for the side-by-side table in docs/RESULTS.md and the plot).
PAPER_DEPTH_MM = {  # Table 4
    50.0: (10.14, 22.10, 41.0, 60.76),
    100.0: (5.57, 10.48, 20.81, 29.14),
    200.0: (3.57, 6.71, 11.38, 17.00),
}
PAPER_UNMATCHED_PCT = {  # Table 7
    50.0: (6.25, 7.77, 9.14, 10.03),
    100.0: (8.62, 11.86, 22.75, 26.46),
    200.0: (15.94, 21.49, 33.33, 39.59),
}


@dataclass(frozen=True)
class Trial:
    """One rendered scene of the design.

    Attributes:
        kind: "depth" (one bloom) or "shrub" (Table 7).
        baseline_mm: Stereo baseline [mm].
        distance_mm: Rig-to-bloom (depth) or rig-to-shrub-axis (shrub) distance [mm].
        rep: Replication index (also the scene seed).
        quick: Shrub trials use the smaller `QUICK_SHRUB` (faster to render).
    """

    kind: str
    baseline_mm: float
    distance_mm: float
    rep: int
    quick: bool = False


def _depth_scenario(t: Trial) -> dict[str, Any]:
    rng = np.random.default_rng([int(t.baseline_mm), int(t.distance_mm), t.rep])
    D = t.distance_mm / 1000.0
    lateral = float(rng.uniform(-0.25, 0.25)) * D * HALF_FOV_X
    height = RIG_Z_M + float(rng.uniform(-0.15, 0.15)) * D * HALF_FOV_Y
    x = RIG_X_M + D
    return {
        "name": "stereo_error_bloom",
        "plant": {
            "blooms": 1,
            "leaves": 0,
            "distance_m": x,
            "lateral_m": lateral,
            "bloom_height_m": [height, height],
            "canopy_radius_m": 0.03,
            "min_spacing_m": 0.0,
        },
        "cameras": {
            "baseline_mm": t.baseline_mm,
            "position_m": [RIG_X_M, 0.0, RIG_Z_M],
            "look_at_m": [x, 0.0, RIG_Z_M],
        },
    }


def _shrub_scenario(t: Trial) -> dict[str, Any]:
    D = t.distance_mm / 1000.0
    return {
        "name": "stereo_error_shrub",
        "plant": dict(QUICK_SHRUB if t.quick else SHRUB, distance_m=SHRUB_X_M),
        "cameras": {
            "baseline_mm": t.baseline_mm,
            "position_m": [SHRUB_X_M - D, 0.0, RIG_Z_M],
            "look_at_m": [SHRUB_X_M, 0.0, 0.75],
        },
    }


def run_trial(t: Trial) -> Row:
    """Render and localise one scene; errors [mm] (depth trial) or matched counts (shrub)."""

    from sim.scenario import scenario_from_dict
    from sim.snapshot import take_snapshot
    from vision.pipeline import run_pipeline

    data = _depth_scenario(t) if t.kind == "depth" else _shrub_scenario(t)
    scenario = scenario_from_dict(data)
    snap = take_snapshot(scenario, t.rep, overview=False)
    loc = run_pipeline(snap.rig_images_bgr(), snap.rig, "rose")
    est = np.array([tg.position for tg in loc.targets]).reshape(-1, 3)
    row: Row = {
        "kind": t.kind,
        "baseline_mm": t.baseline_mm,
        "distance_mm": t.distance_mm,
        "rep": t.rep,
        "targets": len(est),
    }
    if t.kind == "depth":
        truth = np.array(snap.truth[0].position)
        cam = snap.rig[0]
        row["true_depth_mm"] = float(cam.depth(truth[None])[0]) * 1e3
        row["visible"] = min(snap.truth[0].visible)
        if len(est) == 0:
            row.update(found=False, depth_error_mm=None, x_error_mm=None, y_error_mm=None)
            return row
        k = int(np.argmin(np.linalg.norm(est - truth, axis=1)))
        d = (cam.to_camera(est[k : k + 1])[0] - cam.to_camera(truth[None])[0]) * 1e3
        found = bool(np.linalg.norm(est[k] - truth) <= 4 * MATCH_RADIUS_M)
        row.update(
            found=found,
            depth_error_mm=abs(float(d[2])),
            x_error_mm=abs(float(d[0])),
            y_error_mm=abs(float(d[1])),
            signed_depth_error_mm=float(d[2]),
        )
        return row

    def hit(b: Any) -> bool:
        p = np.array(b.position)
        return bool(len(est)) and float(np.linalg.norm(est - p, axis=1).min()) <= MATCH_RADIUS_M

    # the paper's objects: flowers found in the (left) image; a flower the right camera does
    # not see (occluded there: more likely with a wider baseline) cannot be matched
    left = [b for b in snap.truth if b.visible[0] >= 0.5]
    both = [b for b in snap.truth if min(b.visible) >= 0.5]
    pos = np.array([b.position for b in snap.truth]).reshape(-1, 3)
    false = sum(1 for p in est if np.linalg.norm(pos - p, axis=1).min() > MATCH_RADIUS_M)
    row.update(
        blooms=len(snap.truth),
        seen=len(left),
        matched=sum(map(hit, left)),
        seen_both=len(both),
        matched_both=sum(map(hit, both)),
        false_targets=false,
    )
    return row


def _design(options: Options) -> tuple[tuple[float, ...], tuple[float, ...], int, int]:
    if options.quick:
        # 4 blooms a cell: with the silhouette-end disparity a lone bloom is located to ~1-2 mm,
        # and 2 reps let one bloom's placement hide the distance x baseline trend (measured:
        # 50 mm x 1250 mm 1.1 mm vs 200 mm x 1250 mm 2.3 mm at 2 reps; 4.4 vs 1.6 at 4).
        return (50.0, 200.0), (500.0, 1250.0), options.reps or 4, 1
    return BASELINES_MM, DISTANCES_MM, options.reps or REPS, SHRUB_REPS


def _mean(xs: list[float]) -> float:
    return float(np.mean(xs)) if xs else float("nan")


def _var(xs: list[float]) -> float:
    return float(np.var(xs, ddof=1)) if len(xs) > 1 else float("nan")


def run(options: Options) -> Outcome:
    """Run the depth-error factorial and the whole-shrub matching trials."""
    baselines, distances, reps, shrub_reps = _design(options)
    trials = [Trial("depth", b, d, r) for b in baselines for d in distances for r in range(reps)]
    trials += [
        Trial("shrub", b, d, r, options.quick)
        for b in baselines
        for d in distances
        for r in range(shrub_reps)
    ]
    results = parallel_map(
        run_trial, trials, options.workers, "stereo-error scenes", options.progress
    )
    depth = [r for r in results if r["kind"] == "depth"]
    shrub = [r for r in results if r["kind"] == "shrub"]
    cells: list[Row] = []
    for b in baselines:
        for d in distances:
            rs = [r for r in depth if r["baseline_mm"] == b and r["distance_mm"] == d]
            ok = [r for r in rs if r["found"]]
            sh = [r for r in shrub if r["baseline_mm"] == b and r["distance_mm"] == d]
            seen = sum(r["seen"] for r in sh)
            matched = sum(r["matched"] for r in sh)
            cells.append(
                {
                    "baseline_mm": b,
                    "distance_mm": d,
                    "n": len(ok),
                    "missed": len(rs) - len(ok),
                    "mean_true_depth_mm": _mean([r["true_depth_mm"] for r in rs]),
                    "mean_depth_error_mm": _mean([r["depth_error_mm"] for r in ok]),
                    "mean_signed_depth_error_mm": _mean([r["signed_depth_error_mm"] for r in ok]),
                    # blooms nothing hides (>= 98 % visible in both cameras): no cane in front
                    "n_unoccluded": len([r for r in ok if r["visible"] >= UNOCCLUDED]),
                    "mean_depth_error_unoccluded_mm": _mean(
                        [r["depth_error_mm"] for r in ok if r["visible"] >= UNOCCLUDED]
                    ),
                    "mean_x_error_mm": _mean([r["x_error_mm"] for r in ok]),
                    "var_x_error_mm2": _var([r["x_error_mm"] for r in ok]),
                    "mean_y_error_mm": _mean([r["y_error_mm"] for r in ok]),
                    "var_y_error_mm2": _var([r["y_error_mm"] for r in ok]),
                    "implied_disparity_error_px": _disparity_px(
                        _mean([r["depth_error_mm"] for r in ok]), b, d
                    ),
                    "paper_implied_disparity_error_px": _disparity_px(
                        _paper(PAPER_DEPTH_MM, b, d), b, d
                    ),
                    "shrub_scenes": len(sh),
                    "shrub_seen": seen,
                    "shrub_matched": matched,
                    "unmatched_pct": 100.0 * (seen - matched) / seen if seen else float("nan"),
                    "unmatched_both_pct": _pct_missing(
                        sum(r["seen_both"] for r in sh), sum(r["matched_both"] for r in sh)
                    ),
                    "shrub_false_targets": sum(r["false_targets"] for r in sh),
                    "paper_depth_error_mm": _paper(PAPER_DEPTH_MM, b, d),
                    "paper_unmatched_pct": _paper(PAPER_UNMATCHED_PCT, b, d),
                }
            )
    ok = [r for r in depth if r["found"]]
    y = [r["depth_error_mm"] for r in ok]
    fa = [r["distance_mm"] for r in ok]
    fb = [r["baseline_mm"] for r in ok]
    anova = two_way_anova(y, fa, fb, ("depth", "baseline")) if len(ok) > len(cells) else {}
    posthoc: dict[str, Any] = {
        "note": "Tukey HSD at 1 % (scipy.stats.tukey_hsd); the rose paper used Duncan's "
        "multiple range test at 1 %, which is less conservative",
        "depth": tukey_groups(y, [f"{int(v)} mm" for v in fa]),
        "baseline": tukey_groups(y, [f"{int(v)} mm" for v in fb]),
        "cells": tukey_groups(y, [f"{int(b)}/{int(d)}" for b, d in zip(fb, fa, strict=True)]),
    }
    per_depth = [
        {
            "distance_mm": d,
            "mean_depth_error_mm": _mean(
                [r["depth_error_mm"] for r in ok if r["distance_mm"] == d]
            ),
        }
        for d in distances
    ]
    per_baseline = [
        {
            "baseline_mm": b,
            "mean_depth_error_mm": _mean(
                [r["depth_error_mm"] for r in ok if r["baseline_mm"] == b]
            ),
        }
        for b in baselines
    ]
    doc = {
        "experiment": "stereo-error",
        "design": {
            "baselines_mm": list(baselines),
            "distances_mm": list(distances),
            "reps": reps,
            "shrub_reps": shrub_reps,
            "shrub": SHRUB,
        },
        "cells": cells,
        "per_depth": per_depth,
        "per_baseline": per_baseline,
        "anova": anova,
        "posthoc": posthoc,
        "trials": results,
    }
    table = format_table(
        cells,
        [
            ("baseline_mm", "b mm", ".0f"),
            ("distance_mm", "Z mm", ".0f"),
            ("n", "n", "d"),
            ("missed", "miss", "d"),
            ("mean_depth_error_mm", "depth err", ".2f"),
            ("paper_depth_error_mm", "paper", ".2f"),
            ("mean_depth_error_unoccluded_mm", "unocc.", ".2f"),
            ("mean_x_error_mm", "X err", ".2f"),
            ("var_x_error_mm2", "X var", ".2f"),
            ("mean_y_error_mm", "Y err", ".2f"),
            ("var_y_error_mm2", "Y var", ".2f"),
            ("implied_disparity_error_px", "disp px", ".2f"),
            ("paper_implied_disparity_error_px", "paper px", ".2f"),
            ("unmatched_pct", "unmatched %", ".1f"),
            ("paper_unmatched_pct", "paper %", ".1f"),
            ("unmatched_both_pct", "unm. both %", ".1f"),
        ],
    )
    if anova:
        arows = [{"source": k, **v} for k, v in anova.items()]
        table += "\n\nTwo-way ANOVA of the depth error\n" + format_table(
            arows,
            [
                ("source", "source", ""),
                ("df", "DF", "d"),
                ("ss", "SS", ".2f"),
                ("ms", "MS", ".2f"),
                ("f", "F", ".2f"),
                ("p", "p", ".2e"),
            ],
        )
    for factor in ("depth", "baseline"):
        g: list[dict[str, Any]] = posthoc[factor]["groups"]
        if g:
            table += f"\nTukey HSD ({factor}): " + ", ".join(
                f"{x['label']} {x['mean']:.2f}{x['letters']}" for x in g
            )
    return Outcome("stereo-error", doc, tuple(cells), table, extra_csv={"trials": tuple(results)})


def _pct_missing(seen: int, matched: int) -> float:
    return 100.0 * (seen - matched) / seen if seen else float("nan")


def _disparity_px(depth_error_mm: float | None, b: float, d: float) -> float | None:
    """The disparity error [px] that explains a depth error: dZ = Z^2 / (f b) * dd (f = 800 px)."""
    if depth_error_mm is None:
        return None
    return depth_error_mm * F_PX * b / d**2


def _paper(table: Mapping[float, tuple[float, ...]], b: float, d: float) -> float | None:
    if b in table and d in DISTANCES_MM:
        return table[b][DISTANCES_MM.index(d)]
    return None


def plot(outcome: Outcome, path: Path) -> None:
    """Depth error vs distance per baseline (ours solid, paper dashed); unmatched % likewise."""
    fig, axes = new_figure(3, 4.4, 3.6)
    cells = list(outcome.rows)
    for b in sorted({c["baseline_mm"] for c in cells}):
        sel = [c for c in cells if c["baseline_mm"] == b]
        x = [c["distance_mm"] for c in sel]
        (line,) = axes[0].plot(
            x, [c["mean_depth_error_mm"] for c in sel], "o-", label=f"sim {b:.0f} mm"
        )
        if b in PAPER_DEPTH_MM:
            axes[0].plot(
                DISTANCES_MM,
                PAPER_DEPTH_MM[b],
                "s--",
                color=line.get_color(),
                alpha=0.6,
                label=f"paper {b:.0f} mm",
            )
        axes[1].plot(
            x,
            [c["mean_x_error_mm"] for c in sel],
            "o-",
            color=line.get_color(),
            label=f"X {b:.0f} mm",
        )
        axes[1].plot(
            x,
            [c["mean_y_error_mm"] for c in sel],
            "^:",
            color=line.get_color(),
            label=f"Y {b:.0f} mm",
        )
        axes[2].plot(
            x,
            [c["unmatched_pct"] for c in sel],
            "o-",
            color=line.get_color(),
            label=f"sim {b:.0f} mm",
        )
        if b in PAPER_UNMATCHED_PCT:
            axes[2].plot(
                DISTANCES_MM,
                PAPER_UNMATCHED_PCT[b],
                "s--",
                color=line.get_color(),
                alpha=0.6,
                label=f"paper {b:.0f} mm",
            )
    axes[0].set_yscale("log")
    for ax, t in zip(
        axes,
        ("mean |depth error| [mm]", "mean |X|, |Y| error [mm]", "unmatched blooms [%]"),
        strict=True,
    ):
        ax.set_xlabel("distance [mm]")
        ax.set_ylabel(t)
        ax.legend(fontsize=7)
    axes[0].set_title("Tables 2-4")
    axes[1].set_title("Tables 5-6")
    axes[2].set_title("Table 7 (whole shrub)")
    save_figure(fig, path)
