"""Episode results: one record per harvestable unit and a summary (result.json, DESIGN.md).

Wall-clock figures carry "wall" in their key; everything else is reproducible from the
scenario and seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

# Why a unit was not harvested, in the order the episode's stages can fail.
FAILURES = (
    "not_detected",  # no camera's segmentation found it
    "unmatched",  # seen but not matched across cameras into a 3D target
    "mislocalised",  # a 3D target, too far from the truth for the clipper to close on its stem
    "unreachable",  # no IK / motion reaches its estimated cut pose
    "missed_cut",  # the jaws closed but not on its stem
    "dropped",  # cut, but not in the bin at the end
    "timeout",  # the episode's time limit came first
    "error",  # the episode failed (a physics warning, NaN state) while working on it
)


@dataclass(frozen=True)
class BloomResult:
    """What happened to one harvestable unit (ids as in truth.json)."""

    id: str
    true_position: tuple[float, float, float]
    estimated_position: tuple[float, float, float] | None
    error_mm: float | None
    detected: bool
    matched: bool
    attempted: bool
    cut: bool
    in_bin: bool
    failure: str | None
    cycle_time_s: float | None

    @property
    def harvested(self) -> bool:
        """Cut and lying in the bin."""
        return self.cut and self.in_bin


@dataclass(frozen=True)
class Summary:
    """Episode totals."""

    total: int
    detected: int
    matched: int
    attempted: int
    harvested: int
    success_rate: float
    false_targets: int
    knocked_off: int
    mean_error_mm: float | None
    mean_cycle_time_s: float | None
    sim_time_s: float
    leaves_touched: int
    stems_touched: int
    other_blooms_touched: int
    wall_time_s: float
    wall_split_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class EpisodeResult:
    """One harvest episode: the resolved scenario, the seed, per-unit records and the summary."""

    scenario: dict[str, Any]
    seed: int
    blooms: tuple[BloomResult, ...]
    summary: Summary
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The result.json document."""
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "seed": self.seed,
            "blooms": [asdict(b) for b in self.blooms],
            "summary": asdict(self.summary),
        }
        if self.error is not None:
            out["error"] = self.error
        return out

    def reproducible(self) -> dict[str, Any]:
        """to_dict() without the wall-clock figures (what determinism guarantees)."""

        def strip(v: Any) -> Any:
            if isinstance(v, dict):
                return {k: strip(x) for k, x in v.items() if "wall" not in k}
            if isinstance(v, list):
                return [strip(x) for x in v]
            return v

        return strip(self.to_dict())


def summarise(
    blooms: list[BloomResult],
    false_targets: int,
    knocked_off: int,
    sim_time_s: float,
    damage: dict[str, int],
    wall_split_s: dict[str, float],
) -> Summary:
    """The summary of per-unit records."""
    errors = [b.error_mm for b in blooms if b.error_mm is not None]
    cycles = [b.cycle_time_s for b in blooms if b.harvested and b.cycle_time_s is not None]
    harvested = sum(b.harvested for b in blooms)
    return Summary(
        total=len(blooms),
        detected=sum(b.detected for b in blooms),
        matched=sum(b.matched for b in blooms),
        attempted=sum(b.attempted for b in blooms),
        harvested=harvested,
        success_rate=round(harvested / len(blooms), 6) if blooms else 0.0,
        false_targets=false_targets,
        knocked_off=knocked_off,
        mean_error_mm=round(float(np.mean(errors)), 3) if errors else None,
        mean_cycle_time_s=round(float(np.mean(cycles)), 3) if cycles else None,
        sim_time_s=round(sim_time_s, 4),
        leaves_touched=damage.get("leaves_touched", 0),
        stems_touched=damage.get("stems_touched", 0),
        other_blooms_touched=damage.get("other_blooms_touched", 0),
        wall_time_s=round(sum(wall_split_s.values()), 3),
        wall_split_s={k: round(v, 3) for k, v in wall_split_s.items()},
    )
