"""The harvester's strategy in an episode: the scenario's harvester section, resolved.

The measured settings live here with how they were measured (docs/harvest.md); the scenario's
`[harvester]` section (`sim.scenario.HarvesterConfig`) changes them per scenario, so that a
campaign can sweep them (`harvest campaign ... --set harvester.max_attempts=1,2,3`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from robot import HarvestConfig
from sim.scenario import Scenario
from sim.targets import DEPTH_BIAS_M
from vision.pipeline import PipelineParams

# Moves to and from the plant pass through a folded pose 0.25 m from the yaw axis: the shrub's
# front face stands >= 0.3 m away (distance 0.62 m - canopy radius 0.25 m - leaves).
# Over the bin the clipper points down (DROP_PITCH): a bloom whose head hooks over an open
# jaw slides off it instead of hanging there. The park pose the cameras look from keeps the
# clipper level (pointing down raises the upper arm into the right camera's view).
DROP_PITCH = -0.8
# The plan's settings that no scenario changes. The moves through the transit pose leave for
# the next pose 0.3 s before they would stop there: rose_default 0-19 cycle 6.23 -> 5.73 s,
# harvested 146 -> 146, leaves touched +6 %.
PLAN_CONFIG = HarvestConfig(transit_radius_m=0.25, drop_pitch=DROP_PITCH, transit_blend_s=0.3)
# A retry comes from another approach pitch than the first attempt's.
RETRY_PITCHES = (0.3, -0.3, 0.6, 0.0, -0.6, 0.9)
# Shut on nothing: close again this much deeper [m], per crop, one step per such close of an
# attempt (the last step repeats). A rose stem stands deeper than the cameras' view of the bloom
# suggests (DEPTH_BIAS_M in sim.targets is the mean of that, the probe takes the spread), and
# the plant is rigid. A litchi twig hangs free: of 52 closes that shut on nothing on
# litchi_default seeds 0-39 (truth read for analysis only), the twig stood in the throat behind
# the pads in 34 (median 30 mm nearer than the cut point), beyond the pads' tips in 10 (+45..
# +50 mm). So the litchi probe first closes 15 mm nearer, then 30 mm deeper than the first
# close (where the rose probe's two steps end). litchi_default seeds 0-79, harvested before ->
# after: 396 -> 410 of 480, drops 20 -> 11 (docs/harvest.md).
PROBE_STEPS_M: Mapping[str, tuple[float, ...]] = {"rose": (0.015,), "litchi": (-0.015, 0.045)}
# The harvester's vision settings, per crop: the localisation pipeline's rose defaults drop
# blooms whose silhouette the image border or a merge cuts and take depth from the silhouette
# ends, its defaults drop fragments too small for a bloom or a fruit (the best localisation
# answer: fewer false targets, docs/vision.md), but the clipper tolerates 10-20 mm and a wasted
# attempt costs only time, so the harvest keeps every match. Measured: rose_default seeds 0-19
# with the target memory, these settings 146/200, the defaults 133 (135/200 with session 8's
# code); litchi_default seeds 0-119 with the fragments 626/720, without them 623/720; rose
# seeds 0-19 with the 18 mm fragment floor 148/200, without it 149/200.
HARVEST_VISION: Mapping[str, PipelineParams] = {
    "rose": PipelineParams(
        edges=False,
        max_size_m=float("inf"),
        max_border_frac=float("inf"),
        fit_cut=False,
        min_size_m=0.0,
    ),
    "litchi": PipelineParams(min_size_m=0.0),
}


@dataclass(frozen=True)
class Strategy:
    """What the harvester does in one episode.

    Attributes:
        first: The plan's settings for a unit's first attempt.
        retry: Those of its later attempts (other approach pitches first).
        max_attempts: Tries per unit.
        retry_deeper_m: How much deeper than the estimate a retry aims [m].
        max_regrips: Regrips per attempt.
        probes_m: Shut on nothing: how much deeper to close again, step by step [m].
        depth_bias_m: How much deeper than the seen unit the cut point is aimed [m].
        vision: The localisation pipeline's settings.
        method: Its matching method (None: the crop's default).
    """

    first: HarvestConfig
    retry: HarvestConfig
    max_attempts: int
    retry_deeper_m: float
    max_regrips: int
    probes_m: tuple[float, ...]
    depth_bias_m: float
    vision: PipelineParams
    method: str | None


def strategy(scenario: Scenario) -> Strategy:
    """The strategy a scenario asks for: its harvester section over the measured settings."""
    h, crop = scenario.harvester, scenario.crop
    opening = None if h.approach_opening_mm is None else h.approach_opening_mm / 1000.0
    first = replace(
        PLAN_CONFIG,
        approach_opening_m=opening,
        carry_acceleration_scale=h.carry_acceleration_scale,
    )
    probes = h.probe_steps_mm
    bias = h.depth_bias_mm
    return Strategy(
        first=first,
        retry=replace(first, pitches=RETRY_PITCHES),
        max_attempts=h.max_attempts,
        retry_deeper_m=h.retry_deeper_mm / 1000.0,
        max_regrips=h.max_regrips,
        probes_m=PROBE_STEPS_M[crop] if probes is None else tuple(x / 1000.0 for x in probes),
        depth_bias_m=DEPTH_BIAS_M[crop] if bias is None else bias / 1000.0,
        vision=HARVEST_VISION[crop] if h.vision == "harvest" else PipelineParams(),
        method=h.vision_method,
    )
