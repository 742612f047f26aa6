"""`harvest experiment litchi`: the litchi paper's recognition, matching and error vs distance.

Scenes: a small litchi tree (`TREE`: clusters of 3-6 fruit, canopy radius 0.12 m) with the
stereo rig (100 mm) `distance` in front of the canopy axis, 300..1600 mm, half of the scenes
without leaves and half with `LEAVES` leaves. Every fruit gets its own visible fraction in
each camera (rendered segmentation, `sim.truth.visibility` per fruit geom): a fruit is
*unoccluded* when it shows >= 95 % of itself in both cameras, *partly occluded* when its lower
fraction lies in [30 %, 95 %) (less is left out, as in the paper's two classes).

Recognition (per fruit and camera): a segmented region's centre lies within the fruit's
projected radius of its projected centre. Matching (per fruit recognised in both images): a
target of the vision pipeline ("epipolar" on a pair, the litchi segmentation with its wavelet
normalisation, K-means and Hough circles) lies within the fruit's radius of its centre and
nearer to it than to any other fruit. Error: distance of that target to the fruit centre [mm].
"""

from __future__ import annotations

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
)

DISTANCES_MM = (300.0, 500.0, 700.0, 900.0, 1100.0, 1300.0, 1600.0)  # litchi paper: 0.3-1.6 m
REPS = 4  # scenes per distance (half without leaves)
LEAVES = 150
TREE: dict[str, Any] = {
    "blooms": 3,
    "distance_m": 0.65,
    "canopy_radius_m": 0.12,
    "bloom_height_m": [0.78, 0.9],
    "min_spacing_m": 0.1,
}
RIG_Z_M = 0.85
UNOCCLUDED = 0.95  # visible fraction in both cameras
PARTLY = 0.30
# Litchi paper (abstract): recognition 98.8 % / 97.5 %, matched 98 % / 94 %, error < 15 mm.
PAPER = {
    "unoccluded": {"recognition_pct": 98.8, "matched_pct": 98.0},
    "partly occluded": {"recognition_pct": 97.5, "matched_pct": 94.0},
}
PAPER_MAX_ERROR_MM = 15.0
CLUSTER_MATCH_M = 0.025  # a target this near one of a cluster's fruit finds the cluster [m]


@dataclass(frozen=True)
class Trial:
    """One litchi scene: rig `distance_mm` from the canopy axis, with or without leaves."""

    distance_mm: float
    leaves: int
    rep: int


def run_trial(t: Trial) -> list[Row]:
    """Render one scene, localise, and score every fruit in view (one row per fruit)."""
    import mujoco

    from sim.render import SceneRenderer
    from sim.scenario import scenario_from_dict
    from sim.snapshot import take_snapshot
    from sim.truth import target_geoms, visibility
    from vision.pipeline import run_pipeline

    D = t.distance_mm / 1000.0
    x = float(TREE["distance_m"])
    sc = scenario_from_dict(
        {
            "name": "litchi_experiment",
            "crop": "litchi",
            "plant": dict(TREE, leaves=t.leaves),
            "cameras": {"position_m": [x - D, 0.0, RIG_Z_M], "look_at_m": [x, 0.0, RIG_Z_M]},
        }
    )
    seed = 1000 * t.rep + int(t.distance_mm) + t.leaves
    snap = take_snapshot(sc, seed, overview=False, truth=False)
    model, data, rig = snap.model, snap.data, snap.rig
    groups = target_geoms(model, snap.scene)
    geoms = [int(g) for ids in groups for g in ids]
    cluster_of = [ci for ci, ids in enumerate(groups) for _ in ids]
    with SceneRenderer(model, sc.cameras.width, sc.cameras.height, shadows=False) as r:
        vis = visibility(r, data, snap.scene.rig_cameras, [np.array([g]) for g in geoms])
    mujoco.mj_forward(model, data)
    centres = np.array([data.geom_xpos[g] for g in geoms]).reshape(-1, 3)
    radii = np.array([float(model.geom_size[g][0]) for g in geoms])
    loc = run_pipeline(snap.rig_images_bgr(), rig, "litchi")
    est = np.array([tg.position for tg in loc.targets]).reshape(-1, 3)
    rows: list[Row] = []
    for k, (c, rad) in enumerate(zip(centres, radii, strict=True)):
        v = float(vis[k].min())
        if v < PARTLY:
            continue
        cls = "unoccluded" if v >= UNOCCLUDED else "partly occluded"
        recog = []
        for ci, cam in enumerate(rig.cameras):
            uv = cam.project(c[None])[0]
            r_px = cam.K[0, 0] * rad / float(cam.depth(c[None])[0])
            cents = loc.segmentations[ci].centroids
            recog.append(
                bool(len(cents)) and float(np.linalg.norm(cents - uv, axis=1).min()) <= r_px
            )
        err = None
        near = False
        if len(est):
            dists = np.linalg.norm(est - c, axis=1)
            near = bool(dists.min() <= CLUSTER_MATCH_M)
            j = int(np.argmin(dists))
            nearest = int(np.argmin(np.linalg.norm(centres - est[j], axis=1)))
            if dists[j] <= rad and nearest == k:
                err = float(dists[j]) * 1e3
        rows.append(
            {
                "distance_mm": t.distance_mm,
                "leaves": t.leaves,
                "rep": t.rep,
                "cluster": cluster_of[k],
                "class": cls,
                "visible": v,
                "depth_mm": float(rig[0].depth(c[None])[0]) * 1e3,
                # plain bools: numpy's bool_ + bool_ is a logical or, not a count
                "recognised_left": bool(recog[0]),
                "recognised_right": bool(recog[1]),
                "matched": err is not None,
                "target_within_25mm": near,
                "error_mm": err,
            }
        )
    return rows


def run(options: Options) -> Outcome:
    """Scenes at every distance, with and without leaves; rates per class, error per distance."""
    distances = (400.0, 1200.0) if options.quick else DISTANCES_MM
    reps = options.reps or (2 if options.quick else REPS)
    trials = [Trial(d, LEAVES if r % 2 else 0, r) for d in distances for r in range(reps)]
    per = parallel_map(run_trial, trials, options.workers, "litchi scenes", options.progress)
    fruit = [f for rows in per for f in rows]
    rows: list[Row] = []
    for cls in ("unoccluded", "partly occluded"):
        fs = [f for f in fruit if f["class"] == cls]
        imgs = 2 * len(fs)
        rec = sum(f["recognised_left"] + f["recognised_right"] for f in fs)
        both = [f for f in fs if f["recognised_left"] and f["recognised_right"]]
        matched = [f for f in both if f["matched"]]
        errs = [f["error_mm"] for f in matched]
        rows.append(
            {
                "row": "class",
                "class": cls,
                "fruit": len(fs),
                "recognition_pct": 100.0 * rec / imgs if imgs else float("nan"),
                "matched_pct": 100.0 * len(matched) / len(both) if both else float("nan"),
                "mean_error_mm": float(np.mean(errs)) if errs else float("nan"),
                "max_error_mm": float(np.max(errs)) if errs else float("nan"),
                "paper_recognition_pct": PAPER[cls]["recognition_pct"],
                "paper_matched_pct": PAPER[cls]["matched_pct"],
            }
        )
    # the harvester's unit, a cluster: recognised in an image when any of its fruit is,
    # matched when a target lies within 25 mm of one of its fruit (scripts/bench_vision.py;
    # the episode cuts the cluster's stalk)
    clusters: dict[tuple[Any, ...], list[Row]] = {}
    for f in fruit:
        clusters.setdefault((f["distance_mm"], f["leaves"], f["rep"], f["cluster"]), []).append(f)
    rec_l = [any(f["recognised_left"] for f in fs) for fs in clusters.values()]
    rec_r = [any(f["recognised_right"] for f in fs) for fs in clusters.values()]
    both_c = [lft and rgt for lft, rgt in zip(rec_l, rec_r, strict=True)]
    match_c = [any(f["target_within_25mm"] for f in fs) for fs in clusters.values()]
    n_both = sum(both_c)
    rows.append(
        {
            "row": "class",
            "class": "clusters (any fruit)",
            "fruit": len(clusters),
            "recognition_pct": 100.0 * (sum(rec_l) + sum(rec_r)) / (2 * len(clusters))
            if clusters
            else float("nan"),
            "matched_pct": 100.0
            * sum(m for m, b in zip(match_c, both_c, strict=True) if b)
            / n_both
            if n_both
            else float("nan"),
            "mean_error_mm": float("nan"),
            "max_error_mm": float("nan"),
            "paper_recognition_pct": None,
            "paper_matched_pct": None,
        }
    )
    for d in distances:
        fs = [f for f in fruit if f["distance_mm"] == d]
        both = [f for f in fs if f["recognised_left"] and f["recognised_right"]]
        errs = [f["error_mm"] for f in both if f["matched"]]
        rows.append(
            {
                "row": "distance",
                "distance_mm": d,
                "fruit": len(fs),
                "recognition_pct": 100.0
                * sum(f["recognised_left"] + f["recognised_right"] for f in fs)
                / (2 * len(fs))
                if fs
                else float("nan"),
                "matched_pct": 100.0 * len(errs) / len(both) if both else float("nan"),
                "mean_error_mm": float(np.mean(errs)) if errs else float("nan"),
                "max_error_mm": float(np.max(errs)) if errs else float("nan"),
                "paper_max_error_mm": PAPER_MAX_ERROR_MM,
            }
        )
    doc = {
        "experiment": "litchi",
        "design": {
            "distances_mm": list(distances),
            "reps": reps,
            "leaves": [0, LEAVES],
            "tree": TREE,
            "unoccluded_min_visible": UNOCCLUDED,
            "partly_occluded_min_visible": PARTLY,
        },
        "rows": rows,
        "fruit": fruit,
    }
    table = (
        format_table(
            [r for r in rows if r["row"] == "class"],
            [
                ("class", "class", ""),
                ("fruit", "fruit", "d"),
                ("recognition_pct", "recognised %", ".1f"),
                ("paper_recognition_pct", "paper", ".1f"),
                ("matched_pct", "matched %", ".1f"),
                ("paper_matched_pct", "paper", ".1f"),
                ("mean_error_mm", "err mm", ".2f"),
                ("max_error_mm", "max mm", ".2f"),
            ],
        )
        + "\n\n"
        + format_table(
            [r for r in rows if r["row"] == "distance"],
            [
                ("distance_mm", "distance mm", ".0f"),
                ("fruit", "fruit", "d"),
                ("recognition_pct", "recognised %", ".1f"),
                ("matched_pct", "matched %", ".1f"),
                ("mean_error_mm", "err mm", ".2f"),
                ("max_error_mm", "max mm", ".2f"),
            ],
        )
    )
    return Outcome("litchi", doc, tuple(rows), table, extra_csv={"fruit": tuple(fruit)})


def plot(outcome: Outcome, path: Path) -> None:
    """Error vs distance (mean, max, paper bound) and recognition / matching per class."""
    rows = list(outcome.rows)
    fruit = outcome.doc["fruit"]
    fig, axes = new_figure(2, 5.0, 3.6)
    dist = [r for r in rows if r["row"] == "distance"]
    ok = [f for f in fruit if f["error_mm"] is not None]
    axes[0].scatter(
        [f["depth_mm"] for f in ok],
        [f["error_mm"] for f in ok],
        s=8,
        alpha=0.4,
        label="each matched fruit",
    )
    axes[0].plot(
        [r["distance_mm"] for r in dist],
        [r["mean_error_mm"] for r in dist],
        "o-",
        label="mean per rig distance",
    )
    axes[0].axhline(PAPER_MAX_ERROR_MM, ls="--", color="k", label="paper: < 15 mm")
    axes[0].set_xlabel("distance [mm]")
    axes[0].set_ylabel("localisation error [mm]")
    axes[0].legend(fontsize=7)
    cls = [r for r in rows if r["row"] == "class" and r["paper_recognition_pct"] is not None]
    x = np.arange(len(cls))
    axes[1].bar(x - 0.3, [r["recognition_pct"] for r in cls], 0.2, label="recognised (sim)")
    axes[1].bar(x - 0.1, [r["paper_recognition_pct"] for r in cls], 0.2, label="recognised (paper)")
    axes[1].bar(x + 0.1, [r["matched_pct"] for r in cls], 0.2, label="matched (sim)")
    axes[1].bar(x + 0.3, [r["paper_matched_pct"] for r in cls], 0.2, label="matched (paper)")
    axes[1].set_xticks(x, [r["class"] for r in cls])
    axes[1].set_ylabel("%")
    axes[1].set_ylim(0, 105)
    axes[1].legend(fontsize=7, loc="lower left")
    save_figure(fig, path)
