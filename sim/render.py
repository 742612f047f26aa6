"""Off-screen rendering (RGB, depth, segmentation), the image-noise model, and the rig export.

Rendering goes through `mujoco.Renderer` on EGL (headless) unless MUJOCO_GL says otherwise. The
rig is derived from the MuJoCo cameras in the OpenCV convention of rig.json (see DESIGN.md):
x_cam = R @ x_world + t, +z forward, +y down, pixel (0, 0) the centre of the top-left pixel.
"""

from __future__ import annotations

from types import TracebackType

import cv2
import mujoco
import numpy as np

from sim.errors import RenderingUnavailableError, SceneError
from sim.gl import missing_gl_message
from sim.scenario import NoiseConfig
from vision.camera import Camera, Rig

# MuJoCo camera frame (x right, y up, looking along -z) -> OpenCV camera frame.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
GEOM_OBJECT_TYPE = int(mujoco.mjtObj.mjOBJ_GEOM)


class SceneRenderer:
    """Renders named cameras of one model at one image size (a thin wrapper of mujoco.Renderer).

    Args:
        model: The compiled scene.
        width: Image width [px].
        height: Image height [px].
        shadows: Render shadows (realism; the main cost on llvmpipe together with MSAA, which is
            set in the model: `model.vis.quality.offsamples`).
    """

    def __init__(
        self, model: mujoco.MjModel, width: int, height: int, shadows: bool = True
    ) -> None:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise SceneError(
                f"image size {width}x{height} exceeds the model's off-screen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # EGL/Mesa missing surfaces as many exception types
            raise RenderingUnavailableError(missing_gl_message(exc)) from None
        self.model = model
        self.width = width
        self.height = height
        self.shadows = shadows
        self._option = mujoco.MjvOption()

    def _update(
        self, data: mujoco.MjData, camera: str | int, option: mujoco.MjvOption | None
    ) -> None:
        try:
            self._renderer.update_scene(data, camera=camera, scene_option=option or self._option)
        except ValueError as exc:
            raise SceneError(f"cannot render camera {camera!r}: {exc}") from None
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self.shadows)

    def rgb(self, data: mujoco.MjData, camera: str | int) -> np.ndarray:
        """RGB image (H, W, 3) uint8."""
        self._renderer.disable_depth_rendering()
        self._renderer.disable_segmentation_rendering()
        self._update(data, camera, None)
        return self._renderer.render().copy()

    def depth(self, data: mujoco.MjData, camera: str | int) -> np.ndarray:
        """Depth (H, W) float32, metric along the optical axis [m]."""
        self._renderer.disable_segmentation_rendering()
        self._renderer.enable_depth_rendering()
        self._update(data, camera, None)
        out = self._renderer.render().copy()
        self._renderer.disable_depth_rendering()
        return out

    def segmentation(
        self, data: mujoco.MjData, camera: str | int, option: mujoco.MjvOption | None = None
    ) -> np.ndarray:
        """Geom ids (H, W) int32, -1 where no geom is seen (sites and background)."""
        self._renderer.disable_depth_rendering()
        self._renderer.enable_segmentation_rendering()
        self._update(data, camera, option)
        seg = self._renderer.render()
        self._renderer.disable_segmentation_rendering()
        return np.where(seg[..., 1] == GEOM_OBJECT_TYPE, seg[..., 0], -1).astype(np.int32)

    def close(self) -> None:
        """Release the GL context (call explicitly: worker processes must not leak it)."""
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def apply_noise(image: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """The sensor model: exposure gain, optical blur, then Gaussian read noise, clipped to uint8.

    Args:
        image: RGB (H, W, 3) uint8 as rendered.
        noise: Exposure gain, blur sigma [px] and noise sigma [grey levels].
        rng: The episode's noise stream (so that a seed gives the same noisy images).
    """
    img: np.ndarray = image.astype(np.float32) * noise.exposure
    if noise.blur_px > 0.0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=noise.blur_px)
    if noise.sigma > 0.0:
        img += rng.normal(0.0, noise.sigma, size=img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def camera_from_model(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int
) -> Camera:
    """The OpenCV pinhole model of a MuJoCo camera (needs kinematics to be current).

    cx = (W - 1) / 2 because pixel (0, 0) is the centre of the top-left pixel (../shared/STACK.md:
    cx = W / 2 adds a 0.7 px bias).
    """
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        raise SceneError(f"no camera named {name!r} in the model")
    f = 0.5 * height / np.tan(0.5 * np.deg2rad(model.cam_fovy[cid]))
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    R = _MJ_TO_CV @ data.cam_xmat[cid].reshape(3, 3).T
    t = -R @ data.cam_xpos[cid]
    return Camera(name=name, width=width, height=height, K=K, R=R, t=t)


def rig_from_model(
    model: mujoco.MjModel, data: mujoco.MjData, names: tuple[str, ...], width: int, height: int
) -> Rig:
    """The camera rig (rig.json contract) of the named MuJoCo cameras."""
    return Rig(cameras=tuple(camera_from_model(model, data, n, width, height) for n in names))
