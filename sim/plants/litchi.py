"""A procedural litchi tree (the part of the canopy in the arm's reach).

A trunk splits into scaffold branches; fruit clusters hang from fruit-bearing twigs below them,
several red fruit per cluster packed so that they partly hide each other; pinnate leaves with
long leaflets crowd the branch ends. The harvestable unit is the cluster: its body holds the
fruit, their pedicels and the twig up to just above the cut point; the twig above it belongs to
the tree (the litchi is picked by cutting the fruit-bearing twig, litchi paper).
"""

from __future__ import annotations

import itertools

import numpy as np

from sim.plants.geometry import (
    bent_polyline,
    capsule,
    closest_point_on_polyline,
    hsv_rgba,
    leaf,
    unit,
)
from sim.plants.placement import sample_unit_centres
from sim.plants.spec import BloomSpec, GeomSpec, PlantSpec, vec3
from sim.scenario import PlantConfig

LEAFLETS_PER_LEAF = 4
CUT_ABOVE_CLUSTER_M = 0.04  # cut point above the top of the cluster's rachis [m]
STUB_ABOVE_CUT_M = 0.02  # the cluster's twig runs this far above the cut point [m]


def _pack_fruit(
    rng: np.random.Generator, count: int, r_range: tuple[float, float]
) -> list[tuple[np.ndarray, float]]:
    """Fruit centres and radii packed into a loose bunch (neighbours touch, overlap in view)."""
    fruit: list[tuple[np.ndarray, float]] = [(np.zeros(3), float(rng.uniform(*r_range)))]
    tries = 0
    while len(fruit) < count and tries < 500:
        tries += 1
        r = float(rng.uniform(*r_range))
        anchor, ra = fruit[int(rng.integers(len(fruit)))]
        d = unit(rng.normal(0.0, 1.0, 3) * np.array([1.0, 1.0, 0.6]) + np.array([0.0, 0.0, -0.35]))
        c = anchor + d * (ra + r) * rng.uniform(0.98, 1.08)
        if all(np.linalg.norm(c - o) >= 0.95 * (r + ro) for o, ro in fruit):
            fruit.append((c, r))
    return fruit


def _cluster(
    rng: np.random.Generator, index: int, centre: np.ndarray, cfg: PlantConfig
) -> BloomSpec:
    count = int(rng.integers(cfg.fruits_per_cluster[0], cfg.fruits_per_cluster[1] + 1))
    fruit = _pack_fruit(rng, count, cfg.bloom_radius_m)
    mean = np.mean([c for c, _ in fruit], axis=0)
    fruit = [(c - mean, r) for c, r in fruit]
    top = max(c[2] + r for c, r in fruit) + 0.012
    stem_green = hsv_rgba(rng.uniform(70.0, 90.0), 0.55, 0.35)
    twig_r = rng.uniform(0.0018, 0.003)
    geoms: list[GeomSpec] = []
    base_hue = rng.uniform(-8.0, 6.0)
    for c, r in fruit:
        rgba = hsv_rgba(
            base_hue + rng.normal(0.0, 3.0), rng.uniform(0.68, 0.86), rng.uniform(0.55, 0.8)
        )
        geoms.append(GeomSpec(type="sphere", role="fruit", rgba=rgba, size=(r,), pos=vec3(c)))
        hub = np.array([0.0, 0.0, top])
        start = c + r * 0.9 * unit(hub - c)
        geoms.append(capsule(start, hub, 0.0012, "pedicel", stem_green))
    cut_z = top + CUT_ABOVE_CLUSTER_M
    geoms.append(
        capsule(
            np.array([0.0, 0.0, top - 0.004]),
            np.array([0.0, 0.0, cut_z + STUB_ABOVE_CUT_M]),
            twig_r,
            "peduncle",
            stem_green,
        )
    )
    radius = max(np.linalg.norm(c) + r for c, r in fruit)
    return BloomSpec(
        id=f"bloom_{index:02d}",
        pos=vec3(centre),
        quat=(1.0, 0.0, 0.0, 0.0),
        geoms=tuple(geoms),
        cut_point=(0.0, 0.0, float(cut_z)),
        stem_axis=(0.0, 0.0, -1.0),
        stem_radius=float(twig_r),
        radius=float(radius),
        fruit_centres=tuple(vec3(c) for c, _ in fruit),
    )


def _compound_leaf(
    rng: np.random.Generator, attach: np.ndarray, direction: np.ndarray
) -> list[GeomSpec]:
    """A litchi leaf: a rachis with two pairs of long, glossy leaflets."""
    rgba = hsv_rgba(rng.uniform(95.0, 135.0), rng.uniform(0.55, 0.85), rng.uniform(0.18, 0.38))
    d = unit(direction)
    length = rng.uniform(0.08, 0.13)
    geoms = [capsule(attach, attach + length * d, 0.0013, "leaf", rgba)]
    normal = unit(np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.5, 3))
    cross = np.cross(normal, d)
    side = unit(cross) if np.linalg.norm(cross) > 1e-6 else np.array([0.0, 1.0, 0.0])
    for frac in (0.45, 0.9):
        for sgn in (-1.0, 1.0):
            along = unit(0.8 * d + sgn * side)
            hl = rng.uniform(0.032, 0.05)
            centre = attach + frac * length * d + along * hl * 0.92
            geoms.append(leaf(centre, along, normal, hl, hl * rng.uniform(0.26, 0.34), rgba))
    return geoms


def build_litchi(cfg: PlantConfig, rng: np.random.Generator) -> PlantSpec:
    """A litchi tree in front of the arm (world frame, the arm base at the origin)."""
    base = np.array([cfg.distance_m, cfg.lateral_m, 0.0])
    bark = hsv_rgba(rng.uniform(22.0, 32.0), 0.45, 0.3)
    twig_rgba = hsv_rgba(rng.uniform(40.0, 70.0), 0.45, 0.32)
    geoms: list[GeomSpec] = []
    trunk_top = base + np.array([0.0, 0.0, rng.uniform(0.3, 0.42)])
    geoms.append(capsule(base + np.array([0.0, 0.0, -0.02]), trunk_top, 0.03, "stem", bark))

    top = cfg.bloom_height_m[1] + 0.25
    branches = []
    n_scaffolds = int(rng.integers(4, 6))
    for _ in range(n_scaffolds):
        # Scaffolds lean back and to the sides; fruiting shoots carry the crop to the front face.
        az = np.deg2rad(rng.uniform(-120.0, 120.0))
        outward = np.array([np.cos(az), np.sin(az), 0.0])
        direction = unit(np.array([0.0, 0.0, 1.0]) + rng.uniform(0.3, 0.7) * outward)
        length = (top - trunk_top[2]) * rng.uniform(1.0, 1.2)
        pts = bent_polyline(rng, trunk_top, direction, length, 6, -0.2 * outward, 0.05)
        branches.append(pts)
        for k, (a, b) in enumerate(itertools.pairwise(pts)):
            geoms.append(capsule(a, b, 0.018 - 0.0022 * k, "stem", bark))

    centres = sample_unit_centres(
        rng, base, cfg.blooms, cfg.bloom_height_m, cfg.canopy_radius_m, cfg.min_spacing_m
    )
    clusters: list[BloomSpec] = []
    shoots: list[tuple[np.ndarray, np.ndarray]] = []
    tips: list[np.ndarray] = []
    for i, centre in enumerate(centres):
        cluster = _cluster(rng, i, centre, cfg)
        clusters.append(cluster)
        cut = centre + np.array(cluster.cut_point)
        p1 = cut + np.array([0.0, 0.0, STUB_ABOVE_CUT_M])
        tip = (
            p1
            + np.array([0.0, 0.0, rng.uniform(0.06, 0.1)])
            + rng.normal(0.0, 0.012, 3) * [1, 1, 0]
        )
        candidates = [
            closest_point_on_polyline(b[b[:, 2] > tip[2] - 0.05], tip)
            for b in branches
            if (b[:, 2] > tip[2] - 0.05).sum() >= 2
        ]
        join = min(candidates, key=lambda t: t[1])[0] if candidates else trunk_top
        # A fruiting shoot arcs out and over from the scaffold; the twig drops to the cluster.
        mid = 0.5 * (join + tip) + np.array([0.0, 0.0, 0.04 + 0.1 * np.linalg.norm(join - tip)])
        geoms.append(capsule(p1, tip, cluster.stem_radius, "stem", twig_rgba))
        geoms.append(capsule(tip, mid, cluster.stem_radius * 1.5, "stem", twig_rgba))
        geoms.append(capsule(mid, join, cluster.stem_radius * 2.2, "stem", twig_rgba))
        shoots += [(tip, mid), (mid, join)]
        tips.append(tip)

    # Leaves crowd the shoot tips above each cluster; the rest spread over the upper canopy.
    n_leaves = int(np.ceil(cfg.leaves / LEAFLETS_PER_LEAF))
    placed = 0
    for tip, cluster in zip(tips, clusters, strict=True):
        for _ in range(3):
            if placed >= n_leaves:
                break
            out = (np.array(cluster.pos) - base) * np.array([1.0, 1.0, 0.0])
            d = unit(unit(out) + rng.normal(0.0, 0.9, 3) * np.array([1, 1, 0.5]))
            geoms.extend(_compound_leaf(rng, tip + rng.normal(0.0, 0.01, 3), d))
            placed += 1
    segments = [(a, b) for br in branches for a, b in itertools.pairwise(br)] + shoots
    lengths = np.array([np.linalg.norm(b - a) for a, b in segments])
    weights = lengths * np.array([1.0 + 2.0 * (a[2] - base[2]) for a, _ in segments])
    while placed < n_leaves:
        a, b = segments[int(rng.choice(len(segments), p=weights / weights.sum()))]
        attach = a + rng.uniform(0.0, 1.0) * (b - a)
        out = (attach - base) * np.array([1.0, 1.0, 0.0])
        out = unit(out) if np.linalg.norm(out) > 1e-3 else unit(rng.normal(0, 1, 3) * [1, 1, 0])
        d = unit(out + np.array([0.0, 0.0, rng.uniform(-0.6, 0.4)]) + rng.normal(0.0, 0.6, 3))
        geoms.extend(_compound_leaf(rng, attach, d))
        placed += 1

    return PlantSpec(crop="litchi", base=vec3(base), geoms=tuple(geoms), blooms=tuple(clusters))
