"""Synthetic test scenes: shaded, textured spheres (blooms / fruit) among leaf discs.

A small ray-casting renderer in numpy, independent of MuJoCo, so that the vision pipeline can be
tested and benchmarked hermetically on controllable ground truth: every pixel's object id is
known, so is each bloom's visible fraction in every camera. Surfaces carry a texture fixed on the
object (not on the image), so views agree as real views do. Pure functions of their parameters
and a numpy Generator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision.camera import Camera, FloatArray, Rig, look_at
from vision.errors import VisionError

LEAF_ID = -2
BACKGROUND_ID = -1


@dataclass(frozen=True)
class Sphere:
    """A bloom or fruit: sphere centre (3,) [m], radius [m], base colour BGR (0..1)."""

    centre: FloatArray
    radius: float
    bgr: FloatArray
    pattern: float  # texture phase, so that neighbouring blooms differ


@dataclass(frozen=True)
class Leaf:
    """An elliptic leaf disc: centre (3,) [m], semi-axes as vectors (3,) [m], colour BGR (0..1)."""

    centre: FloatArray
    axis_u: FloatArray
    axis_v: FloatArray
    bgr: FloatArray


@dataclass(frozen=True)
class Scene:
    """Blooms, leaves and lighting of one synthetic scene.

    Attributes:
        crop: "rose" or "litchi" (sets the textures).
        blooms: The harvestable spheres.
        leaves: Occluding leaf discs (and twigs).
        light_dir: (3,) unit vector towards the light (world).
        light: Directional light intensity (daylight ~1, low light ~0.35).
        ambient: Ambient intensity.
        background_bgr: (3,) background base colour (0..1).
    """

    crop: str
    blooms: tuple[Sphere, ...]
    leaves: tuple[Leaf, ...]
    light_dir: FloatArray
    light: float
    ambient: float
    background_bgr: FloatArray


@dataclass(frozen=True)
class Rendering:
    """One rendered view: BGR uint8 image, object ids (H, W) int32, visible fraction per bloom."""

    image: npt.NDArray[np.uint8]
    ids: npt.NDArray[np.int32]
    visible_fraction: FloatArray


def hsv_to_bgr(h_deg: float, s: float, v: float) -> FloatArray:
    px = np.array([[[int(h_deg / 2) % 180, int(s * 255), int(v * 255)]]], dtype=np.uint8)
    return np.asarray(cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0] / 255.0, dtype=np.float64)


def make_scene(
    rng: np.random.Generator,
    crop: str = "rose",
    n_blooms: int = 12,
    n_leaves: int = 40,
    centre: Sequence[float] = (0.0, 1.0, 0.0),
    extent: Sequence[float] = (0.5, 0.2, 0.36),
    lighting: str = "day",
    min_separation: float = 0.9,
) -> Scene:
    """A random scene of blooms (or fruit) and leaves in a box.

    Args:
        rng: Random generator (the scene is a pure function of it and the arguments).
        crop: "rose" (pink-to-red blooms, r 25..40 mm) or "litchi" (red fruit, r 14..20 mm).
        n_blooms: Number of blooms / fruit.
        n_leaves: Number of leaves.
        centre: Box centre (x, y, z) [m]; the default rig looks along +y from the origin.
        extent: Box size (x, y, z) [m] (y is depth).
        lighting: "day" or "low".
        min_separation: Minimum centre distance between blooms as a multiple of the radius sum.
    """
    if crop not in ("rose", "litchi"):
        raise VisionError(f"unknown crop {crop!r} (choose from: rose, litchi)")
    if lighting not in ("day", "low"):
        raise VisionError(f"unknown lighting {lighting!r} (choose from: day, low)")
    c = np.asarray(centre, dtype=np.float64)
    ext = np.asarray(extent, dtype=np.float64)
    blooms: list[Sphere] = []
    tries = 0
    while len(blooms) < n_blooms and tries < 200 * n_blooms:
        tries += 1
        if crop == "rose":
            r = float(rng.uniform(0.025, 0.04))
            hue = float(rng.choice([rng.uniform(300, 345), rng.uniform(345, 365)])) % 360
            col = hsv_to_bgr(hue, float(rng.uniform(0.45, 0.85)), float(rng.uniform(0.75, 0.95)))
        else:
            r = float(rng.uniform(0.014, 0.02))
            hue = float(rng.uniform(350, 368)) % 360
            col = hsv_to_bgr(hue, float(rng.uniform(0.7, 0.9)), float(rng.uniform(0.65, 0.9)))
        p = c + (rng.random(3) - 0.5) * ext
        if all(np.linalg.norm(p - b.centre) >= min_separation * (r + b.radius) for b in blooms):
            blooms.append(Sphere(p, r, col, float(rng.uniform(0, 2 * np.pi))))
    leaves: list[Leaf] = []
    for _ in range(n_leaves):
        twig = rng.random() < 0.15
        a = float(rng.uniform(0.1, 0.2) if twig else rng.uniform(0.03, 0.07))
        b = float(rng.uniform(0.003, 0.006) if twig else a * rng.uniform(0.35, 0.6))
        # leaves mostly among and in front of the blooms
        p = c + (rng.random(3) - 0.5) * ext * [1.2, 1.6, 1.2] - [0, 0.05, 0]
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        w = rng.normal(size=3)
        w -= u * (w @ u)
        w /= np.linalg.norm(w)
        if twig:
            col = hsv_to_bgr(float(rng.uniform(20, 40)), 0.5, float(rng.uniform(0.3, 0.5)))
        else:
            col = hsv_to_bgr(
                float(rng.uniform(70, 140)),
                float(rng.uniform(0.4, 0.8)),
                float(rng.uniform(0.35, 0.7)),
            )
        leaves.append(Leaf(p, u * a, w * b, col))
    ld = np.array([rng.uniform(-0.5, 0.5), -1.0, rng.uniform(0.3, 1.0)])
    day = lighting == "day"
    return Scene(
        crop=crop,
        blooms=tuple(blooms),
        leaves=tuple(leaves),
        light_dir=ld / np.linalg.norm(ld),
        light=float(rng.uniform(0.75, 1.0) if day else rng.uniform(0.22, 0.35)),
        ambient=float(rng.uniform(0.3, 0.4) if day else rng.uniform(0.1, 0.15)),
        background_bgr=hsv_to_bgr(float(rng.uniform(20, 60)), 0.35, float(rng.uniform(0.25, 0.4))),
    )


def _rays(cam: Camera) -> FloatArray:
    """Unit ray directions (H, W, 3) in the world for every pixel centre."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    _, d = cam.back_project(uv)
    return d.reshape(cam.height, cam.width, 3)


def _bbox(cam: Camera, centre: FloatArray, radius: float) -> tuple[int, int, int, int] | None:
    z = float(cam.depth(centre[None])[0])
    if z <= radius + 1e-3:
        return None
    uv = cam.project(centre[None])[0]
    rp = cam.K[0, 0] * radius / np.sqrt(max(z * z - radius * radius, 1e-12)) * 1.15 + 2
    x0, x1 = int(max(0, np.floor(uv[0] - rp))), int(min(cam.width, np.ceil(uv[0] + rp) + 1))
    y0, y1 = int(max(0, np.floor(uv[1] - rp))), int(min(cam.height, np.ceil(uv[1] + rp) + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def _texture(crop: str, n: FloatArray, phase: float) -> FloatArray:
    """Surface texture factor on unit normals (..., 3): petals (rose) or bumps (litchi)."""
    if crop == "rose":
        ang = np.arctan2(n[..., 0], n[..., 2])
        ring = np.arccos(np.clip(n[..., 1] * 0.0 + n[..., 2] * 0.0 - n[..., 1], -1, 1))
        return np.asarray(1.0 - 0.12 * (0.5 + 0.5 * np.sin(5 * ang + 6 * ring + phase)))
    bumps = np.sin(35 * n[..., 0] + phase) * np.sin(35 * n[..., 1]) * np.sin(35 * n[..., 2])
    return np.asarray(1.0 - 0.12 * (0.5 + 0.5 * bumps))


def render(
    scene: Scene, cam: Camera, rng: np.random.Generator, noise_sigma: float = 2.0
) -> Rendering:
    """Ray-cast one view of the scene with sensor noise.

    Args:
        scene: The scene.
        cam: The camera (its distortion is honoured through back-projection).
        rng: Generator for the sensor noise and the background.
        noise_sigma: Gaussian sensor noise [grey levels].
    """
    H, W = cam.height, cam.width
    d = _rays(cam)
    o = cam.centre
    depth = np.full((H, W), np.inf)
    ids = np.full((H, W), BACKGROUND_ID, np.int32)
    colour = np.zeros((H, W, 3))
    L = scene.light_dir
    full_area = np.zeros(len(scene.blooms))
    for i, s in enumerate(scene.blooms):
        z = float(cam.depth(s.centre[None])[0])
        if z > s.radius:
            rp = cam.K[0, 0] * s.radius / np.sqrt(z * z - s.radius**2)
            full_area[i] = np.pi * rp * rp
        bb = _bbox(cam, s.centre, s.radius)
        if bb is None:
            continue
        x0, y0, x1, y1 = bb
        dd = d[y0:y1, x0:x1]
        oc = o - s.centre
        b = dd @ oc
        disc = b * b - (oc @ oc - s.radius**2)
        hit = disc > 0
        t = -b - np.sqrt(np.where(hit, disc, 0.0))
        hit &= t > 0
        sub_depth = depth[y0:y1, x0:x1]
        win = hit & (t < sub_depth)
        if not win.any():
            continue
        P = o + t[..., None] * dd
        n = (P - s.centre) / s.radius
        shade = scene.ambient + scene.light * np.clip(n @ L, 0, None)
        # rim darkening of petals / skin
        rim = 0.75 + 0.25 * np.clip(-(n * dd).sum(-1), 0, 1)
        col = s.bgr * (shade * rim * _texture(scene.crop, n, s.pattern))[..., None]
        sub_depth[win] = t[win]
        ids[y0:y1, x0:x1][win] = i
        colour[y0:y1, x0:x1][win] = col[win]
    for lf in scene.leaves:
        a = float(np.linalg.norm(lf.axis_u))
        bb = _bbox(cam, lf.centre, a)
        if bb is None:
            continue
        x0, y0, x1, y1 = bb
        dd = d[y0:y1, x0:x1]
        au, av = lf.axis_u, lf.axis_v
        nrm = np.cross(au, av)
        nrm /= np.linalg.norm(nrm)
        denom = dd @ nrm
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((lf.centre - o) @ nrm) / denom
        P = o + t[..., None] * dd - lf.centre
        x = (P @ au) / (au @ au)
        y = (P @ av) / (av @ av)
        # a pointed leaf: ellipse narrowed towards the tip
        inside = (x * x + (y / (1.0 - 0.35 * x)) ** 2 <= 1.0) & (t > 0)
        sub_depth = depth[y0:y1, x0:x1]
        win = inside & (t < sub_depth)
        if not win.any():
            continue
        shade = scene.ambient + scene.light * np.abs(nrm @ L) * 0.9
        vein = 1.0 - 0.25 * (np.abs(y) < 0.06)
        col = lf.bgr * (shade * vein)[..., None]
        sub_depth[win] = t[win]
        ids[y0:y1, x0:x1][win] = LEAF_ID
        colour[y0:y1, x0:x1][win] = col[win]
    bg_lo = rng.random((6, 8))
    bg = cv2.resize(bg_lo, (W, H), interpolation=cv2.INTER_CUBIC)
    bg_shade = (scene.ambient + 0.5 * scene.light) * (0.7 + 0.5 * bg)
    back = ids == BACKGROUND_ID
    colour[back] = (scene.background_bgr * bg_shade[..., None])[back]
    img = colour * 255.0 + rng.normal(0.0, noise_sigma, size=colour.shape)
    visible = np.zeros(len(scene.blooms))
    if len(scene.blooms):
        counts = np.bincount(ids[ids >= 0].ravel(), minlength=len(scene.blooms))
        visible = np.where(full_area > 0, counts / np.maximum(full_area, 1e-9), 0.0)
    return Rendering(np.clip(img, 0, 255).astype(np.uint8), ids, np.minimum(visible, 1.0))


def line_rig(
    n_cameras: int = 2,
    baseline: float = 0.1,
    f: float = 800.0,
    width: int = 640,
    height: int = 480,
    look_at_point: Sequence[float] = (0.0, 1.0, 0.0),
    rows: int = 1,
) -> Rig:
    """Cameras on a horizontal line (or a grid of `rows` rows), `baseline` [m] apart.

    Cameras are centred on the world origin, in the x-z plane, looking along +y with optical axes
    parallel (rows of a grid are `baseline` apart in z). Names: cam0, cam1, ...
    """
    cols = int(np.ceil(n_cameras / rows))
    cams = []
    target_dir = np.asarray(look_at_point, dtype=np.float64)
    for k in range(n_cameras):
        r, cidx = divmod(k, cols)
        x = (cidx - (cols - 1) / 2) * baseline
        zc = ((rows - 1) / 2 - r) * baseline
        centre = np.array([x, 0.0, zc])
        cams.append(
            look_at(f"cam{k}", centre, centre + target_dir, width=width, height=height, f=f)
        )
    return Rig(tuple(cams))


def render_rig(
    scene: Scene, rig: Rig, rng: np.random.Generator, noise_sigma: float = 2.0
) -> list[Rendering]:
    """Render the scene in every camera of the rig."""
    return [render(scene, cam, rng, noise_sigma) for cam in rig.cameras]
