"""Bloom centre from the visible outline: a bloom cut by the image border or by a touching one."""

from __future__ import annotations

import numpy as np

from vision.match import Match
from vision.pipeline import PipelineParams, centre_cut_bloom
from vision.segment import Region, Segmentation
from vision.shape import BloomFitParams, _residuals, fit_bloom
from vision.synthetic import line_rig

W, H, F = 640, 480, 800.0


def _ellipse_region(
    centre: tuple[float, float], a: float, b: float, keep: np.ndarray | None = None
) -> tuple[Region, np.ndarray]:
    """A side-on bloom (long axis along the rows) clipped to the image, and its full mask."""
    yy, xx = np.mgrid[0:H, 0:W]
    full = ((xx - centre[0]) / a) ** 2 + ((yy - centre[1]) / b) ** 2 <= 1.0
    m = full & (keep if keep is not None else True)
    ys, xs = np.nonzero(m)
    x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
    r = Region(np.array([xs.mean(), ys.mean()]), (x0, y0, x1, y1), int(m.sum()),
               m[y0:y1, x0:x1].copy(), float(np.sqrt(m.sum() / np.pi)))  # fmt: skip
    return r, full


def test_ellipse_residuals_and_their_jacobian() -> None:
    """Points on the ellipse have zero residual, a point 3 px outside along the long axis 3 px,
    and the analytic Jacobian the fit uses equals central differences."""
    x = np.array([[320.0, 240.0, 40.0, 0.55, 0.3], [300.0, 250.0, 25.0, 0.9, -1.2]])
    t = np.linspace(0.0, 2 * np.pi, 17)[:-1]
    cx, cy, a, k, th = x[0]
    u, v = a * np.cos(t), k * a * np.sin(t)  # in the ellipse's frame
    on = np.stack([cx + u * np.cos(th) - v * np.sin(th), cy + u * np.sin(th) + v * np.cos(th)], 1)
    out = np.array([[cx + (a + 3.0) * np.cos(th), cy + (a + 3.0) * np.sin(th)]])
    pts = np.vstack([on, out, [[310.0, 262.0], [355.0, 231.0]]])
    r, J = _residuals(x, pts)
    assert np.allclose(r[0, :16], 0.0, atol=1e-9)
    assert abs(r[0, 16] - 3.0) < 1e-9
    h = 1e-6
    num = np.stack(
        [
            (_residuals(x + h * e, pts)[0] - _residuals(x - h * e, pts)[0]) / (2 * h)
            for e in np.eye(5)
        ],
        axis=-1,
    )
    assert np.allclose(J, num, atol=1e-6)


def test_border_cut_bloom_centre_recovered() -> None:
    # 30 mm bloom at 0.8 m: a = 30 px, b = 0.55 a; its centre on the bottom row (half in view)
    z, a = 0.8, 0.03 * F / 0.8
    c = (300.3, H - 1.0)
    r, _ = _ellipse_region(c, a, 0.55 * a)
    assert np.linalg.norm(r.centroid - c) > 5.0  # the centroid lies on the visible half
    fit = fit_bloom(r, W, H, F, z)
    assert fit is not None and fit.ok
    assert np.linalg.norm(fit.centre - c) < 1.5
    # cut at the left border as well (a corner, 47 % in view): within 2 px
    c2 = (20.0, H - 1.0)
    r2, _ = _ellipse_region(c2, a, 0.55 * a)
    fit2 = fit_bloom(r2, W, H, F, z)
    assert fit2 is not None and fit2.ok
    assert np.linalg.norm(fit2.centre - c2) < 2.0 and np.linalg.norm(r2.centroid - c2) > 7.0
    # deeper in the corner (35 % in view, a quarter of the outline): not determined
    r3, _ = _ellipse_region((8.0, H - 1.0), a, 0.55 * a)
    fit3 = fit_bloom(r3, W, H, F, z)
    assert fit3 is None or not fit3.ok


def test_only_a_cap_in_view_is_ill_conditioned() -> None:
    z, a = 0.8, 0.03 * F / 0.8
    r, _ = _ellipse_region((300.0, H - 1 + 0.8 * 0.55 * a), a, 0.55 * a)  # a thin cap
    fit = fit_bloom(r, W, H, F, z)
    assert fit is None or not fit.ok


def test_outline_along_a_touching_bloom_is_not_used() -> None:
    z, a = 0.8, 0.03 * F / 0.8
    c = (320.0, 240.0)
    yy, xx = np.mgrid[0:H, 0:W]
    other = ((xx - 355.0) / 22.0) ** 2 + ((yy - 232.0) / 22.0) ** 2 <= 1.0  # a bloom in front
    r, full = _ellipse_region(c, a, 0.55 * a, keep=~other)
    fg = ((full | other) * 255).astype(np.uint8)
    fit = fit_bloom(r, W, H, F, z, fg)
    assert fit is not None and fit.ok
    assert np.linalg.norm(fit.centre - c) < 1.5
    assert np.linalg.norm(r.centroid - c) > 4.0


def test_pipeline_recentres_a_border_cut_target() -> None:
    rig = line_rig(2, 0.1, f=F, width=W, height=H)
    # a bloom at 0.8 m whose centre projects 5 px above the bottom row in both cameras
    X = rig[0].back_project_depth(np.array([[330.0, H - 1 - 5.0]]), 0.8)[0]
    segs, pix = [], []
    a = 0.03 * F / 0.8
    for cam in rig.cameras:
        uv = cam.project(X[None])[0]
        r, full = _ellipse_region((float(uv[0]), float(uv[1])), a, 0.55 * a)
        segs.append(Segmentation((r,), (full * 255).astype(np.uint8)))
        # the matcher's pixels: a's centroid and its correspondence in b at the true depth
        pix.append(r.centroid if not pix else cam.project(
            rig[0].back_project_depth(segs[0].regions[0].centroid[None], 0.8))[0])  # fmt: skip
    m = Match((0, 1), (0, 0), np.array(pix), 1.0)
    depths = np.array([0.8, 0.8])
    keep, pos = centre_cut_bloom(segs, rig, m, depths, PipelineParams(max_border_frac=1.0))
    assert keep and pos is not None
    assert np.linalg.norm(pos - X) < 0.002  # 2 mm; the centroid is ~4 mm off
    assert np.linalg.norm(rig[0].back_project_depth(pix[:1], 0.8)[0] - X) > 0.004
    # a bloom fully inside the image is left as triangulated
    r_in, full_in = _ellipse_region((330.0, 240.0), a, 0.55 * a)
    segs_in = [Segmentation((r_in,), (full_in * 255).astype(np.uint8))] * 2
    assert centre_cut_bloom(segs_in, rig, m, depths, PipelineParams()) == (True, None)


def test_occluded_bloom_recentred_when_asked() -> None:
    # a leaf in front hides the right end of a bloom inside the image
    rig = line_rig(2, 0.1, f=F, width=W, height=H)
    X = rig[0].back_project_depth(np.array([[300.0, 240.0]]), 0.8)[0]
    a = 0.03 * F / 0.8
    yy, xx = np.mgrid[0:H, 0:W]
    segs, pix = [], []
    for cam in rig.cameras:
        uv = cam.project(X[None])[0]
        leaf = np.hypot(xx - uv[0] - 0.9 * a, yy - uv[1] + 4.0) < 0.5 * a  # a round leaf
        r, full = _ellipse_region((float(uv[0]), float(uv[1])), a, 0.55 * a, keep=~leaf)
        segs.append(Segmentation((r,), ((full & ~leaf) * 255).astype(np.uint8)))
        pix.append(
            cam.project(rig[0].back_project_depth(segs[0].regions[0].centroid[None], 0.8))[0]
        )
    m = Match((0, 1), (0, 0), np.array(pix), 1.0)
    depths = np.array([0.8, 0.8])
    assert centre_cut_bloom(segs, rig, m, depths, PipelineParams()) == (True, None)  # off
    pp = PipelineParams(fit_below_solidity=0.95, bloom_fit=BloomFitParams(concave_px=2.0))
    keep, pos = centre_cut_bloom(segs, rig, m, depths, pp)
    assert keep and pos is not None
    off = np.linalg.norm(rig[0].back_project_depth(segs[0].regions[0].centroid[None], 0.8)[0] - X)
    assert off > 0.003 and np.linalg.norm(pos - X) < 0.5 * off
