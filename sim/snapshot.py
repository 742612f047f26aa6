"""`harvest scene`: build a scene, let it settle, and write what a user (or a test) looks at.

DIR/scene.xml (loads with mujoco.MjModel.from_xml_path), DIR/rig.json, DIR/<camera>.png for each
rig camera (with the scenario's image noise), DIR/overview.png, and DIR/truth.json.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np

from sim.errors import HarvestError
from sim.render import SceneRenderer, apply_noise, rig_from_model
from sim.scenario import Scenario
from sim.scene import OVERVIEW_CAMERA, Scene, build_scene
from sim.seeding import streams
from sim.truth import BloomTruth, scene_truth
from vision.camera import Rig


@dataclass(frozen=True)
class Snapshot:
    """A settled scene, its rig, rendered images (after noise) and its ground truth."""

    scene: Scene
    model: mujoco.MjModel
    data: mujoco.MjData
    rig: Rig
    images: dict[str, np.ndarray]
    truth: list[BloomTruth]

    def rig_images_bgr(self) -> list[np.ndarray]:
        """The rig cameras' images in rig order, BGR uint8 (what the vision pipeline takes)."""
        return [cv2.cvtColor(self.images[n], cv2.COLOR_RGB2BGR) for n in self.scene.rig_cameras]


def settle(model: mujoco.MjModel, data: mujoco.MjData, seconds: float) -> None:
    """Step the physics for `seconds` with the arm holding its initial pose (welded blooms sag)."""
    mujoco.mj_forward(model, data)
    for _ in range(round(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)


def take_snapshot(
    scenario: Scenario, seed: int, overview: bool = True, truth: bool = True
) -> Snapshot:
    """Build, settle, render the rig (and overview) and compute the truth for one scene."""
    scene = build_scene(scenario, seed)
    model = scene.compile()
    data = mujoco.MjData(model)
    settle(model, data, scenario.episode.settle_s)
    cams = scenario.cameras
    rig = rig_from_model(model, data, scene.rig_cameras, cams.width, cams.height)
    noise_rng = streams(seed)["noise"]
    images: dict[str, np.ndarray] = {}
    with SceneRenderer(model, cams.width, cams.height, shadows=cams.shadows) as renderer:
        for name in scene.rig_cameras:
            images[name] = apply_noise(renderer.rgb(data, name), scenario.noise, noise_rng)
        if scene.clipper_camera is not None:
            images[scene.clipper_camera] = apply_noise(
                renderer.rgb(data, scene.clipper_camera), scenario.noise, noise_rng
            )
        if overview:
            images[OVERVIEW_CAMERA] = renderer.rgb(data, OVERVIEW_CAMERA)
        records = scene_truth(model, data, scene, renderer if truth else None)
    return Snapshot(scene=scene, model=model, data=data, rig=rig, images=images, truth=records)


def image_filename(camera: str) -> str:
    """The PNG name of a camera's image ("arm/clipper_cam" -> "arm_clipper_cam.png")."""
    return camera.replace("/", "_") + ".png"


def write_snapshot(snap: Snapshot, out: Path) -> list[Path]:
    """Write scene.xml, rig.json, one PNG per camera and truth.json into `out`."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HarvestError(f"cannot create output directory {out}: {exc}") from None
    written = [out / "scene.xml", out / "rig.json", out / "truth.json"]
    written[0].write_text(snap.scene.to_xml(), encoding="utf-8")
    snap.rig.save(written[1])
    truth = {"blooms": [t.to_dict() for t in snap.truth]}
    written[2].write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    for name, img in snap.images.items():
        path = out / image_filename(name)
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        written.append(path)
    return written
