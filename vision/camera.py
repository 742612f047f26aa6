"""Pinhole camera model and camera rig (rig.json), OpenCV convention, metres.

Convention: x_cam = R @ x_world + t; camera +z forward, +y down, +x right; pixel (0, 0) is the
centre of the top-left pixel; distortion (k1, k2, p1, p2, k3) as in OpenCV, zero when absent.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from vision.errors import VisionError

FloatArray = npt.NDArray[np.float64]

_ORTHO_TOL = 1e-6


def _as_matrix(name: str, field_name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"camera {name!r}: {field_name} is not numeric ({exc})") from exc
    if arr.shape != shape:
        raise VisionError(f"camera {name!r}: {field_name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise VisionError(f"camera {name!r}: {field_name} has non-finite entries")
    return arr


def skew(v: FloatArray) -> FloatArray:
    """The cross-product matrix [v]x of a 3-vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class Camera:
    """One calibrated pinhole camera.

    Attributes:
        name: Camera name (unique within a rig).
        width: Image width [px].
        height: Image height [px].
        K: (3, 3) intrinsic matrix [px].
        R: (3, 3) world -> camera rotation.
        t: (3,) translation [m]; x_cam = R @ x_world + t.
        dist: (5,) OpenCV distortion k1 k2 p1 p2 k3 (dimensionless).
    """

    name: str
    width: int
    height: int
    K: FloatArray
    R: FloatArray
    t: FloatArray
    dist: FloatArray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        name = self.name
        if not isinstance(name, str) or not name:
            raise VisionError(f"camera {name!r}: name must be a non-empty string")
        for fname in ("width", "height"):
            v = getattr(self, fname)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) <= 0:
                raise VisionError(f"camera {name!r}: {fname} must be a positive integer, got {v!r}")
            object.__setattr__(self, fname, int(v))
        K = _as_matrix(name, "K", self.K, (3, 3))
        R = _as_matrix(name, "R", self.R, (3, 3))
        t = _as_matrix(name, "t", self.t, (3,))
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size == 4:
            dist = np.concatenate([dist, [0.0]])
        dist = _as_matrix(name, "dist", dist, (5,))
        if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise VisionError(f"camera {name!r}: K is singular or has non-positive focal lengths")
        if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(K[1, 0]) > 1e-9:
            raise VisionError(f"camera {name!r}: K must be upper triangular with last row 0 0 1")
        if not np.allclose(R @ R.T, np.eye(3), atol=_ORTHO_TOL) or np.linalg.det(R) < 0:
            raise VisionError(f"camera {name!r}: R is not a rotation (orthonormal, det +1)")
        for fname, arr in (("K", K), ("R", R), ("t", t), ("dist", dist)):
            arr.flags.writeable = False
            object.__setattr__(self, fname, arr)

    # ---- geometry -------------------------------------------------------------------------
    @property
    def centre(self) -> FloatArray:
        """Optical centre in the world frame [m]."""
        return np.asarray(-self.R.T @ self.t)

    @cached_property
    def P(self) -> FloatArray:
        """(3, 4) projection matrix K [R | t] (ignores distortion; read-only, computed once)."""
        P = np.asarray(self.K @ np.hstack([self.R, self.t[:, None]]))
        P.flags.writeable = False
        return P

    @cached_property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero (dist is read-only: computed once)."""
        return bool(np.any(self.dist != 0.0))

    def to_camera(self, X_world: npt.ArrayLike) -> FloatArray:
        """World points (N, 3) [m] -> camera-frame points (N, 3) [m]."""
        X = np.atleast_2d(np.asarray(X_world, dtype=np.float64))
        return np.asarray(X @ self.R.T + self.t)

    def depth(self, X_world: npt.ArrayLike) -> FloatArray:
        """Depth along the optical axis (N,) [m] of world points (N, 3)."""
        return self.to_camera(X_world)[:, 2]

    def project(self, X_world: npt.ArrayLike) -> FloatArray:
        """Project world points (N, 3) [m] to pixels (N, 2) [px], with distortion.

        Points behind the camera (z <= 0) give NaN.
        """
        Xc = self.to_camera(X_world)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[:, :2] / z[:, None]
        xn[z <= 0] = np.nan
        xd = self.distort_normalized(xn)
        K = self.K
        u = K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2]
        v = K[1, 1] * xd[:, 1] + K[1, 2]
        return np.stack([u, v], axis=1)

    def distort_normalized(self, xn: FloatArray) -> FloatArray:
        """Apply the distortion model to normalised image coordinates (N, 2)."""
        if not self.has_distortion:
            return np.array(xn, dtype=np.float64)
        k1, k2, p1, p2, k3 = self.dist
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort_pixels(self, uv: npt.ArrayLike) -> FloatArray:
        """Distorted pixels (N, 2) -> ideal (distortion-free) pixels (N, 2) with the same K."""
        pts = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        if not self.has_distortion or pts.size == 0:
            return np.array(pts)
        xn = self.normalize(pts)
        K = self.K
        u = K[0, 0] * xn[:, 0] + K[0, 1] * xn[:, 1] + K[0, 2]
        v = K[1, 1] * xn[:, 1] + K[1, 2]
        return np.stack([u, v], axis=1)

    def normalize(self, uv: npt.ArrayLike) -> FloatArray:
        """Pixels (N, 2) -> undistorted normalised coordinates (N, 2) (x/z, y/z)."""
        pts = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        K = self.K
        y = (pts[:, 1] - K[1, 2]) / K[1, 1]
        x = (pts[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        xd = np.stack([x, y], axis=1)
        if not self.has_distortion:
            return xd
        # Fixed-point inversion of the distortion model (as cv2.undistortPoints), then polish
        # with Newton steps using a numerical Jacobian.
        xn = xd.copy()
        k1, k2, p1, p2, k3 = self.dist
        for _ in range(20):
            x, y = xn[:, 0], xn[:, 1]
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            xn = np.stack([(xd[:, 0] - dx) / radial, (xd[:, 1] - dy) / radial], axis=1)
        eps = 1e-7
        for _ in range(3):
            f0 = self.distort_normalized(xn) - xd
            jx = (self.distort_normalized(xn + np.array([eps, 0.0])) - xd - f0) / eps
            jy = (self.distort_normalized(xn + np.array([0.0, eps])) - xd - f0) / eps
            J = np.stack([jx, jy], axis=2)  # (N, 2, 2)
            step = np.linalg.solve(J, f0[:, :, None])[:, :, 0]
            xn = xn - step
        return np.asarray(xn)

    def back_project(self, uv: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Rays through pixels: (origin (3,), unit directions (N, 3)) in the world frame."""
        xn = self.normalize(uv)
        d_cam = np.hstack([xn, np.ones((xn.shape[0], 1))])
        d_world = d_cam @ self.R  # R.T @ d for each row
        d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
        return self.centre, np.asarray(d_world)

    def back_project_depth(self, uv: npt.ArrayLike, depth: npt.ArrayLike) -> FloatArray:
        """World points (N, 3) [m] at the given depths along the optical axis [m]."""
        xn = self.normalize(uv)
        z = np.broadcast_to(np.asarray(depth, dtype=np.float64), (xn.shape[0],))
        Xc = np.hstack([xn * z[:, None], z[:, None]])
        return np.asarray((Xc - self.t) @ self.R)

    def in_image(self, uv: npt.ArrayLike, margin: float = 0.0) -> npt.NDArray[np.bool_]:
        """Whether pixels (N, 2) lie inside the image (pixel centres -0.5..W-0.5) by margin [px]."""
        pts = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        with np.errstate(invalid="ignore"):
            return np.asarray(
                (pts[:, 0] >= -0.5 + margin)
                & (pts[:, 0] <= self.width - 0.5 - margin)
                & (pts[:, 1] >= -0.5 + margin)
                & (pts[:, 1] <= self.height - 0.5 - margin)
            )

    def turned(self, clockwise: bool = True) -> Camera:
        """This camera turned a quarter about its optical axis, with its image turned the same
        way (`cv2.rotate` ROTATE_90_CLOCKWISE: pixel (u, v) -> (H - 1 - v, u); counter-clockwise:
        (u, v) -> (v, W - 1 - u)): a camera mounted on its side, turned upright. Zero skew and
        distortion only (VisionError otherwise)."""
        if self.has_distortion or self.K[0, 1] != 0.0:
            raise VisionError(f"camera {self.name!r} has skew or distortion: it cannot be turned")
        (fx, _, cx), (_, fy, cy), _ = self.K.tolist()
        if clockwise:  # camera frame (x, y, z) -> (-y, x, z)
            Q = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            c = (self.height - 1 - cy, cx)
        else:  # (x, y, z) -> (y, -x, z)
            Q = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            c = (cy, self.width - 1 - cx)
        K = np.array([[fy, 0.0, c[0]], [0.0, fx, c[1]], [0.0, 0.0, 1.0]])
        return Camera(self.name, self.height, self.width, K, Q @ self.R, Q @ self.t)

    def check_image(self, image: npt.NDArray[Any], what: str = "image") -> None:
        """Raise VisionError if an image's size does not match this camera."""
        if image.ndim < 2 or image.shape[0] != self.height or image.shape[1] != self.width:
            raise VisionError(
                f"camera {self.name!r}: {what} is {image.shape[1] if image.ndim > 1 else '?'}x"
                f"{image.shape[0]}, camera is {self.width}x{self.height}"
            )

    # ---- serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The rig.json record of this camera."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "dist": self.dist.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], index: int = 0) -> Camera:
        """A camera from its rig.json record; raises VisionError naming a missing key."""
        if not isinstance(d, Mapping):
            raise VisionError(f"camera #{index}: expected an object, got {type(d).__name__}")
        name = d.get("name", f"#{index}")
        missing = [k for k in ("name", "width", "height", "K", "R", "t") if k not in d]
        if missing:
            raise VisionError(f"camera {name!r}: missing key(s) {', '.join(missing)}")
        kwargs: dict[str, Any] = {
            "name": d["name"],
            "width": d["width"],
            "height": d["height"],
            "K": d["K"],
            "R": d["R"],
            "t": d["t"],
        }
        if d.get("dist") is not None:
            kwargs["dist"] = d["dist"]
        return cls(**kwargs)


@dataclass(frozen=True)
class Rig:
    """An ordered set of calibrated cameras sharing one world frame."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise VisionError("rig has no cameras")
        for c in cams:
            if not isinstance(c, Camera):
                raise VisionError(f"rig entry {c!r} is not a Camera")
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise VisionError(f"rig has duplicate camera name(s): {', '.join(dup)}")
        object.__setattr__(self, "cameras", cams)

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, i: int) -> Camera:
        return self.cameras[i]

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    def index(self, name: str) -> int:
        """Index of a camera by name; VisionError lists the names that exist."""
        try:
            return self.names.index(name)
        except ValueError:
            raise VisionError(
                f"no camera {name!r} in rig (cameras: {', '.join(self.names)})"
            ) from None

    def subset(self, indices: Sequence[int]) -> Rig:
        """A rig of the given cameras, in the given order."""
        return Rig(tuple(self.cameras[i] for i in indices))

    def turned(self, clockwise: bool = True) -> Rig:
        """Every camera turned a quarter about its optical axis (`Camera.turned`)."""
        return Rig(tuple(c.turned(clockwise) for c in self.cameras))

    def check_images(self, images: Sequence[npt.NDArray[Any]]) -> None:
        """Raise VisionError unless there is one image of the right size per camera."""
        if len(images) != len(self.cameras):
            raise VisionError(
                f"got {len(images)} image(s) for a rig of {len(self.cameras)} camera(s)"
            )
        for cam, img in zip(self.cameras, images, strict=True):
            cam.check_image(img)

    def to_dict(self) -> dict[str, Any]:
        """The rig.json document."""
        return {"cameras": [c.to_dict() for c in self.cameras]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Rig:
        """A rig from a rig.json document; raises VisionError on a malformed rig."""
        if not isinstance(d, Mapping) or "cameras" not in d:
            raise VisionError("rig: missing key 'cameras'")
        cams = d["cameras"]
        if not isinstance(cams, Sequence) or isinstance(cams, (str, bytes)):
            raise VisionError("rig: 'cameras' must be a list")
        return cls(tuple(Camera.from_dict(c, i) for i, c in enumerate(cams)))

    @classmethod
    def load(cls, path: str | Path) -> Rig:
        """Read rig.json; raises VisionError for a missing or malformed file."""
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise VisionError(f"cannot read rig {str(p)!r}: {exc.strerror or exc}") from exc
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise VisionError(f"rig {str(p)!r} is not valid JSON: {exc}") from exc
        try:
            return cls.from_dict(d)
        except VisionError as exc:
            raise VisionError(f"rig {str(p)!r}: {exc}") from exc

    def save(self, path: str | Path) -> None:
        """Write rig.json (indented)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def look_at(
    name: str,
    centre: npt.ArrayLike,
    target: npt.ArrayLike,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
    width: int = 640,
    height: int = 480,
    f: float = 800.0,
) -> Camera:
    """A distortion-free camera at `centre` [m] looking at `target` [m], image +y along -up.

    Args:
        name: Camera name.
        centre: Optical centre in the world [m].
        target: A world point on the optical axis [m].
        up: World direction that appears up in the image.
        width: Image width [px].
        height: Image height [px].
        f: Focal length [px] (fx = fy); principal point at the image centre ((W-1)/2, (H-1)/2).
    """
    c = np.asarray(centre, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    upv = np.asarray(up, dtype=np.float64)
    x = np.cross(z, upv)
    if np.linalg.norm(x) < 1e-9:
        raise VisionError(f"camera {name!r}: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name, width, height, K, R, -R @ c)
