"""CI regression of the harvest success rate on fixed seeds of the default scenarios.

Fails when the success rate falls below the stored baseline (tests/baselines/success.json, the
rate of a longer run) by more than its statistical margin: the baseline rate must lie inside or
below the 95 % Wilson interval of the rate measured now on the file's CI seeds. To re-baseline
after a deliberate change: `python scripts/update_baseline.py` (the command is in the file).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.episode import run_episode
from sim.scenario import load_scenario
from sim.stats import wilson_interval

BASELINES = json.loads((Path(__file__).parent / "baselines" / "success.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BASELINES))
def test_success_rate_holds(name: str) -> None:
    base = BASELINES[name]
    scenario = load_scenario(name)
    harvested = total = 0
    for seed in base["ci_seeds"]:
        summary = run_episode(scenario, seed).summary
        harvested += summary.harvested
        total += summary.total
    assert total == base["ci_total"]
    _, upper = wilson_interval(harvested, total)
    baseline_rate = base["harvested"] / base["total"]
    assert baseline_rate <= upper, (
        f"{name}: {harvested}/{total} harvested, baseline {base['harvested']}/{base['total']}"
    )
