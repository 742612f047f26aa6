"""The harvester's strategy: the scenario's harvester section over the measured settings."""

from __future__ import annotations

from dataclasses import replace
from typing import get_args

import pytest

from robot import Arm
from sim.campaign import make_plan, parse_sweep
from sim.errors import ScenarioError
from sim.scenario import HarvesterConfig, default_scenario, scenario_from_dict
from sim.strategy import (
    HARVEST_VISION,
    PLAN_CONFIG,
    PROBE_STEPS_M,
    RETRY_PITCHES,
    strategy,
)
from sim.targets import DEPTH_BIAS_M
from vision.pipeline import METHODS, PipelineParams


@pytest.mark.parametrize("crop", ["rose", "litchi"])
def test_the_default_strategy_is_the_measured_one(crop: str) -> None:
    s = strategy(default_scenario(crop))
    assert s.first == replace(PLAN_CONFIG, carry_acceleration_scale=0.5)
    assert s.retry == replace(s.first, pitches=RETRY_PITCHES)
    assert s.first.pitches[0] != s.retry.pitches[0]  # a retry comes from another pitch
    assert (s.max_attempts, s.max_regrips, s.retry_deeper_m) == (2, 2, 0.01)
    assert s.probes_m == PROBE_STEPS_M[crop]
    assert s.depth_bias_m == DEPTH_BIAS_M[crop]
    assert s.vision == HARVEST_VISION[crop]
    assert s.method is None


def test_the_harvester_section_sets_the_strategy() -> None:
    sc = scenario_from_dict(
        {
            "crop": "litchi",
            "harvester": {
                "approach_opening_mm": 12.0,
                "max_attempts": 3,
                "retry_deeper_mm": 5.0,
                "max_regrips": 0,
                "probe_steps_mm": [10.0, -20.0],
                "depth_bias_mm": 0.0,
                "carry_acceleration_scale": 0.25,
                "vision": "localize",
                "vision_method": "ncc",
            },
        }
    )
    s = strategy(sc)
    for cfg in (s.first, s.retry):
        assert cfg.approach_opening_m == pytest.approx(0.012)
        assert cfg.carry_acceleration_scale == 0.25
    assert (s.max_attempts, s.max_regrips) == (3, 0)
    assert s.retry_deeper_m == pytest.approx(0.005)
    assert s.probes_m == pytest.approx((0.01, -0.02))
    assert s.depth_bias_m == 0.0
    assert s.vision == PipelineParams()
    assert s.method == "ncc"


def test_the_opening_bound_is_the_clippers_full_half_gap() -> None:
    full_mm = Arm.load().clipper.open * 1000.0
    scenario_from_dict({"harvester": {"approach_opening_mm": full_mm}})
    with pytest.raises(ScenarioError, match="approach_opening_mm"):
        scenario_from_dict({"harvester": {"approach_opening_mm": full_mm + 0.5}})


def test_a_campaign_sweeps_the_harvester() -> None:
    plan = make_plan(["rose_default"], (0,), [parse_sweep("harvester.approach_opening_mm=12,20")])
    openings = [spec.scenario["harvester"]["approach_opening_mm"] for spec in plan.episodes]
    assert openings == [12, 20]


def test_the_schema_offers_the_pipelines_methods() -> None:
    (literal, _none) = get_args(HarvesterConfig.model_fields["vision_method"].annotation)
    assert set(get_args(literal)) == set(METHODS)
