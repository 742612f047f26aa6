"""Independent random streams per seed, so that changing one stage never shifts another's draws."""

from __future__ import annotations

import numpy as np

STREAMS = ("plant", "lighting", "noise", "episode")


def streams(seed: int) -> dict[str, np.random.Generator]:
    """One Generator per stage (plant, lighting, noise, episode), all derived from `seed`."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, children, strict=True)}
