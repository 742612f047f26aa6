"""Where harvestable units go in a canopy: front-biased, within a height band, spaced apart."""

from __future__ import annotations

import numpy as np

from sim.errors import SceneError

# Azimuth of the side of the plant that faces the arm and cameras (they stand at -x of it).
FRONT_AZIMUTH = np.pi


def sample_unit_centres(
    rng: np.random.Generator,
    base: np.ndarray,
    count: int,
    height_m: tuple[float, float],
    canopy_radius_m: float,
    min_spacing_m: float,
    front_half_angle: float = np.deg2rad(80.0),
    inner_fraction: float = 0.35,
) -> np.ndarray:
    """Centres (count, 3) of blooms or clusters in the world frame.

    Blooms grow on the canopy surface, and the harvester works one face of the plant: azimuths
    are drawn within `front_half_angle` of the side facing the arm, radii in
    [inner_fraction, 1] x canopy radius. Rejection sampling keeps `min_spacing_m` between centres;
    when the canopy is too crowded the spacing is relaxed step by step rather than failing.
    """
    centres: list[np.ndarray] = []
    spacing = min_spacing_m
    attempts = 0
    while len(centres) < count:
        attempts += 1
        if attempts % 400 == 0:
            spacing *= 0.85
            if spacing < 1e-3:
                raise SceneError(
                    f"cannot place {count} units in a canopy of radius {canopy_radius_m} m"
                )
        az = FRONT_AZIMUTH + rng.uniform(-front_half_angle, front_half_angle)
        rho = canopy_radius_m * np.sqrt(rng.uniform(inner_fraction**2, 1.0))
        z = rng.uniform(*height_m)
        p = base + np.array([rho * np.cos(az), rho * np.sin(az), z])
        if all(np.linalg.norm(p - c) >= spacing for c in centres):
            centres.append(p)
    return np.array(centres).reshape(count, 3)
