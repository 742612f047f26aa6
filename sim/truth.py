"""Ground truth of a scene: where each harvestable unit is and how much of it each camera sees.

Ground truth scores; it never acts. Nothing in the perception or control path reads this module.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.render import SceneRenderer
from sim.scene import Scene

# Geoms that make up "the bloom" as a camera should find it (not its green sepals or stem).
TARGET_ROLES = ("flower", "fruit")
_ISOLATE_GROUP = 5
# The wide view that finds the part of a unit beyond the image border: 3x the field of view (in
# tangent) holds a unit up to one image width outside; its silhouette is 3x smaller, so a bloom
# of ~60 px still covers ~300 px there.
_WIDE = 3.0


@dataclass(frozen=True)
class BloomTruth:
    """One harvestable unit (rose bloom, litchi cluster), world frame, metres.

    Attributes:
        id: Identifier, as in truth.json and result.json.
        body: Body name in scene.xml.
        position: Centre of the bloom (cluster) [m].
        cut_point: Where its stem should be cut [m].
        radius: Bloom radius (cluster bounding radius) [m].
        visible: Fraction of the unit seen by each rig camera (0 = hidden or out of view).
        fruit_positions: Centres of the single fruit (litchi), empty for roses [m].
    """

    id: str
    body: str
    position: tuple[float, float, float]
    cut_point: tuple[float, float, float]
    radius: float
    visible: tuple[float, ...]
    fruit_positions: tuple[tuple[float, float, float], ...] = ()

    def to_dict(self) -> dict[str, object]:
        """The truth.json record."""
        out: dict[str, object] = {
            "id": self.id,
            "body": self.body,
            "position": list(self.position),
            "cut_point": list(self.cut_point),
            "radius": self.radius,
            "visible": list(self.visible),
        }
        if self.fruit_positions:
            out["fruit_positions"] = [list(p) for p in self.fruit_positions]
        return out


def target_geoms(model: mujoco.MjModel, scene: Scene) -> list[np.ndarray]:
    """Geom ids of each bloom's target geoms (petals / fruit), in bloom order."""
    out = []
    for body in scene.bloom_bodies:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        ids = [
            g
            for g in np.flatnonzero(model.geom_bodyid == bid)
            if any(f"_{role}_" in model.geom(g).name for role in TARGET_ROLES)
        ]
        out.append(np.array(ids, dtype=int))
    return out


def pixel_counts(seg: np.ndarray, groups: list[np.ndarray], ngeom: int) -> np.ndarray:
    """Pixels of each geom group in a segmentation image (geom ids, -1 background)."""
    hist = np.bincount(seg[seg >= 0].ravel(), minlength=ngeom)
    return np.array([hist[g].sum() for g in groups], dtype=np.int64)


def isolated_segmentation(
    renderer: SceneRenderer, data: mujoco.MjData, camera: str, ids: np.ndarray
) -> np.ndarray:
    """The segmentation `camera` would see if the geoms `ids` were alone in the scene."""
    model = renderer.model
    saved = model.geom_group.copy()
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[_ISOLATE_GROUP] = 1
    try:
        model.geom_group[ids] = _ISOLATE_GROUP
        return renderer.segmentation(data, camera, option)
    finally:
        model.geom_group[:] = saved


def isolated_pixel_counts(
    renderer: SceneRenderer, data: mujoco.MjData, camera: str, groups: list[np.ndarray]
) -> np.ndarray:
    """Pixels each group would cover in `camera` if nothing else were in the scene."""
    return np.array(
        [int(np.isin(isolated_segmentation(renderer, data, camera, ids), ids).sum())
         for ids in groups],
        dtype=np.int64,
    )  # fmt: skip


def in_frame_fractions(
    renderer: SceneRenderer, data: mujoco.MjData, camera: str, groups: list[np.ndarray]
) -> np.ndarray:
    """Fraction of each group's unoccluded silhouette that falls inside `camera`'s image.

    Rendered alone through a camera of the same centre and orientation whose field of view is
    `_WIDE` times wider (in tangent), where the real image is the central 1 / `_WIDE` of the
    frame: a bloom cut by the image border is only partly seen even when nothing hides it.
    """
    model = renderer.model
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    saved = float(model.cam_fovy[cid])
    h, w = renderer.height, renderer.width
    # pixel centres of the wide frame that lie inside the real image (u' = c + (u - c) / WIDE)
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    us, vs = np.arange(w), np.arange(h)
    cols = np.abs(us - cu) <= (cu + 0.5) / _WIDE
    rows = np.abs(vs - cv) <= (cv + 0.5) / _WIDE
    inner = rows[:, None] & cols[None, :]
    model.cam_fovy[cid] = np.rad2deg(2.0 * np.arctan(_WIDE * np.tan(np.deg2rad(saved) / 2.0)))
    try:
        out = np.zeros(len(groups))
        for i, ids in enumerate(groups):
            hit = np.isin(isolated_segmentation(renderer, data, camera, ids), ids)
            total = int(hit.sum())
            out[i] = int(hit[inner].sum()) / total if total else 0.0
        return out
    finally:
        model.cam_fovy[cid] = saved


def visibility(
    renderer: SceneRenderer, data: mujoco.MjData, cameras: tuple[str, ...], groups: list[np.ndarray]
) -> np.ndarray:
    """Visible fraction (n_blooms, n_cameras): pixels seen / pixels it would cover unoccluded in
    the image, times the fraction of its unoccluded silhouette inside the image (a bloom half
    beyond the border is half seen)."""
    out = np.zeros((len(groups), len(cameras)))
    for c, cam in enumerate(cameras):
        seen = pixel_counts(renderer.segmentation(data, cam), groups, renderer.model.ngeom)
        alone = isolated_pixel_counts(renderer, data, cam, groups)
        unoccluded = np.where(alone > 0, seen / np.maximum(alone, 1), 0.0)
        out[:, c] = np.clip(unoccluded, 0.0, 1.0) * in_frame_fractions(renderer, data, cam, groups)
    return out  # both factors lie in [0, 1]


def scene_truth(
    model: mujoco.MjModel, data: mujoco.MjData, scene: Scene, renderer: SceneRenderer | None
) -> list[BloomTruth]:
    """Truth records of every bloom now (with visibility when a renderer is given)."""
    groups = target_geoms(model, scene)
    vis = (
        visibility(renderer, data, scene.rig_cameras, groups)
        if renderer is not None
        else np.full((len(groups), len(scene.rig_cameras)), np.nan)
    )
    records = []
    for i, (spec, body) in enumerate(zip(scene.plant.blooms, scene.bloom_bodies, strict=True)):
        b = data.body(body)
        rot = b.xmat.reshape(3, 3)
        pos = b.xpos.copy()
        records.append(
            BloomTruth(
                id=spec.id,
                body=body,
                position=_tuple3(pos),
                cut_point=_tuple3(pos + rot @ np.array(spec.cut_point)),
                radius=spec.radius,
                visible=tuple(round(float(v), 4) for v in vis[i]),
                fruit_positions=tuple(_tuple3(pos + rot @ np.array(c)) for c in spec.fruit_centres),
            )
        )
    return records


def _tuple3(v: np.ndarray) -> tuple[float, float, float]:
    return (round(float(v[0]), 6), round(float(v[1]), 6), round(float(v[2]), 6))
