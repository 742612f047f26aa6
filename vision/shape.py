"""Bloom centre from the visible part of its outline (a bloom cut by the image border).

A rose bloom seen from the side is an ellipse-like silhouette whose long axis is the bloom's
diameter (measured on the rendered scenes: width 1.97 r median, 1.88..2.08 r for 90 %; height
0.87..1.35 r): its centre is the ellipse's centre. When the image border cuts the bloom, the
region's centroid lies on the visible part, up to ~0.6 r from the centre. `fit_bloom` fits an
ellipse to the outline points that belong to the bloom's own outline only -- not those on the
image border, nor those next to another region (a touching bloom) -- with the semi-major axis
bounded by the bloom radius prior at the bloom's depth, and says whether the fit determines
the centre (enough of the outline seen around the centre, small residuals).

Pure numpy / OpenCV / scipy: no camera model beyond the pixel size of the bloom.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision.camera import FloatArray
from vision.segment import Region, U8Array


@dataclass(frozen=True)
class BloomFitParams:
    """Ellipse fit of a bloom's visible outline.

    Attributes:
        radius_m: Bloom radius prior (min, max) [m]: the semi-major axis at the bloom's depth.
        radius_slack: The prior's bounds are widened by this fraction (the depth of a cut bloom
            is itself uncertain by a few per cent).
        aspect: Bounds of minor / major semi-axis (side-on ~0.45..0.68; 1 = seen from above).
        border_px: Outline points this close to the image border are not the bloom's [px].
        concave_px: Outline points more than this inside the region's convex hull are not the
            bloom's (an occluder's concave edge); 0 = off. Measured on rose_default 0-7 / 8-15
            (border-cut fits only): 2 px -> recall 88.1 / 84.9 % (-1 bloom each), precision
            98.4 / 95.7 %, mean error 4.56 / 4.64 mm (from 89.6 / 86.3 %, 100 / 95.8 %, 4.74 /
            4.98 mm); 3 px -> 88.1 / 86.3 %, 100 / 95.8 %, 4.56 / 4.95 mm. With
            `PipelineParams.fit_below_solidity` = 0.95 and 2 px: 4.29 / 4.37 mm.
        min_points: Fewer usable outline points: no fit.
        max_points: More are subsampled evenly to this many (speed).
        iterations: Levenberg-Marquardt iterations (at most) per start.
        min_coverage: The usable points must span at least this fraction of the 12 angular
            sectors around the fitted centre (the centre is determined from several sides).
        max_rms_px: Robust RMS of the inlier residuals above this: no fit [px].
        max_centre_std_px: The centre's standard deviation from the fit's Jacobian above this
            fraction of the semi-major axis: no fit (ill-conditioned).
    """

    radius_m: tuple[float, float] = (0.025, 0.035)
    radius_slack: float = 0.1
    aspect: tuple[float, float] = (0.35, 1.0)
    border_px: float = 1.0
    concave_px: float = 0.0
    min_points: int = 12
    max_points: int = 48
    iterations: int = 15
    min_coverage: float = 0.5
    max_rms_px: float = 1.5
    max_centre_std_px: float = 0.3


@dataclass(frozen=True)
class BloomFit:
    """A fitted ellipse: centre (2,) [px], semi-axes a >= b [px], angle [rad], fit quality."""

    centre: FloatArray
    a: float
    b: float
    angle: float
    rms_px: float
    coverage: float
    centre_std_px: float
    ok: bool


def outline_points(
    r: Region,
    width: int,
    height: int,
    foreground: U8Array | None = None,
    border_px: float = 1.0,
    concave_px: float = 0.0,
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """A region's outline pixels (N, 2) (u, v) [px], and which are the bloom's own outline.

    Not its own: pixels within `border_px` of the image border, pixels more than `concave_px`
    inside the region's convex hull (when > 0; a concavity: an occluder's outline bites into
    the bloom), and pixels next to foreground that is not this region (`foreground`: the
    full-image uint8 mask of all regions; a touching bloom split off this one).
    """
    m = np.pad(r.mask.astype(np.uint8), 1)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2)), np.zeros(0, bool)
    c = max(contours, key=len).reshape(-1, 2).astype(np.float64)
    pts = c + np.array(r.bbox[:2], float) - 1.0
    own = (
        (pts[:, 0] >= border_px)
        & (pts[:, 0] <= width - 1 - border_px)
        & (pts[:, 1] >= border_px)
        & (pts[:, 1] <= height - 1 - border_px)
    )
    if concave_px > 0:  # concavities (an occluder's outline bites into the bloom)
        hull = cv2.convexHull(c.astype(np.int32))
        filled = np.zeros(m.shape, np.uint8)
        cv2.fillConvexPoly(filled, hull, 1)
        e = 2 * int(np.ceil(concave_px)) + 1
        inner = np.asarray(cv2.erode(filled, np.ones((e, e), np.uint8)))
        ci = c.astype(int)
        own &= inner[ci[:, 1], ci[:, 0]] == 0
    if foreground is not None:
        x0, y0, x1, y1 = r.bbox
        X0, Y0 = max(0, x0 - 2), max(0, y0 - 2)
        X1, Y1 = min(width, x1 + 2), min(height, y1 + 2)
        others = (foreground[Y0:Y1, X0:X1] > 0).astype(np.uint8)
        others[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0][r.mask] = 0
        near = cv2.dilate(others, np.ones((5, 5), np.uint8))
        ij = pts.astype(int)
        hit = near[ij[:, 1] - Y0, ij[:, 0] - X0] > 0
        own &= ~hit
    return pts, own


# Small systems are solved with OpenCV, not numpy.linalg: numpy's LAPACK (OpenBLAS) starts its
# thread pool for them, and on a loaded machine its spinning threads doubled the pipeline's
# median wall time (measured: 37 ms vs 21 ms with OPENBLAS_NUM_THREADS=1).
def _solve(A: FloatArray, b: FloatArray) -> FloatArray:
    ok, x = cv2.solve(A, b.reshape(-1, 1), flags=cv2.DECOMP_LU)
    if not ok:
        ok, x = cv2.solve(A, b.reshape(-1, 1), flags=cv2.DECOMP_SVD)
    return np.asarray(x, dtype=np.float64).ravel()


def _inverse(A: FloatArray) -> FloatArray:
    ret, inv = cv2.invert(A, flags=cv2.DECOMP_LU)
    if ret == 0:
        raise ValueError("singular")
    return np.asarray(inv, dtype=np.float64)


def _residuals(x: FloatArray, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Ray distances (..., N) of points to ellipses x (..., 5) = (cx, cy, a, b / a, angle), and
    their Jacobians (..., N, 5).

    Along the ray from the centre at angle phi in the ellipse's frame the ellipse lies at
    R(phi) = a k / sqrt(k^2 cos^2 phi + sin^2 phi) (k = b / a); the residual is |p - c| - R.
    """
    cx, cy, a, k, th = np.moveaxis(x, -1, 0)[..., None]
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    s = np.maximum(np.hypot(dx, dy), 1e-9)
    ux, uy = dx / s, dy / s
    ct, st = np.cos(th), np.sin(th)
    cos, sin = ct * ux + st * uy, ct * uy - st * ux
    ig = 1.0 / np.sqrt(k * k * cos * cos + sin * sin)
    ig3 = ig * ig * ig
    dR = -a * k * (1.0 - k * k) * sin * cos * ig3  # dR / dphi (= d residual / d angle)
    dRs = dR / s
    J = np.empty((*dx.shape, 5))
    J[..., 0] = -ux - dRs * uy
    J[..., 1] = -uy + dRs * ux
    J[..., 2] = -k * ig
    J[..., 3] = -a * sin * sin * ig3
    J[..., 4] = dR
    return np.asarray(s + a * J[..., 2]), J


_EYE5 = np.eye(5)


def _robust_cost(r: FloatArray) -> FloatArray:
    """Soft-L1 cost (scale 1 px) per start of residuals (S, N)."""
    return np.asarray(np.sum(2.0 * (np.sqrt(1.0 + r * r) - 1.0), axis=-1))


def _lm(
    x: FloatArray,
    pts: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    iterations: int,
    p_tol: float = 0.05,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Bounded Levenberg-Marquardt with a soft-L1 loss (scale 1 px) by reweighting, run on
    several starts x (S, 5) at once (one numpy pass per iteration for all of them), with the
    residuals' analytic Jacobian.

    Returns the parameters (S, 5), residuals (S, N), Jacobians (S, N, 5) and robust costs (S,).
    """
    S = x.shape[0]
    lam = np.full(S, 1e-2)
    r, J = _residuals(x, pts)
    c = _robust_cost(r)
    active = np.ones(S, bool)
    for it in range(iterations):
        Jw = J * (1.0 / np.sqrt(1.0 + r * r))[..., None]
        A = np.einsum("sni,snj->sij", Jw, J)  # (not BLAS: its thread pool, see _solve)
        g = np.einsum("sni,sn->si", Jw, r)
        A += (lam[:, None] * (A.diagonal(axis1=1, axis2=2) + 1e-9))[:, None] * _EYE5
        step = np.empty((S, 5))
        for i in range(S):
            step[i] = _solve(A[i], -g[i])
        xn = np.clip(x + step, lo, hi)
        rn, Jn = _residuals(xn, pts)
        cn = _robust_cost(rn)
        better = (cn < c) & active
        if better.any():
            x[better], r[better], J[better] = xn[better], rn[better], Jn[better]
        small = (np.abs(step[:, :3]).max(axis=1) < p_tol) | (c - cn < 1e-3 * c)
        c = np.where(better, cn, c)
        lam = np.where(better, np.maximum(lam * 0.2, 1e-7), lam * 10.0)
        active &= ~(better & small) & (lam < 1e6)
        # done when every start has converged, or (after a few steps) the best one has
        if not active.any() or (it >= 4 and not active[int(np.argmin(c))]):
            break
    return x, r, J, c


def _algebraic_ellipse(pts: FloatArray) -> FloatArray | None:
    """Least-squares conic A x^2 + B xy + C y^2 + D x + E y = 1 (points centred and scaled)
    as (cx, cy, a, b / a, angle), or None when it is not an ellipse."""
    m = pts.mean(axis=0)
    sc = float(np.abs(pts - m).max()) or 1.0
    x, y = ((pts - m) / sc).T
    D = np.stack([x * x, x * y, y * y, x, y], axis=1)
    A, B, C, Dx, Ey = _solve(D.T @ D, D.sum(axis=0))
    det = 4 * A * C - B * B
    if det <= 1e-12:
        return None
    x0 = (B * Ey - 2 * C * Dx) / det
    y0 = (B * Dx - 2 * A * Ey) / det
    f = 1 + A * x0 * x0 + B * x0 * y0 + C * y0 * y0  # value at the centre, moved to the right
    M = np.array([[A, B / 2], [B / 2, C]]) / f
    # eigenvalues of the symmetric 2x2 M; the smaller one is the long axis
    tr, dt = M[0, 0] + M[1, 1], M[0, 0] * M[1, 1] - M[0, 1] ** 2
    disc = np.sqrt(max(0.0, 0.25 * tr * tr - dt))
    w0, w1 = 0.5 * tr - disc, 0.5 * tr + disc
    if w0 <= 0:
        return None
    a, b = 1 / np.sqrt(w0), 1 / np.sqrt(w1)
    th = float(np.arctan2(w0 - M[0, 0], M[0, 1])) if abs(M[0, 1]) > 1e-15 else (
        0.0 if M[0, 0] <= M[1, 1] else 0.5 * np.pi
    )  # fmt: skip
    return np.array([m[0] + sc * x0, m[1] + sc * y0, sc * a, b / a, th])


def fit_ellipse(
    pts: FloatArray,
    a_range: tuple[float, float],
    p: BloomFitParams,
    guess: FloatArray,
    start: BloomFit | None = None,
) -> BloomFit | None:
    """Bounded robust ellipse fit to outline points (N, 2); None when too few points.

    Starts: the algebraic conic fit, and either `start` (the same bloom's fit in another camera,
    moved to `guess`) or the long axis across / along the rows at `guess`.
    """
    if len(pts) < p.min_points:
        return None
    if len(pts) > p.max_points:  # evenly along the outline: same fit, fewer residuals
        pts = pts[np.linspace(0, len(pts) - 1, p.max_points).round().astype(int)]
    a_lo, a_hi = a_range
    k_lo, k_hi = p.aspect
    a0 = 0.5 * (a_lo + a_hi)
    lo = np.array([-np.inf, -np.inf, a_lo, k_lo, -2 * np.pi])
    hi = np.array([np.inf, np.inf, a_hi, k_hi, 2 * np.pi])
    # one start near the answer: the other camera's fit, else the algebraic conic fit; the
    # generic starts (long axis across / along the rows) when there is neither or the fit from
    # it is not well-conditioned
    generic = np.array([[guess[0], guess[1], a0, 0.6, th0] for th0 in (0.0, 0.5 * np.pi)])
    if start is not None:
        first = np.array([[guess[0], guess[1], start.a, start.b / start.a, start.angle]])
    else:
        alg = _algebraic_ellipse(pts)
        first = generic if alg is None else alg[None]
    fit = _finish(pts, *_best(_lm(np.clip(first, lo, hi), pts, lo, hi, p.iterations)), p)
    if fit.ok or first is generic or fit.rms_px <= p.max_rms_px:
        return fit  # (a good fit to too little of the outline: another start will not help)
    again = _finish(pts, *_best(_lm(np.clip(generic, lo, hi), pts, lo, hi, p.iterations)), p)
    return again if again.ok or again.rms_px < fit.rms_px else fit


def _best(
    res: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    xs, rs, Js, cs = res
    i = int(np.argmin(cs))
    return xs[i], rs[i], Js[i]


def _finish(
    pts: FloatArray, x: FloatArray, r: FloatArray, J: FloatArray, p: BloomFitParams
) -> BloomFit:
    """The fit's quality: inlier RMS, angular coverage, centre standard deviation."""
    inl = np.abs(r) < 3.0
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else np.inf
    # coverage: angular sectors around the centre holding inlier points
    ang = np.arctan2(pts[inl, 1] - x[1], pts[inl, 0] - x[0])
    sectors = np.floor((ang + np.pi) / (2 * np.pi) * 12).astype(int) % 12
    coverage = np.count_nonzero(np.bincount(sectors, minlength=12)) / 12.0
    Ji = J[inl] if inl.sum() > 5 else J
    std = np.inf  # no inliers (rms inf) or a singular normal matrix: the centre is not determined
    try:
        if np.isfinite(rms):
            cov = _inverse(Ji.T @ Ji + 1e-9 * np.eye(5)) * max(rms, 0.5) ** 2
            std = float(np.sqrt(max(0.0, cov[0, 0]) + max(0.0, cov[1, 1])))
    except ValueError:
        pass
    a = float(x[2])
    ok = rms <= p.max_rms_px and coverage >= p.min_coverage and std <= p.max_centre_std_px * a
    return BloomFit(
        np.array([x[0], x[1]]), a, float(x[2] * x[3]), float(x[4]), rms, coverage, std, bool(ok)
    )


def fit_bloom(
    r: Region,
    width: int,
    height: int,
    focal_px: float,
    depth_m: float,
    foreground: U8Array | None = None,
    p: BloomFitParams | None = None,
    start: tuple[BloomFit, FloatArray] | None = None,
) -> BloomFit | None:
    """Fit the bloom ellipse of a region at a depth; None when too few own outline points.

    `start`: the same bloom's fit in another camera and where its centre lies in this image
    (one start near the answer instead of two generic ones).
    """
    p = p or BloomFitParams()
    pts, own = outline_points(r, width, height, foreground, p.border_px, p.concave_px)
    s = focal_px / depth_m
    a_range = (
        p.radius_m[0] * s * (1.0 - p.radius_slack),
        p.radius_m[1] * s * (1.0 + p.radius_slack),
    )
    if start is not None:
        return fit_ellipse(pts[own], a_range, p, start[1], start[0])
    return fit_ellipse(pts[own], a_range, p, np.asarray(r.centroid, float))
