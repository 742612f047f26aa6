"""Scoring vision targets against a scene's truth (truth.json records): recall, precision, error.

A unit (a rose bloom, a litchi cluster, or with level="fruit" a single litchi fruit) is *seen*
when at least two cameras see at least half of it; a target is true when it lies within 25 mm
of a unit centre (for a cluster: of one of its fruit). Used by scripts/bench_vision.py, the CI
regression of the vision (tests/test_vision_scenes.py) and scripts/update_vision_baseline.py.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MATCH_RADIUS_M = 0.025
# The figures `score` returns that add up over scenes (err_max_mm takes the maximum).
SUMMED = (
    "seen", "found_seen", "targets", "true", "false", "duplicates",
    "err_sum_mm", "n_err", "err_seen_sum_mm", "n_seen_err", "err_sq_seen_sum_mm2",
)  # fmt: skip


def units(
    truth: Sequence[Mapping[str, Any]], crop: str, level: str = "unit"
) -> tuple[list[np.ndarray], np.ndarray]:
    """Per unit, its candidate centres (k, 3) [m]; and whether it is 'seen'.

    'Seen': at least two cameras see at least half of it (truth.json "visible"). Units are rose
    blooms; for litchi, clusters (a target on any of a cluster's fruit counts for the cluster,
    its error is the distance to that fruit) or, with level="fruit", single fruit (a fruit takes
    its cluster's visibility, so hidden fruit of a seen cluster count as missed).
    """
    pos: list[np.ndarray] = []
    seen = []
    for b in truth:
        s = sum(v >= 0.5 for v in b["visible"]) >= 2
        if crop == "litchi" and level == "fruit":
            for p in b["fruit_positions"]:
                pos.append(np.array([p], float))
                seen.append(s)
        elif crop == "litchi":
            pos.append(np.array(b["fruit_positions"], float).reshape(-1, 3))
            seen.append(s)
        else:
            pos.append(np.array([b["position"]], float))
            seen.append(s)
    return pos, np.array(seen, bool)


def score(targets: np.ndarray, pos: list[np.ndarray], seen: np.ndarray) -> dict[str, float]:
    """Association within 25 mm; recall over seen units, precision over all targets.

    Every target within 25 mm of a unit is a true target (a cluster has many fruit, so many
    targets); a unit is found when some target lies within 25 mm of it; its error is that of its
    nearest target. Targets farther than 25 mm from every unit are false.
    """
    n_t, n_u = len(targets), len(pos)
    d = np.full((n_t, n_u), np.inf)
    for j, p in enumerate(pos):
        if n_t and len(p):
            d[:, j] = np.linalg.norm(targets[:, None] - p[None], axis=2).min(axis=1)
    near = d <= MATCH_RADIUS_M
    true_t = near.any(axis=1) if n_u else np.zeros(n_t, bool)
    hit = near.any(axis=0) if n_t else np.zeros(n_u, bool)
    best = d.min(axis=0) * 1e3 if n_t else np.zeros(n_u)
    errs = best[hit]
    errs_seen = best[hit & seen]
    # duplicates: true targets beyond one per unit (for roses, two targets on one bloom)
    claimed = int(hit.sum())
    return {
        "seen": int(seen.sum()),
        "found_seen": int((hit & seen).sum()),
        "targets": n_t,
        "true": int(true_t.sum()),
        "false": int((~true_t).sum()),
        "duplicates": max(0, int(true_t.sum()) - claimed),
        "err_sum_mm": float(errs.sum()),
        "n_err": len(errs),
        "err_seen_sum_mm": float(errs_seen.sum()),
        "n_seen_err": len(errs_seen),
        "err_sq_seen_sum_mm2": float(np.square(errs_seen).sum()),
        "err_max_mm": float(errs.max(initial=0.0)),
    }


def score_scene(
    targets: np.ndarray, truth: Sequence[Mapping[str, Any]], crop: str, level: str = "unit"
) -> dict[str, float]:
    """`score` of target positions (N, 3) [m] against a scene's truth.json records."""
    pos, seen = units(truth, crop, level)
    return score(np.asarray(targets, float).reshape(-1, 3), pos, seen)


@dataclass(frozen=True)
class VisionFigures:
    """Pooled figures of many scenes: seen units found, targets true, error of the seen ones."""

    seen: int
    found: int
    targets: int
    true: int
    n_err: int
    err_mean_mm: float
    err_std_mm: float

    @property
    def recall(self) -> float:
        return self.found / self.seen if self.seen else float("nan")

    @property
    def precision(self) -> float:
        return self.true / self.targets if self.targets else float("nan")


def pool(scores: Iterable[Mapping[str, float]]) -> VisionFigures:
    """Pool per-scene `score` dicts into recall, precision and the seen units' error."""
    t = dict.fromkeys(SUMMED, 0.0)
    for s in scores:
        for k in SUMMED:
            t[k] += s[k]
    n = int(t["n_seen_err"])
    mean = t["err_seen_sum_mm"] / n if n else float("nan")
    var = t["err_sq_seen_sum_mm2"] / n - mean * mean if n else float("nan")
    return VisionFigures(
        seen=int(t["seen"]),
        found=int(t["found_seen"]),
        targets=int(t["targets"]),
        true=int(t["true"]),
        n_err=n,
        err_mean_mm=mean,
        err_std_mm=float(np.sqrt(max(0.0, var))),
    )


def score_rendered(name: str, seed: int) -> dict[str, float]:
    """Render a scenario's scene for a seed (as `harvest scene` does), localise its blooms with
    the vision defaults from the rig's images and rig alone, and score them against the truth."""
    from sim.scenario import load_scenario
    from sim.snapshot import take_snapshot
    from vision.pipeline import run_pipeline

    scenario = load_scenario(name)
    snap = take_snapshot(scenario, seed, overview=False)
    loc = run_pipeline(snap.rig_images_bgr(), snap.rig, scenario.crop)
    targets = np.array([t.position for t in loc.targets])
    return score_scene(targets, [t.to_dict() for t in snap.truth], scenario.crop)
