"""Plain-data descriptions of a plant: what the procedural generators return.

Generators are pure functions of (scenario, numpy Generator) returning a `PlantSpec`; the scene
module turns it into MJCF. Keeping the plant as data makes it testable without compiling MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

GeomRole = Literal["stem", "leaf", "flower", "sepal", "peduncle", "fruit", "pedicel"]


@dataclass(frozen=True)
class GeomSpec:
    """One geom, in the frame of the body that holds it.

    Attributes:
        type: MJCF geom type ("sphere", "ellipsoid", "capsule", "cylinder", "box").
        role: What the geom is, which decides its collision class and whether it is "the bloom".
        rgba: Colour.
        size: MJCF size; for capsules given by `fromto`, only the radius.
        pos: Position in the body frame [m] (ignored when `fromto` is set).
        quat: Orientation (w, x, y, z) in the body frame.
        fromto: Segment end points (6,) in the body frame [m], for capsules and cylinders.
        part: Of a plant geom, the plant body that holds it: 0 the fixed crown, k >= 1 the
            k-th cane (`PlantSpec.canes`); ignored in a unit's geoms.
    """

    type: str
    role: GeomRole
    rgba: tuple[float, float, float, float]
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, ...] | None = None
    part: int = 0


@dataclass(frozen=True)
class BloomSpec:
    """One harvestable unit (a rose bloom, a litchi cluster): its own body, welded to the plant.

    Attributes:
        id: Stable identifier ("bloom_00"), also the body name in the scene.
        pos: Body origin in the world frame [m]: the bloom's (cluster's) centre.
        quat: Body orientation (w, x, y, z) in the world frame.
        geoms: Geoms in the body frame.
        cut_point: Where the clipper should cut, in the body frame [m].
        stem_axis: Unit direction of the stem at the cut point, pointing from the cut towards the
            bloom, in the body frame.
        stem_radius: Radius of the stem at the cut point [m].
        radius: Radius of the bloom (a cluster's bounding radius) [m].
        fruit_centres: Centres of the single fruit in the body frame (litchi; empty for roses) [m].
        part: The plant body its stem grows from (`GeomSpec.part`), which the unit is welded to.
    """

    id: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    geoms: tuple[GeomSpec, ...]
    cut_point: tuple[float, float, float]
    stem_axis: tuple[float, float, float]
    stem_radius: float
    radius: float
    fruit_centres: tuple[tuple[float, float, float], ...] = ()
    part: int = 0


@dataclass(frozen=True)
class PlantSpec:
    """A whole plant: stems and soft leaves (world frame) plus its harvestable units.

    Attributes:
        canes: The root point (world frame) of each cane, in part order (part k is canes[k-1]):
            a cane with its laterals, leaves and bloom stems is one body that bends about its
            root on a spring (`PlantConfig.cane_stiffness_nm_per_rad`); everything of part 0
            is fixed. Empty: the whole plant is one fixed body.
    """

    crop: str
    base: tuple[float, float, float]
    geoms: tuple[GeomSpec, ...]
    blooms: tuple[BloomSpec, ...]
    notes: dict[str, float] = field(default_factory=dict)
    canes: tuple[tuple[float, float, float], ...] = ()


def as_tuple(v: np.ndarray | list[float], n: int | None = None) -> tuple[float, ...]:
    """A float tuple (MJCF attribute values must be plain numbers, not numpy scalars)."""
    out = tuple(float(x) for x in np.asarray(v, dtype=float).ravel())
    if n is not None and len(out) != n:
        raise ValueError(f"expected {n} values, got {len(out)}")
    return out


def vec3(v: np.ndarray | list[float] | tuple[float, ...]) -> tuple[float, float, float]:
    """A plain (x, y, z) tuple."""
    x, y, z = as_tuple(np.asarray(v), 3)
    return (x, y, z)


def rgba4(v: np.ndarray | list[float] | tuple[float, ...]) -> tuple[float, float, float, float]:
    """A plain (r, g, b, a) tuple."""
    r, g, b, a = as_tuple(np.asarray(v), 4)
    return (r, g, b, a)
