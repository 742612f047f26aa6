"""Zhang calibration from checkerboard images, stereo calibration, rectification, rig comparison.

After the rose paper (two cameras calibrated with a checkerboard, then rectified). OpenCV does the
work: cv2.findChessboardCorners + cornerSubPix, cv2.calibrateCamera per camera, then
cv2.stereoCalibrate of every camera against camera 0 with the intrinsics fixed, and
cv2.stereoRectify for a pair.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from vision.camera import Camera, FloatArray, Rig
from vision.errors import VisionError
from vision.segment import U8Array


@dataclass(frozen=True)
class Board:
    """A checkerboard: inner-corner counts and square size.

    Attributes:
        cols: Inner corners along the board's x (one dimension even and one odd avoids a 180 deg
            ordering ambiguity).
        rows: Inner corners along the board's y.
        square_m: Square side [m].
    """

    cols: int = 9
    rows: int = 6
    square_m: float = 0.025

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2 or self.square_m <= 0:
            raise VisionError(f"board: need >= 2x2 inner corners and a square > 0, got {self}")

    @property
    def pattern(self) -> tuple[int, int]:
        """(cols, rows) as cv2 wants it."""
        return self.cols, self.rows

    def object_points(self) -> npt.NDArray[np.float32]:
        """(cols * rows, 3) corner positions in the board frame [m], row-major, z = 0."""
        g = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        pts = np.zeros((self.cols * self.rows, 3), np.float32)
        pts[:, :2] = g * self.square_m
        return pts


def find_corners(image: U8Array, board: Board) -> npt.NDArray[np.float32] | None:
    """Sub-pixel inner corners (N, 2) [px] of the board in an image, or None if not found."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, board.pattern, flags=flags)
    if not ok or corners is None:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), crit)
    return np.asarray(corners, np.float32).reshape(-1, 2)


@dataclass(frozen=True)
class RigCalibration:
    """The result of calibrating a rig.

    Attributes:
        rig: The calibrated cameras (world frame: see `calibrate_rig`).
        rms_px: Per camera, the RMS reprojection error of its intrinsic calibration [px].
        stereo_rms_px: Per camera j >= 1, the RMS of the stereo calibration against camera 0 [px].
        views_used: Per camera, the number of views whose board it detected.
        pair_views: Per camera j >= 1, the number of views both it and camera 0 detected.
    """

    rig: Rig
    rms_px: tuple[float, ...]
    stereo_rms_px: tuple[float, ...]
    views_used: tuple[int, ...]
    pair_views: tuple[int, ...]


def _calibrate_one(
    obj: npt.NDArray[np.float32],
    corners: list[list[Any]],
    c: int,
    idx: list[int],
    size: tuple[int, int],
    flags: int,
    name: str,
    outlier_factor: float,
) -> tuple[Any, Any, float]:
    """calibrateCamera for one camera; views with an outlying RMS are dropped (in `corners`)."""
    for _ in range(3):
        if len(idx) < 3:
            raise VisionError(
                f"calibrate: camera {name!r} found the board in {len(idx)} view(s); need >= 3"
            )
        pts = [corners[v][c] for v in idx]
        r, K, d, _, _, _, _, per_view = cv2.calibrateCameraExtended(
            [obj] * len(pts), pts, size, np.eye(3), np.zeros(5), flags=flags
        )
        per_view = np.asarray(per_view).ravel()
        bad = per_view > outlier_factor * max(float(np.median(per_view)), 0.05)
        if not bad.any():
            break
        for v, is_bad in zip(list(idx), bad, strict=True):
            if is_bad:
                corners[v][c] = None  # dropped for this camera and its stereo pairs
        idx = [v for v, is_bad in zip(idx, bad, strict=True) if not is_bad]
    else:
        pts = [corners[v][c] for v in idx]
        r, K, d, _, _ = cv2.calibrateCamera(
            [obj] * len(pts), pts, size, np.eye(3), np.zeros(5), flags=flags
        )
    return K, d, float(r)


def calibrate_rig(
    views: Sequence[Sequence[U8Array]],
    board: Board,
    names: Sequence[str] | None = None,
    anchor: Camera | None = None,
    fix_k3: bool = True,
    square_pixels: bool = True,
    outlier_factor: float = 3.0,
) -> RigCalibration:
    """Zhang calibration of every camera, then stereo calibration against camera 0.

    Args:
        views: views[v][c] is the image of camera c in board pose v (the same instant for all
            cameras).
        board: The checkerboard.
        names: Camera names (default cam0, cam1, ...).
        anchor: Known world pose of camera 0 (its R, t are used); without it camera 0 defines
            the world frame (R = I, t = 0).
        fix_k3: Keep k3 = 0 (recommended unless the lens is wide-angle).
        square_pixels: Keep fx = fy (CALIB_FIX_ASPECT_RATIO).
        outlier_factor: Views whose RMS exceeds this multiple of the median view RMS are
            dropped (a board partly hidden or a corner mis-detected), then calibration reruns.

    Returns:
        The calibrated rig and its reprojection figures.
    """
    if not views:
        raise VisionError("calibrate: no views")
    n = len(views[0])
    if n < 1 or any(len(v) != n for v in views):
        raise VisionError("calibrate: every view needs one image per camera")
    names = list(names) if names is not None else [f"cam{c}" for c in range(n)]
    if len(names) != n:
        raise VisionError(f"calibrate: {len(names)} name(s) for {n} camera(s)")
    h, w = views[0][0].shape[:2]
    obj = board.object_points()
    corners: list[list[Any]] = [[find_corners(v[c], board) for c in range(n)] for v in views]
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (
        cv2.CALIB_FIX_ASPECT_RATIO if square_pixels else 0
    )
    Ks: list[FloatArray] = []
    ds: list[FloatArray] = []
    rms: list[float] = []
    for c in range(n):
        idx = [v for v in range(len(views)) if corners[v][c] is not None]
        hc, wc = views[0][c].shape[:2]
        K, d, r = _calibrate_one(obj, corners, c, idx, (wc, hc), flags, names[c], outlier_factor)
        Ks.append(np.asarray(K, dtype=np.float64))
        ds.append(np.asarray(d, dtype=np.float64).ravel()[:5])
        rms.append(float(r))
    R0 = np.eye(3) if anchor is None else anchor.R
    t0 = np.zeros(3) if anchor is None else anchor.t
    cams = [Camera(names[0], w, h, Ks[0], R0, t0, ds[0])]
    stereo_rms: list[float] = []
    pair_views: list[int] = []
    for c in range(1, n):
        both = [
            v for v in range(len(views)) if corners[v][0] is not None and corners[v][c] is not None
        ]
        if len(both) < 3:
            raise VisionError(
                f"calibrate: cameras {names[0]!r} and {names[c]!r} share {len(both)} view(s); "
                "need >= 3"
            )
        hc, wc = views[0][c].shape[:2]
        r, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
            [obj] * len(both),
            [corners[v][0] for v in both],
            [corners[v][c] for v in both],
            Ks[0].copy(),
            ds[0].copy(),
            Ks[c].copy(),
            ds[c].copy(),
            (w, h),
            flags=cv2.CALIB_FIX_INTRINSIC,
        )
        # x_c = R x_0 + T and x_0 = R0 x_w + t0
        Rc = R @ R0
        tc = R @ t0 + T.ravel()
        cams.append(Camera(names[c], wc, hc, Ks[c], Rc, tc, ds[c]))
        stereo_rms.append(float(r))
        pair_views.append(len(both))
    used = tuple(sum(corners[v][c] is not None for v in range(len(views))) for c in range(n))
    return RigCalibration(Rig(tuple(cams)), tuple(rms), tuple(stereo_rms), used, tuple(pair_views))


@dataclass(frozen=True)
class Rectification:
    """Stereo rectification of a pair (cv2.stereoRectify).

    Attributes:
        R1: (3, 3) rotation of camera a into the rectified frame.
        R2: (3, 3) rotation of camera b into the rectified frame.
        P1: (3, 4) rectified projection of a.
        P2: (3, 4) rectified projection of b (P2[0, 3] = -f * baseline).
        Q: (4, 4) disparity-to-depth matrix.
    """

    R1: FloatArray
    R2: FloatArray
    P1: FloatArray
    P2: FloatArray
    Q: FloatArray

    def maps(self, cam_a: Camera, cam_b: Camera) -> tuple[tuple[Any, Any], tuple[Any, Any]]:
        """cv2.remap maps ((map1x, map1y), (map2x, map2y)) that rectify the two images."""
        out: list[tuple[Any, Any]] = []
        for cam, Rr, P in ((cam_a, self.R1, self.P1), (cam_b, self.R2, self.P2)):
            mx, my = cv2.initUndistortRectifyMap(
                cam.K.copy(), cam.dist.copy(), Rr, P, (cam.width, cam.height), cv2.CV_32FC1
            )
            out.append((mx, my))
        return out[0], out[1]


def stereo_rectify(cam_a: Camera, cam_b: Camera, alpha: float = 0.0) -> Rectification:
    """Rectify a calibrated pair so that epipolar lines are image rows (cv2.stereoRectify)."""
    R = cam_b.R @ cam_a.R.T
    T = (cam_b.t - R @ cam_a.t).reshape(3, 1)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        cam_a.K.copy(),
        cam_a.dist.copy(),
        cam_b.K.copy(),
        cam_b.dist.copy(),
        (cam_a.width, cam_a.height),
        R,
        T,
        alpha=alpha,
    )
    return Rectification(*(np.asarray(m, dtype=np.float64) for m in (R1, R2, P1, P2, Q)))


@dataclass(frozen=True)
class CameraDifference:
    """Differences of one calibrated camera from the true one.

    Attributes:
        name: Camera name.
        focal_px: Largest |fx - fx_true|, |fy - fy_true| [px].
        focal_rel: ... relative to the true focal length.
        principal_px: |(cx, cy) - (cx, cy)_true| [px].
        position_mm: Optical-centre distance, relative to camera 0's [mm].
        baseline_mm: |baseline| - |true baseline| to camera 0 [mm] (0 for camera 0).
        rotation_deg: Angle of the rotation between the relative orientations (to camera 0) [deg].
    """

    name: str
    focal_px: float
    focal_rel: float
    principal_px: float
    position_mm: float
    baseline_mm: float
    rotation_deg: float


def _angle_deg(R: FloatArray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def compare_rigs(estimated: Rig, true: Rig) -> tuple[CameraDifference, ...]:
    """Per-camera differences of a calibrated rig from the true rig (poses relative to camera 0)."""
    if len(estimated) != len(true):
        raise VisionError(f"compare: {len(estimated)} camera(s) vs {len(true)}")
    e0, t0 = estimated[0], true[0]
    out = []
    for ce, ct in zip(estimated.cameras, true.cameras, strict=True):
        fe = np.array([ce.K[0, 0], ce.K[1, 1]])
        ft = np.array([ct.K[0, 0], ct.K[1, 1]])
        # pose of camera c relative to camera 0: x_c = R_rel x_0 + t_rel
        Re, Rt = ce.R @ e0.R.T, ct.R @ t0.R.T
        pe = e0.R @ (ce.centre - e0.centre)  # centre of c in camera 0's frame
        pt = t0.R @ (ct.centre - t0.centre)
        out.append(
            CameraDifference(
                name=ce.name,
                focal_px=float(np.max(np.abs(fe - ft))),
                focal_rel=float(np.max(np.abs(fe - ft) / ft)),
                principal_px=float(np.linalg.norm(ce.K[:2, 2] - ct.K[:2, 2])),
                position_mm=float(np.linalg.norm(pe - pt) * 1e3),
                baseline_mm=float((np.linalg.norm(pe) - np.linalg.norm(pt)) * 1e3),
                rotation_deg=_angle_deg(Re @ Rt.T),
            )
        )
    return tuple(out)
