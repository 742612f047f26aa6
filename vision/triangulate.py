"""Triangulation over any set of cameras: linear DLT, then reprojection-error refinement.

Pixels are measured (distorted) pixels; they are undistorted first, so the residual is that of the
ideal pinhole model in each camera's pixels (equal to the distorted residual to first order).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vision.camera import Camera, FloatArray
from vision.errors import VisionError


@dataclass(frozen=True)
class Triangulation:
    """One triangulated point.

    Attributes:
        position: (3,) world point [m].
        residuals_px: (n,) reprojection error in each camera [px].
        rms_px: Root mean square of the residuals [px].
        iterations: Gauss-Newton iterations used.
    """

    position: FloatArray
    residuals_px: FloatArray
    rms_px: float
    iterations: int


def _ideal(cameras: Sequence[Camera], pixels: npt.ArrayLike) -> FloatArray:
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if uv.shape[0] != len(cameras):
        raise VisionError(f"triangulate: {uv.shape[0]} pixel(s) for {len(cameras)} camera(s)")
    if len(cameras) < 2:
        raise VisionError("triangulate: needs at least two cameras")
    out = np.empty_like(uv)
    for i, (cam, p) in enumerate(zip(cameras, uv, strict=True)):
        out[i] = cam.undistort_pixels(p[None])[0] if cam.has_distortion else p
    return out


def triangulate_dlt(cameras: Sequence[Camera], pixels: npt.ArrayLike) -> FloatArray:
    """Linear (DLT) triangulation of one point seen in n >= 2 cameras.

    Args:
        cameras: The cameras that see the point.
        pixels: (n, 2) pixel of the point in each camera [px].

    Returns:
        (3,) world point [m].
    """
    uv = _ideal(cameras, pixels)
    return _dlt(cameras, uv)


def _dlt(cameras: Sequence[Camera], uv: FloatArray) -> FloatArray:
    rows = []
    for cam, (u, v) in zip(cameras, uv, strict=True):
        # normalise each camera's rows so all cameras weigh alike whatever their scale
        P = cam.P / np.linalg.norm(cam.K[0, 0])
        rows.append(u * P[2] - P[0])
        rows.append(v * P[2] - P[1])
    A = np.asarray(rows)
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    if abs(X[3]) < 1e-12:
        raise VisionError("triangulate: point at infinity (parallel rays)")
    return np.asarray(X[:3] / X[3])


def _residuals_and_jac(
    cameras: Sequence[Camera], uv: FloatArray, X: FloatArray
) -> tuple[FloatArray, FloatArray]:
    n = len(cameras)
    r = np.empty(2 * n)
    J = np.empty((2 * n, 3))
    for i, cam in enumerate(cameras):
        Xc = cam.R @ X + cam.t
        z = Xc[2] if abs(Xc[2]) > 1e-9 else 1e-9
        K = cam.K
        x, y = Xc[0] / z, Xc[1] / z
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        r[2 * i] = u - uv[i, 0]
        r[2 * i + 1] = v - uv[i, 1]
        # d(x, y)/dXc then chain with R
        dx = np.array([1 / z, 0.0, -x / z])
        dy = np.array([0.0, 1 / z, -y / z])
        J[2 * i] = (K[0, 0] * dx + K[0, 1] * dy) @ cam.R
        J[2 * i + 1] = (K[1, 1] * dy) @ cam.R
    return r, J


def refine(
    cameras: Sequence[Camera],
    pixels: npt.ArrayLike,
    X0: npt.ArrayLike,
    max_iterations: int = 10,
    tol_m: float = 1e-9,
) -> Triangulation:
    """Minimise the summed squared reprojection error over the cameras (Gauss-Newton).

    Args:
        cameras: The cameras that see the point.
        pixels: (n, 2) measured pixels [px].
        X0: (3,) starting world point [m] (e.g. from `triangulate_dlt`).
        max_iterations: Gauss-Newton iteration cap.
        tol_m: Stop when a step is shorter than this [m].
    """
    uv = _ideal(cameras, pixels)
    return _refine(cameras, uv, np.asarray(X0, dtype=np.float64), max_iterations, tol_m)


def _refine(
    cameras: Sequence[Camera], uv: FloatArray, X: FloatArray, max_iterations: int, tol_m: float
) -> Triangulation:
    X = X.copy()
    it = 0
    r, J = _residuals_and_jac(cameras, uv, X)
    cost = float(r @ r)
    for it in range(1, max_iterations + 1):  # noqa: B007
        JTJ = J.T @ J + 1e-12 * np.eye(3)
        step = -np.linalg.solve(JTJ, J.T @ r)
        Xn = X + step
        rn, Jn = _residuals_and_jac(cameras, uv, Xn)
        cn = float(rn @ rn)
        if cn > cost:  # no progress: keep the better point
            break
        X, r, J, cost = Xn, rn, Jn, cn
        if np.linalg.norm(step) < tol_m:
            break
    res = np.hypot(r[0::2], r[1::2])
    return Triangulation(X, res, float(np.sqrt(np.mean(res**2))), it)


def triangulate(
    cameras: Sequence[Camera], pixels: npt.ArrayLike, max_iterations: int = 10
) -> Triangulation:
    """DLT triangulation refined by minimising the summed reprojection error.

    Args:
        cameras: n >= 2 cameras that see the point.
        pixels: (n, 2) measured pixels [px], one per camera.
        max_iterations: Gauss-Newton iteration cap.

    Returns:
        The refined point with per-camera residuals [px].
    """
    uv = _ideal(cameras, pixels)
    X0 = _dlt(cameras, uv)
    return _refine(cameras, uv, X0, max_iterations, 1e-9)


def triangulate_many(
    cameras: Sequence[Camera], pixels: npt.ArrayLike, max_iterations: int = 10
) -> list[Triangulation]:
    """`triangulate` of N points seen by the same n >= 2 cameras, vectorised over the points.

    The same computation point by point (DLT, then Gauss-Newton with the same stopping rules);
    the sums run in a different order, so the points agree with `triangulate` to rounding
    (~1e-15 relative). A point at infinity gets a NaN position instead of raising.

    Args:
        cameras: The n cameras that see every point.
        pixels: (N, n, 2) measured pixels [px].
        max_iterations: Gauss-Newton iteration cap.
    """
    uv = np.asarray(pixels, dtype=np.float64).reshape(-1, len(cameras), 2)
    N, n = uv.shape[:2]
    if n < 2:
        raise VisionError("triangulate: needs at least two cameras")
    if N == 0:
        return []
    uv = uv.copy()
    for i, cam in enumerate(cameras):
        if cam.has_distortion:
            uv[:, i] = cam.undistort_pixels(uv[:, i])
    # DLT: the rows of each point's system (N, 2n, 4), each camera's rows normalised as in _dlt
    P = np.stack([cam.P / abs(float(cam.K[0, 0])) for cam in cameras])  # (n, 3, 4)
    A = np.empty((N, 2 * n, 4))
    A[:, 0::2] = uv[..., 0:1] * P[None, :, 2] - P[None, :, 0]
    A[:, 1::2] = uv[..., 1:2] * P[None, :, 2] - P[None, :, 1]
    _, _, vt = np.linalg.svd(A)
    Xh = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = np.where(np.abs(Xh[:, 3:4]) < 1e-12, np.nan, Xh[:, :3] / Xh[:, 3:4])
    R = np.stack([cam.R for cam in cameras])  # (n, 3, 3)
    t = np.stack([cam.t for cam in cameras])  # (n, 3)
    K = np.stack([cam.K for cam in cameras])  # (n, 3, 3)

    def res_jac(X: FloatArray, uv: FloatArray) -> tuple[FloatArray, FloatArray]:
        Xc = np.einsum("cij,pj->pci", R, X) + t[None]  # (N, n, 3)
        z = np.where(np.abs(Xc[..., 2]) > 1e-9, Xc[..., 2], 1e-9)
        x, y = Xc[..., 0] / z, Xc[..., 1] / z
        r = np.empty((len(X), n, 2))
        r[..., 0] = K[:, 0, 0] * x + K[:, 0, 1] * y + K[:, 0, 2] - uv[..., 0]
        r[..., 1] = K[:, 1, 1] * y + K[:, 1, 2] - uv[..., 1]
        # d(u, v) / d(camera point) (N, n, 2, 3), then through R in one product
        iz = 1 / z
        D = np.zeros((len(X), n, 2, 3))
        D[..., 0, 0] = K[:, 0, 0] * iz
        D[..., 0, 1] = K[:, 0, 1] * iz
        D[..., 0, 2] = K[:, 0, 0] * (-x * iz) + K[:, 0, 1] * (-y * iz)
        D[..., 1, 1] = K[:, 1, 1] * iz
        D[..., 1, 2] = K[:, 1, 1] * (-y * iz)
        J = np.einsum("pcak,ckj->pcaj", D, R)
        return r.reshape(len(X), 2 * n), J.reshape(len(X), 2 * n, 3)

    r, J = res_jac(X, uv)
    cost = np.einsum("pk,pk->p", r, r)
    it = np.zeros(N, int)
    active = np.all(np.isfinite(X), axis=1)
    eye = 1e-12 * np.eye(3)
    for k in range(1, max_iterations + 1):
        idx = np.nonzero(active)[0]
        if len(idx) == 0:
            break
        it[idx] = k
        Ja, ra = J[idx], r[idx]
        JTJ = np.einsum("pki,pkj->pij", Ja, Ja) + eye
        step = -np.linalg.solve(JTJ, np.einsum("pki,pk->pi", Ja, ra)[..., None])[..., 0]
        Xn = X[idx] + step
        rn, Jn = res_jac(Xn, uv[idx])
        cn = np.einsum("pk,pk->p", rn, rn)
        better = ~(cn > cost[idx])  # no progress: keep the better point and stop
        up = idx[better]
        X[up], r[up], J[up], cost[up] = Xn[better], rn[better], Jn[better], cn[better]
        done = ~better | (np.linalg.norm(step, axis=1) < 1e-9)
        active[idx[done]] = False
    res = np.hypot(r[:, 0::2], r[:, 1::2])
    rms = np.sqrt(np.mean(res**2, axis=1))
    return [Triangulation(X[i].copy(), res[i].copy(), float(rms[i]), int(it[i])) for i in range(N)]
