"""Epipolar geometry between any two calibrated cameras.

All lines and points here are in *ideal* (undistorted) pixel coordinates of each camera: undistort
measured pixels with `Camera.undistort_pixels` first (a no-op for distortion-free cameras).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vision.camera import Camera, FloatArray, skew


def relative_pose(cam_a: Camera, cam_b: Camera) -> tuple[FloatArray, FloatArray]:
    """(R_ba, t_ba) such that x_b = R_ba @ x_a + t_ba (camera frames, metres)."""
    R_ba = cam_b.R @ cam_a.R.T
    t_ba = cam_b.t - R_ba @ cam_a.t
    return np.asarray(R_ba), np.asarray(t_ba)


def essential(cam_a: Camera, cam_b: Camera) -> FloatArray:
    """Essential matrix E with x_b^T E x_a = 0 for normalised coordinates."""
    R_ba, t_ba = relative_pose(cam_a, cam_b)
    return np.asarray(skew(t_ba) @ R_ba)


def fundamental(cam_a: Camera, cam_b: Camera) -> FloatArray:
    """Fundamental matrix F (3, 3) with u_b^T F u_a = 0 (ideal pixels, homogeneous), |F| = 1."""
    E = essential(cam_a, cam_b)
    F = np.linalg.inv(cam_b.K).T @ E @ np.linalg.inv(cam_a.K)
    return np.asarray(F / np.linalg.norm(F))


def epipolar_lines(F: FloatArray, uv_a: npt.ArrayLike) -> FloatArray:
    """Lines (N, 3) in image b of points (N, 2) of image a, scaled so a^2 + b^2 = 1.

    Then `lines @ [u, v, 1]` is the signed distance [px] of a point of image b to each line.
    """
    pts = np.atleast_2d(np.asarray(uv_a, dtype=np.float64))
    h = np.hstack([pts, np.ones((pts.shape[0], 1))])
    lines = h @ F.T
    n = np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    return np.asarray(lines / np.maximum(n, 1e-300))


def line_distances(lines: FloatArray, uv_b: npt.ArrayLike) -> FloatArray:
    """Absolute distances (N, M) [px] of M points of image b to N normalised lines."""
    pts = np.atleast_2d(np.asarray(uv_b, dtype=np.float64))
    if pts.size == 0 or lines.size == 0:
        return np.zeros((lines.shape[0], pts.shape[0]))
    h = np.hstack([pts, np.ones((pts.shape[0], 1))])
    return np.asarray(np.abs(lines @ h.T))


def epipole(cam_a: Camera, cam_b: Camera) -> FloatArray:
    """Homogeneous (3,) image in camera b of camera a's centre (may be at infinity)."""
    return np.asarray(cam_b.P @ np.append(cam_a.centre, 1.0))


def line_segment_in_image(line: FloatArray, width: int, height: int) -> tuple[FloatArray, ...]:
    """End points ((2,), (2,)) [px] of a line clipped to the image, or () if it misses it."""
    a, b, c = line
    x0, y0, x1, y1 = -0.5, -0.5, width - 0.5, height - 0.5
    pts: list[FloatArray] = []
    if abs(b) > 1e-12:
        for x in (x0, x1):
            y = -(a * x + c) / b
            if y0 <= y <= y1:
                pts.append(np.array([x, y]))
    if abs(a) > 1e-12:
        for y in (y0, y1):
            x = -(b * y + c) / a
            if x0 <= x <= x1:
                pts.append(np.array([x, y]))
    if len(pts) < 2:
        return ()
    # the two most distant intersections (corners may be counted twice)
    best = max(
        ((p, q) for i, p in enumerate(pts) for q in pts[i + 1 :]),
        key=lambda pq: float(np.linalg.norm(pq[0] - pq[1])),
    )
    return best
