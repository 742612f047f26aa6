"""Epipolar geometry and triangulation: invariants on random rigs (with distortion)."""

from __future__ import annotations

import numpy as np
import pytest

from vision.camera import Camera, Rig, look_at
from vision.epipolar import epipolar_lines, fundamental, line_distances
from vision.errors import VisionError
from vision.triangulate import triangulate, triangulate_dlt, triangulate_many


def _random_rig(rng: np.random.Generator, n: int, distortion: bool) -> Rig:
    cams = []
    for k in range(n):
        centre = rng.uniform([-0.3, -0.1, -0.2], [0.3, 0.1, 0.2])
        target = np.array([0.0, 1.0, 0.0]) + rng.uniform(-0.1, 0.1, 3)
        c = look_at(f"c{k}", centre, target, f=rng.uniform(600, 900))
        if distortion:
            d = [rng.uniform(-0.2, 0.1), rng.uniform(-0.05, 0.05), 1e-3, -1e-3, 0.0]
            c = Camera(c.name, c.width, c.height, c.K, c.R, c.t, d)
        cams.append(c)
    return Rig(tuple(cams))


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.array([0.0, 1.0, 0.0]) + rng.uniform(-0.2, 0.2, size=(n, 3))


@pytest.mark.parametrize("seed", range(5))
def test_fundamental_epipolar_constraint(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rig = _random_rig(rng, 2, distortion=True)
    a, b = rig.cameras
    X = _points(rng, 50)
    ua = a.undistort_pixels(a.project(X))
    ub = b.undistort_pixels(b.project(X))
    F = fundamental(a, b)
    lines = epipolar_lines(F, ua)
    d_true = np.abs((lines * np.hstack([ub, np.ones((50, 1))])).sum(1))
    assert d_true.max() < 1e-6  # [px]
    # a wrong correspondence is far from the line (the constraint discriminates)
    d_wrong = line_distances(lines, ub[::-1])[np.arange(50), np.arange(50)]
    assert np.median(d_wrong) > 1.0
    # F is the transpose the other way round
    assert np.allclose(fundamental(b, a), F.T / np.linalg.norm(F), atol=1e-9) or np.allclose(
        fundamental(b, a), -F.T / np.linalg.norm(F), atol=1e-9
    )


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("distortion", [False, True])
def test_project_triangulate_round_trip(n: int, distortion: bool) -> None:
    rng = np.random.default_rng(100 + n)
    rig = _random_rig(rng, n, distortion)
    for X in _points(rng, 20):
        uv = np.array([c.project(X[None])[0] for c in rig.cameras])
        tri = triangulate(list(rig.cameras), uv)
        assert np.linalg.norm(tri.position - X) < 1e-7
        assert tri.rms_px < 1e-5
        assert np.linalg.norm(triangulate_dlt(list(rig.cameras), uv) - X) < 1e-6


def test_refinement_lowers_reprojection_error_under_noise() -> None:
    rng = np.random.default_rng(7)
    rig = _random_rig(rng, 3, distortion=False)
    cams = list(rig.cameras)
    worse = 0
    for X in _points(rng, 40):
        uv = np.array([c.project(X[None])[0] for c in cams]) + rng.normal(0, 0.7, (3, 2))
        Xd = triangulate_dlt(cams, uv)
        rd = np.hypot(*(np.array([c.project(Xd[None])[0] for c in cams]) - uv).T)
        tri = triangulate(cams, uv)
        assert tri.residuals_px.shape == (3,)
        worse += tri.rms_px > np.sqrt(np.mean(rd**2)) + 1e-9
        assert np.linalg.norm(tri.position - X) < 0.03  # 0.7 px noise, ~0.1-0.5 m baselines at ~1 m
    assert worse == 0


def test_triangulate_bad_input() -> None:
    c = look_at("a", [0, 0, 0], [0, 1, 0])
    with pytest.raises(VisionError, match="at least two"):
        triangulate([c], [[1.0, 2.0]])
    with pytest.raises(VisionError, match="pixel"):
        triangulate([c, c], [[1.0, 2.0]])


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("distortion", [False, True])
def test_triangulate_many_equals_triangulate(n: int, distortion: bool) -> None:
    rng = np.random.default_rng(200 + n)
    cams = list(_random_rig(rng, n, distortion).cameras)
    X = _points(rng, 30)
    uv = np.stack([c.project(X) for c in cams], axis=1) + rng.normal(0, 0.7, (30, n, 2))
    many = triangulate_many(cams, uv)
    assert len(many) == 30 and triangulate_many(cams, uv[:0]) == []
    # the same steps summed in another order: at convergence a last step of ~1e-11 m can be
    # taken by one and refused by the other (the cost then differs by rounding only)
    for tri, pix in zip(many, uv, strict=True):
        one = triangulate(cams, pix)
        assert np.linalg.norm(tri.position - one.position) < 1e-9
        assert np.allclose(tri.residuals_px, one.residuals_px, atol=1e-6)
        assert abs(tri.rms_px - one.rms_px) < 1e-6
        assert abs(tri.iterations - one.iterations) <= 1
