"""A procedural Damask rose shrub (Rosa damascena).

Arching canes rise from one crown; each bloom sits on a peduncle, with a green receptacle and
sepals where the stem joins the flower (where pickers cut, rose paper: "picked from where the stem
connects to sepal"), and pinnate leaves (five leaflets) grow along the canes and right below the
blooms, so that leaves really hide parts of blooms from the cameras.

Each bloom is its own body; the part of the peduncle above the cut point belongs to the bloom,
the rest of the stem to the plant. Everything is a pure function of (PlantConfig, Generator).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy.spatial.transform import Rotation

from sim.plants.geometry import (
    bent_polyline,
    capsule,
    closest_point_on_polyline,
    hsv_rgba,
    leaf,
    quat_wxyz,
    rotation_z_to,
    silhouette_centre,
    unit,
)
from sim.plants.placement import sample_unit_centres
from sim.plants.spec import BloomSpec, GeomSpec, PlantSpec, vec3
from sim.scenario import PlantConfig

LEAFLETS_PER_LEAF = 5
# Distance from the bottom of the receptacle down to the cut point along the peduncle [m].
CUT_BELOW_RECEPTACLE_M = 0.03
# The bloom's own stub runs this far below the cut point, the plant's stem starts below it, so
# that jaws closing on the cut point hold only the bloom's stub [m].
STUB_BELOW_CUT_M = 0.02


def _flower_geoms(rng: np.random.Generator, r: float) -> list[GeomSpec]:
    """Petals and centre of one bloom in its own frame (z = bloom axis), not yet centred."""
    hue = rng.uniform(322.0, 352.0)  # pink .. magenta-red
    sat = rng.uniform(0.45, 0.85)
    val = rng.uniform(0.72, 0.95)
    geoms = [
        GeomSpec(
            type="ellipsoid",
            role="flower",
            rgba=hsv_rgba(hue + 4.0, min(1.0, sat + 0.1), val * 0.8),
            size=(0.5 * r, 0.5 * r, 0.42 * r),
            pos=(0.0, 0.0, 0.0),
        )
    ]
    rings = (
        # (count, radial position, z, tangential, radial thickness, axial, outward tilt [rad],
        #  reflexed twin ring)
        (5, 0.5 * r, 0.0, 0.42 * r, 0.15 * r, 0.42 * r, 0.2, False),
        (7, 0.72 * r, 0.1 * r, 0.48 * r, 0.13 * r, 0.34 * r, 0.8, True),
    )
    for k, (n, rad, z, a_t, a_r, a_z, tilt, reflexed) in enumerate(rings):
        phase = rng.uniform(0.0, 2.0 * np.pi)
        for i in range(n):
            az = phase + 2.0 * np.pi * i / n + rng.normal(0.0, 0.08)
            # Petal frame: x tangential, y radial (thin), z axial; tilted outward about x.
            rot = Rotation.from_euler("z", az + np.pi / 2) * Rotation.from_euler(
                "x", -(tilt + rng.normal(0.0, 0.08))
            )
            shade = val * rng.uniform(0.92, 1.04) * (1.0 if k else 0.94)
            centre = np.array([rad * np.cos(az), rad * np.sin(az), z])
            # An open double rose: outer petals splay up and, below them, reflex down. The
            # reflexed twin is the petal mirrored through the bloom centre (same orientation),
            # which keeps the head's silhouette centred on the bloom from any side view.
            for c in (centre, -centre) if reflexed else (centre,):
                geoms.append(
                    GeomSpec(
                        type="ellipsoid",
                        role="flower",
                        rgba=hsv_rgba(
                            hue + rng.normal(0.0, 2.0), sat * rng.uniform(0.9, 1.05), shade
                        ),
                        size=(a_t, a_r, a_z),
                        pos=vec3(c),
                        quat=quat_wxyz(rot),
                    )
                )
    return geoms


def _bloom(rng: np.random.Generator, index: int, centre: np.ndarray, r: float) -> BloomSpec:
    flower = _flower_geoms(rng, r)
    # The bloom's centre is where cameras see the middle of its head.
    shift = silhouette_centre(flower, 1.3 * r)
    flower = [
        GeomSpec(g.type, g.role, g.rgba, g.size, vec3(np.array(g.pos) - shift), g.quat)
        for g in flower
    ]
    z0 = -shift[2]  # the flower's own z = 0 in the centred frame
    green = hsv_rgba(rng.uniform(88.0, 110.0), rng.uniform(0.55, 0.75), rng.uniform(0.32, 0.45))
    receptacle_z = z0 - 0.5 * r
    geoms: list[GeomSpec] = list(flower)
    geoms.append(
        GeomSpec(
            type="ellipsoid",
            role="sepal",
            rgba=green,
            size=(0.2 * r, 0.2 * r, 0.28 * r),
            pos=(0.0, 0.0, receptacle_z),
        )
    )
    for i in range(5):  # sepals: narrow green leaves folding down from the receptacle
        az = 2.0 * np.pi * i / 5 + rng.uniform(0.0, 0.5)
        rot = Rotation.from_euler("z", az) * Rotation.from_euler("y", np.deg2rad(115.0))
        geoms.append(
            GeomSpec(
                type="ellipsoid",
                role="sepal",
                rgba=green,
                size=(0.32 * r, 0.08 * r, 0.02 * r),
                pos=(0.2 * r * np.cos(az), 0.2 * r * np.sin(az), receptacle_z - 0.05 * r),
                quat=quat_wxyz(rot),
            )
        )
    stem_r = rng.uniform(0.0018, 0.0032)  # stems 3.6..6.4 mm thick
    cut_z = receptacle_z - 0.28 * r - CUT_BELOW_RECEPTACLE_M
    geoms.append(
        capsule(
            np.array([0.0, 0.0, receptacle_z - 0.2 * r]),
            np.array([0.0, 0.0, cut_z - STUB_BELOW_CUT_M]),
            stem_r,
            "peduncle",
            green,
        )
    )
    # Blooms face up and a little outward (towards the arm and the light).
    tilt_dir = unit(np.array([-1.0, 0.0, 0.0]) + rng.normal(0.0, 0.6, 3) * np.array([1, 1, 0]))
    axis = unit(np.array([0.0, 0.0, 1.0]) + np.tan(rng.uniform(0.0, np.deg2rad(28.0))) * tilt_dir)
    rot = rotation_z_to(axis) * Rotation.from_euler("z", rng.uniform(0.0, 2.0 * np.pi))
    return BloomSpec(
        id=f"bloom_{index:02d}",
        pos=vec3(centre),
        quat=quat_wxyz(rot),
        geoms=tuple(geoms),
        cut_point=(0.0, 0.0, float(cut_z)),
        stem_axis=(0.0, 0.0, 1.0),
        stem_radius=float(stem_r),
        radius=float(r),
    )


def _compound_leaf(
    rng: np.random.Generator, attach: np.ndarray, direction: np.ndarray, scale: float
) -> list[GeomSpec]:
    """A pinnate rose leaf: a rachis with two leaflet pairs and a terminal leaflet."""
    hue = rng.uniform(90.0, 125.0)
    rgba = hsv_rgba(hue, rng.uniform(0.5, 0.8), rng.uniform(0.22, 0.42))
    d = unit(direction)
    length = scale * rng.uniform(0.07, 0.1)
    tip = attach + length * d
    geoms = [capsule(attach, tip, 0.0012, "leaf", rgba)]
    normal = unit(np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.45, 3))
    side = (
        unit(np.cross(normal, d))
        if np.linalg.norm(np.cross(normal, d)) > 1e-6
        else np.array([0, 1.0, 0])
    )
    for frac in (0.4, 0.72):
        for sgn in (-1.0, 1.0):
            along = unit(0.55 * d + sgn * side)
            hl = scale * rng.uniform(0.016, 0.024)
            centre = attach + frac * length * d + along * hl * 0.9
            geoms.append(leaf(centre, along, normal, hl, hl * rng.uniform(0.55, 0.7), rgba))
    hl = scale * rng.uniform(0.02, 0.028)
    geoms.append(leaf(tip + d * hl * 0.85, d, normal, hl, hl * 0.62, rgba))
    return geoms


def build_rose(cfg: PlantConfig, rng: np.random.Generator) -> PlantSpec:
    """A rose shrub in front of the arm (world frame, the arm base at the origin)."""
    base = np.array([cfg.distance_m, cfg.lateral_m, 0.0])
    cane_rgba = hsv_rgba(rng.uniform(75.0, 95.0), 0.5, 0.3)
    stem_rgba = hsv_rgba(rng.uniform(88.0, 105.0), 0.6, 0.36)
    geoms: list[GeomSpec] = []

    top = cfg.bloom_height_m[1]
    canes: list[np.ndarray] = []
    cane_part: list[int] = []  # of each polyline in `canes`: its cane's part (1-based)
    roots: list[tuple[float, float, float]] = []
    n_canes = int(rng.integers(5, 9))
    for i in range(n_canes):
        part = i + 1
        az = 2.0 * np.pi * (i + rng.uniform(-0.3, 0.3)) / n_canes
        outward = np.array([np.cos(az), np.sin(az), 0.0])
        start = base + 0.03 * outward + np.array([0.0, 0.0, -0.02])
        length = top * rng.uniform(0.8, 1.05)
        # Canes leave the crown steeply and arch outward (a vase-shaped shrub, not a hedge of
        # poles); the laterals below carry most blooms.
        spread = cfg.canopy_radius_m * rng.uniform(0.35, 0.8)
        direction = unit(np.array([0.0, 0.0, 1.0]) + 0.35 * spread / length * outward)
        bend = 1.4 * spread / length * outward - np.array([0.0, 0.0, 0.25])
        pts = bent_polyline(rng, start, direction, length, 8, bend, 0.03)
        canes.append(pts)
        cane_part.append(part)
        roots.append(vec3(pts[0]))
        n_seg = len(pts) - 1
        for k, (a, b) in enumerate(itertools.pairwise(pts)):
            geoms.append(_on(capsule(a, b, 0.0062 - 0.0028 * k / n_seg, "stem", cane_rgba), part))
        # Laterals: side shoots from the upper half of the cane, outward and up.
        for _ in range(int(rng.integers(1, 4))):
            j = int(rng.integers(n_seg // 2, n_seg - 1))
            root = pts[j] + rng.uniform(0.0, 1.0) * (pts[j + 1] - pts[j])
            side = unit(outward + rng.normal(0.0, 0.7, 3) * np.array([1.0, 1.0, 0.0]))
            lat = bent_polyline(
                rng,
                root,
                unit(side + np.array([0.0, 0.0, 0.8])),
                rng.uniform(0.1, 0.22),
                3,
                np.array([0.0, 0.0, 0.3]),
                0.05,
            )
            canes.append(lat)
            cane_part.append(part)
            for a, b in itertools.pairwise(lat):
                geoms.append(_on(capsule(a, b, 0.0032, "stem", cane_rgba), part))

    centres = sample_unit_centres(
        rng, base, cfg.blooms, cfg.bloom_height_m, cfg.canopy_radius_m, cfg.min_spacing_m
    )
    blooms: list[BloomSpec] = []
    stems: list[tuple[np.ndarray, np.ndarray]] = []
    for i, centre in enumerate(centres):
        bloom = _bloom(rng, i, centre, rng.uniform(*cfg.bloom_radius_m))
        rot = Rotation.from_quat([*bloom.quat[1:], bloom.quat[0]])
        axis = rot.apply([0.0, 0.0, 1.0])
        cut = centre + rot.apply(bloom.cut_point)
        # The plant's stem begins where the bloom's stub ends, then bends down to a cane.
        p1 = cut - STUB_BELOW_CUT_M * axis
        p2 = p1 - rng.uniform(0.05, 0.09) * unit(axis + np.array([0.0, 0.0, 0.6]))
        join, _, part = min(
            (
                (*closest_point_on_polyline(c[c[:, 2] < p2[2] - 0.04], p2), cane_part[j])
                for j, c in enumerate(canes)
                if (c[:, 2] < p2[2] - 0.04).sum() >= 2
            ),
            key=lambda t: t[1],
            default=(base + np.array([0.0, 0.0, 0.05]), 0.0, 0),
        )
        blooms.append(dataclasses.replace(bloom, part=part))
        geoms.append(_on(capsule(p1, p2, bloom.stem_radius, "stem", stem_rgba), part))
        geoms.append(_on(capsule(p2, join, bloom.stem_radius * 1.3, "stem", stem_rgba), part))
        stems.append((p2, join))

    # Leaves: one or two right below each bloom, the rest spread along canes and peduncles.
    n_leaves = int(np.ceil(cfg.leaves / LEAFLETS_PER_LEAF))
    placed = 0
    for (p2, join), bloom in zip(stems, blooms, strict=True):
        for frac in (0.15, 0.6):
            if placed >= n_leaves:
                break
            out = unit(np.array(bloom.pos) - base) * np.array([1.0, 1.0, 0.0])
            d = unit(out + rng.normal(0.0, 0.8, 3) * np.array([1, 1, 0.3]))
            leaf_geoms = _compound_leaf(rng, p2 + frac * (join - p2), d, 1.0)
            geoms.extend(_on(g, bloom.part) for g in leaf_geoms)
            placed += 1
    segments = [(a, b) for c in canes for a, b in itertools.pairwise(c)] + stems
    # the body each segment belongs to: its cane's, or for a stem its bloom's
    seg_part = [p for c, p in zip(canes, cane_part, strict=True) for _ in range(len(c) - 1)]
    seg_part += [b.part for b in blooms]
    lengths = np.array([np.linalg.norm(b - a) for a, b in segments])
    while placed < n_leaves:
        k = int(rng.choice(len(segments), p=lengths / lengths.sum()))
        a, b = segments[k]
        attach = a + rng.uniform(0.0, 1.0) * (b - a)
        out = (attach - base) * np.array([1.0, 1.0, 0.0])
        out = unit(out) if np.linalg.norm(out) > 1e-3 else unit(rng.normal(0, 1, 3) * [1, 1, 0])
        d = unit(out + np.array([0.0, 0.0, rng.uniform(-0.1, 0.6)]) + rng.normal(0.0, 0.5, 3))
        leaf_geoms = _compound_leaf(rng, attach, d, rng.uniform(0.85, 1.2))
        geoms.extend(_on(g, seg_part[k]) for g in leaf_geoms)
        placed += 1

    return PlantSpec(
        crop="rose",
        base=vec3(base),
        geoms=tuple(geoms),
        blooms=tuple(blooms),
        canes=tuple(roots),
    )


def _on(g: GeomSpec, part: int) -> GeomSpec:
    """The geom held by plant body `part` (`GeomSpec.part`)."""
    return dataclasses.replace(g, part=part)
