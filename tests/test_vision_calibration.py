"""Zhang calibration recovers a known rig from synthetic checkerboard views; rectification."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.calibration import Board, calibrate_rig, compare_rigs, find_corners, stereo_rectify
from vision.camera import Camera, Rig, look_at
from vision.errors import VisionError

S = 40  # texture pixels per square


def _texture(board: Board) -> np.ndarray:
    nx, ny = board.cols + 1, board.rows + 1
    tex = np.full(((ny + 2) * S, (nx + 2) * S), 255, np.uint8)
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                tex[(j + 1) * S : (j + 2) * S, (i + 1) * S : (i + 2) * S] = 20
    return tex


_IDEAL: dict[str, np.ndarray] = {}


def _ideal_pixels(cam: Camera) -> np.ndarray:
    """(H, W, 2) ideal (undistorted) pixel of every measured pixel centre (cached)."""
    if cam.name not in _IDEAL:
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height))
        pts = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(pts, cam.K.copy(), cam.dist.copy(), P=cam.K.copy())
        _IDEAL[cam.name] = ideal.reshape(cam.height, cam.width, 2)
    return _IDEAL[cam.name]


def _view(
    cam: Camera, board: Board, R_b: np.ndarray, t_b: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Image (with the camera's distortion) of the board at x_world = R_b @ [x, y, 0] + t_b."""
    M = cam.R @ R_b
    H_metric = cam.K @ np.column_stack([M[:, 0], M[:, 1], cam.R @ t_b + cam.t])
    k = board.square_m / S
    o = 2 * S - 0.5  # texture coordinate of inner corner (0, 0)
    A = np.array([[k, 0, -o * k], [0, k, -o * k], [0, 0, 1.0]])
    Hinv = np.linalg.inv(H_metric @ A)  # ideal pixel -> texture pixel
    ideal = _ideal_pixels(cam)
    h = np.concatenate([ideal, np.ones((*ideal.shape[:2], 1))], axis=2) @ Hinv.T
    mx = (h[..., 0] / h[..., 2]).astype(np.float32)
    my = (h[..., 1] / h[..., 2]).astype(np.float32)
    tex = cv2.GaussianBlur(_texture(board), (0, 0), 0.8)  # a little optical blur (anti-alias)
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    img = img.astype(np.float32) + rng.normal(0, 2.0, img.shape)
    return cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _true_rig() -> Rig:
    a = look_at("left", [-0.05, 0, 0], [-0.05, 1, 0], f=800)
    b0 = look_at("right", [0.05, 0, 0], [0.06, 1, 0.01], f=790)
    b = Camera("right", 640, 480, b0.K + np.array([[0, 0, 3.0], [0, 0, -2.0], [0, 0, 0]]),
               b0.R, b0.t, [-0.05, 0.01, 0, 0, 0])  # fmt: skip
    return Rig((a, b))


@pytest.fixture(scope="module")
def calibrated() -> tuple[Rig, object]:
    rng = np.random.default_rng(0)
    rig = _true_rig()
    board = Board(9, 6, 0.025)
    views = []
    for _ in range(18):
        d = rng.uniform(0.45, 0.7)
        rot = Rotation.from_euler("xyz", rng.uniform([-30, -30, -20], [30, 30, 20]), degrees=True)
        base = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # board x = world x, y = world -z
        R_b = base @ rot.as_matrix()
        centre = np.array([rng.uniform(-0.05, 0.05), d, rng.uniform(-0.04, 0.04)])
        t_b = centre - R_b @ np.array([4 * 0.025, 2.5 * 0.025, 0])
        views.append([_view(c, board, R_b, t_b, rng) for c in rig.cameras])
    res = calibrate_rig(views, board, rig.names, anchor=rig[0], fix_k3=True)
    return rig, res


def test_calibration_recovers_intrinsics_and_baseline(calibrated: tuple[Rig, object]) -> None:
    true, res = calibrated
    # measured: 18/18 views, RMS 0.05 px, focal 0.1-0.2 px, principal point 0.5-0.7 px,
    # baseline +0.02 mm, position 0.16 mm, rotation 0.008 deg
    assert min(res.views_used) >= 16  # type: ignore[attr-defined]
    assert max(res.rms_px) < 0.15  # type: ignore[attr-defined]
    assert res.stereo_rms_px[0] < 0.15  # type: ignore[attr-defined]
    diffs = compare_rigs(res.rig, true)  # type: ignore[attr-defined]
    for d in diffs:
        assert d.focal_px < 1.0  # of ~800 px
        assert d.principal_px < 1.5
    assert abs(diffs[1].baseline_mm) < 0.2  # of 100 mm
    assert diffs[1].position_mm < 0.6
    assert diffs[1].rotation_deg < 0.05
    assert abs(res.rig[1].dist[0] - (-0.05)) < 0.02  # type: ignore[attr-defined]


def test_compare_rigs_detects_a_wrong_baseline() -> None:
    true = _true_rig()
    moved = Camera("right", 640, 480, true[1].K, true[1].R, true[1].t + np.array([-0.002, 0, 0]))
    d = compare_rigs(Rig((true[0], moved)), true)[1]
    assert abs(d.baseline_mm - 2.0) < 0.05 and d.rotation_deg < 1e-6


def test_rectification_makes_epipolar_lines_rows() -> None:
    rig = _true_rig()
    a, b = rig.cameras
    rect = stereo_rectify(a, b)
    X = np.array([[0.1, 0.8, 0.05], [-0.1, 1.1, -0.1], [0.0, 0.6, 0.1]])
    ya, yb = [], []
    for cam, R, P, out in ((a, rect.R1, rect.P1, ya), (b, rect.R2, rect.P2, yb)):
        uv = cam.project(X).reshape(-1, 1, 2)
        r = cv2.undistortPoints(uv, cam.K.copy(), cam.dist.copy(), R=R, P=P).reshape(-1, 2)
        out.extend(r[:, 1])
    assert np.allclose(ya, yb, atol=1e-3)
    assert abs(abs(rect.P2[0, 3] / rect.P2[0, 0]) - 0.1) < 0.003  # baseline [m]


def test_board_not_found_gives_clear_error() -> None:
    blank = np.full((480, 640, 3), 128, np.uint8)
    assert find_corners(blank, Board()) is None
    with pytest.raises(VisionError, match="found the board in 0 view"):
        calibrate_rig([[blank, blank]] * 3, Board(), ["l", "r"])
