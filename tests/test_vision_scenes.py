"""CI regression of the vision on rendered scenes: recall, precision and error hold.

Renders fixed seeds of each scenario in tests/baselines/vision.json (as `harvest scene` does),
localises with the vision defaults from the images and the rig alone, and scores against the
truth (sim.vision_score). Fails when the long-run recall or precision stored there lies above
the 95 % Wilson interval of the CI seeds' figure, or when the CI seeds' mean error of the seen
units exceeds the long-run mean by more than three standard errors. To re-baseline after a
deliberate change: `python scripts/update_vision_baseline.py` (the command is in the file).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sim.stats import wilson_interval
from sim.vision_score import pool, score_rendered, score_scene

BASELINE = json.loads((Path(__file__).parent / "baselines" / "vision.json").read_text())
SCENARIOS = BASELINE["scenarios"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_vision_holds_on_rendered_scenes(name: str) -> None:
    base = SCENARIOS[name]
    now = pool(score_rendered(name, seed) for seed in base["ci_seeds"])
    # the same scenes as when the baseline was written (else the scene code changed: re-baseline)
    assert now.seen == base["ci"]["seen"], f"{name}: {now.seen} seen units, baseline {base['ci']}"
    figures = f"{name}: now {now}, baseline {base}"
    assert base["found"] / base["seen"] <= wilson_interval(now.found, now.seen)[1], figures
    assert base["true"] / base["targets"] <= wilson_interval(now.true, now.targets)[1], figures
    margin = 3.0 * base["err_std_mm"] / math.sqrt(max(1, now.n_err))
    assert now.err_mean_mm <= base["err_mean_mm"] + margin, figures


def test_scoring_counts_seen_units_true_targets_and_errors() -> None:
    truth = [
        {"position": [0.0, 0.0, 1.0], "visible": [1.0, 0.9]},  # seen, found 10 mm off
        {"position": [0.2, 0.0, 1.0], "visible": [1.0, 0.4]},  # not seen (one camera)
        {"position": [0.4, 0.0, 1.0], "visible": [0.6, 0.7]},  # seen, missed
    ]
    targets = [[0.01, 0.0, 1.0], [0.2, 0.02, 1.0], [0.6, 0.0, 1.0]]  # the last is false
    fig = pool([score_scene(np.array(targets), truth, "rose")] * 2)
    assert (fig.seen, fig.found, fig.targets, fig.true) == (4, 2, 6, 4)
    assert fig.err_mean_mm == pytest.approx(10.0)
    assert fig.err_std_mm == pytest.approx(0.0, abs=1e-6)
    # a litchi target on any fruit of a cluster finds it; its error is to that fruit
    cluster = [{"fruit_positions": [[0, 0, 1], [0.05, 0, 1]], "visible": [1, 1]}]
    s = score_scene(np.array([[0.05, 0.0, 1.003]]), cluster, "litchi")
    assert (s["found_seen"], s["true"]) == (1, 1)
    assert s["err_seen_sum_mm"] == pytest.approx(3.0)
