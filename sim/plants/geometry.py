"""Small geometric and colour helpers shared by the plant generators."""

from __future__ import annotations

import colorsys
import itertools

import numpy as np
from scipy.spatial.transform import Rotation

from sim.plants.spec import GeomRole, GeomSpec, as_tuple, rgba4, vec3


def unit(v: np.ndarray) -> np.ndarray:
    """v / |v|."""
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def quat_wxyz(rot: Rotation) -> tuple[float, float, float, float]:
    """A scipy rotation as an MJCF quaternion (w, x, y, z)."""
    x, y, z, w = rot.as_quat()
    return (float(w), float(x), float(y), float(z))


def frame_from_axes(x_axis: np.ndarray, z_hint: np.ndarray) -> Rotation:
    """The rotation whose x axis is `x_axis` and whose z axis is nearest to `z_hint`."""
    x = unit(x_axis)
    z = np.asarray(z_hint, dtype=float) - np.dot(z_hint, x) * x
    if np.linalg.norm(z) < 1e-9:
        z = np.cross(x, [0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.cross(x, [1.0, 0.0, 0.0])
    z = unit(z)
    y = np.cross(z, x)
    return Rotation.from_matrix(np.column_stack([x, y, z]))


def rotation_z_to(v: np.ndarray) -> Rotation:
    """The shortest rotation taking +z onto direction v."""
    v = unit(v)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, v)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return Rotation.identity() if v[2] > 0 else Rotation.from_rotvec([np.pi, 0.0, 0.0])
    return Rotation.from_rotvec(axis / s * np.arctan2(s, float(np.dot(z, v))))


def hsv_rgba(
    h_deg: float, s: float, v: float, alpha: float = 1.0
) -> tuple[float, float, float, float]:
    """An RGBA tuple from hue [deg], saturation and value in [0, 1]."""
    r, g, b = colorsys.hsv_to_rgb(
        (h_deg % 360.0) / 360.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))
    )
    return (r, g, b, alpha)


def capsule(
    a: np.ndarray, b: np.ndarray, radius: float, role: GeomRole, rgba: tuple[float, ...]
) -> GeomSpec:
    """A capsule from a to b."""
    return GeomSpec(
        type="capsule",
        role=role,
        rgba=rgba4(rgba),
        size=(float(radius),),
        fromto=as_tuple(np.concatenate([a, b]), 6),
    )


def leaf(
    centre: np.ndarray,
    along: np.ndarray,
    normal: np.ndarray,
    half_length: float,
    half_width: float,
    rgba: tuple[float, ...],
    thickness: float = 0.0008,
) -> GeomSpec:
    """A flat ellipsoid leaf(let): long axis `along`, face normal close to `normal`."""
    rot = frame_from_axes(along, normal)
    return GeomSpec(
        type="ellipsoid",
        role="leaf",
        rgba=rgba4(rgba),
        size=(float(half_length), float(half_width), float(thickness)),
        pos=vec3(centre),
        quat=quat_wxyz(rot),
    )


def bent_polyline(
    rng: np.random.Generator,
    start: np.ndarray,
    direction: np.ndarray,
    length: float,
    segments: int,
    bend: np.ndarray,
    wobble: float,
) -> np.ndarray:
    """Points of a stem that starts along `direction` and bends towards `bend`, with noise."""
    points = [np.asarray(start, dtype=float)]
    d = unit(direction)
    step = length / segments
    for _ in range(segments):
        d = unit(d + bend / segments + rng.normal(0.0, wobble, 3))
        points.append(points[-1] + step * d)
    return np.array(points)


def closest_point_on_polyline(points: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, float]:
    """The closest point to p on a polyline and its distance."""
    best, best_d = points[0], np.inf
    for a, b in itertools.pairwise(points):
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
        q = a + t * ab
        dist = float(np.linalg.norm(p - q))
        if dist < best_d:
            best, best_d = q, dist
    return best, best_d


def _ellipsoid_forms(geoms: list[GeomSpec]) -> tuple[np.ndarray, np.ndarray]:
    """Quadric matrices A (x^T A x <= 1 inside, centred) and centres of the ellipsoids."""
    A, centres = [], []
    for g in geoms:
        w, x, y, z = g.quat
        rot = Rotation.from_quat([x, y, z, w]).as_matrix()
        A.append(rot @ np.diag(1.0 / np.asarray(g.size, dtype=float) ** 2) @ rot.T)
        centres.append(g.pos)
    return np.array(A), np.array(centres, dtype=float)


def _silhouette(
    A: np.ndarray, centres: np.ndarray, d: np.ndarray, basis: np.ndarray, uv: np.ndarray
) -> np.ndarray:
    """Which plane points uv (N, 2) see an ellipsoid along the view direction d.

    A line p + t d meets an ellipsoid iff (p - c)^T S (p - c) <= 1 with
    S = A - A d d^T A / (d^T A d): the ellipsoid's shadow on the plane is an ellipse.
    """
    Ad = A @ d  # (G, 3)
    S = A - np.einsum("gi,gj->gij", Ad, Ad) / np.einsum("gi,i->g", Ad, d)[:, None, None]
    M = np.einsum("ia,gij,jb->gab", basis, S, basis)  # (G, 2, 2)
    c = centres @ basis  # (G, 2)
    hit = np.zeros(len(uv), dtype=bool)
    for Mg, cg in zip(M, c, strict=True):
        x = uv - cg
        hit |= (
            Mg[0, 0] * x[:, 0] ** 2 + 2.0 * Mg[0, 1] * x[:, 0] * x[:, 1] + Mg[1, 1] * x[:, 1] ** 2
            <= 1.0
        )
    return hit


def silhouette_centre(geoms: list[GeomSpec], extent: float, grid: int = 64) -> np.ndarray:
    """The point whose projection best matches the centroid of the geoms' silhouette.

    A cup-shaped bloom's silhouette centroid is not its volume centroid (the splayed petals
    weigh more from the side), and vision finds the silhouette. Views are orthographic, from
    directions 40..110 deg off the local z axis (the rig looks at blooms from the side); each
    gives two linear equations, solved in least squares.

    Args:
        geoms: Ellipsoids in a common frame.
        extent: Half-width of the square image plane around the origin [m].
        grid: Rays per side of that square.
    """
    s = np.linspace(-extent, extent, grid)
    uv = np.stack([a.ravel() for a in np.meshgrid(s, s)], axis=1)
    A, centres = _ellipsoid_forms(geoms)
    rows, rhs = [], []
    for polar in np.deg2rad(np.arange(40.0, 111.0, 10.0)):
        for az in np.deg2rad(np.arange(0.0, 360.0, 45.0)):
            d = np.array([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)])
            e1 = unit(np.cross(d, [0.0, 0.0, 1.0]))
            e2 = np.cross(d, e1)
            hit = _silhouette(A, centres, d, np.column_stack([e1, e2]), uv)
            if hit.any():
                rows += [e1, e2]
                rhs += [uv[hit, 0].mean(), uv[hit, 1].mean()]
    return np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
