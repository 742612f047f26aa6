"""Camera model and rig.json: validation, projection round trips, serialisation."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vision import Camera, Rig, VisionError, look_at


def _cam(dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)) -> Camera:
    c = look_at("left", (0.1, -1.0, 0.5), (0.0, 0.0, 0.6))
    return Camera(c.name, c.width, c.height, c.K, c.R, c.t, np.array(dist))


def test_project_matches_opencv_with_distortion() -> None:
    cam = _cam((-0.12, 0.03, 0.001, -0.0005, 0.002))
    rng = np.random.default_rng(0)
    X = rng.uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 0.9], size=(50, 3))
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(X), ref[:, 0, :], atol=1e-9)


def test_back_project_round_trip_with_distortion() -> None:
    cam = _cam((-0.12, 0.03, 0.001, -0.0005, 0.002))
    rng = np.random.default_rng(1)
    X = rng.uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 0.9], size=(40, 3))
    uv = cam.project(X)
    o, d = cam.back_project(uv)
    # every world point lies on its ray
    v = X - o
    perp = v - (v @ d.T).diagonal()[:, None] * d
    assert np.max(np.linalg.norm(perp, axis=1)) < 1e-9
    np.testing.assert_allclose(cam.back_project_depth(uv, cam.depth(X)), X, atol=1e-9)


def test_centre_and_behind_camera() -> None:
    cam = _cam()
    np.testing.assert_allclose(cam.centre, [0.1, -1.0, 0.5], atol=1e-12)
    behind = cam.centre - 2 * (np.array([0.0, 0.0, 0.6]) - cam.centre)
    assert np.all(np.isnan(cam.project(behind[None])))


@pytest.mark.parametrize("clockwise", [True, False])
def test_a_turned_camera_sees_the_turned_image(clockwise: bool) -> None:
    cam = _cam()
    cam = Camera(cam.name, 640, 480, np.array([[800.0, 0, 330.2], [0, 790.0, 235.7], [0, 0, 1]]),
                 cam.R, cam.t)  # fmt: skip
    rng = np.random.default_rng(2)
    X = rng.uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 0.9], size=(30, 3))
    uv, turned = cam.project(X), cam.turned(clockwise)
    assert (turned.width, turned.height) == (480, 640)
    # where cv2.rotate takes each pixel
    img = np.zeros((480, 640), np.uint8)
    img[200, 100] = 255
    code = cv2.ROTATE_90_CLOCKWISE if clockwise else cv2.ROTATE_90_COUNTERCLOCKWISE
    (v,), (u,) = np.nonzero(cv2.rotate(img, code))
    expect = (479 - 200, 100) if clockwise else (200, 639 - 100)
    assert (int(u), int(v)) == expect
    moved = np.stack([479 - uv[:, 1], uv[:, 0]] if clockwise else [uv[:, 1], 639 - uv[:, 0]], 1)
    np.testing.assert_allclose(turned.project(X), moved, atol=1e-9)
    # turning back is the camera itself
    back = turned.turned(not clockwise)
    np.testing.assert_allclose(back.K, cam.K, atol=1e-12)
    np.testing.assert_allclose(back.R, cam.R, atol=1e-12)
    with pytest.raises(VisionError, match="distortion"):
        _cam((0.1, 0.0, 0.0, 0.0, 0.0)).turned()


@pytest.mark.parametrize(
    ("field", "value", "msg"),
    [
        ("K", np.zeros((3, 3)), "K"),
        ("R", np.diag([1.0, 1.0, 2.0]), "R"),
        ("R", np.diag([1.0, 1.0, -1.0]), "R"),
        ("t", np.zeros(2), "t"),
        ("width", 0, "width"),
    ],
)
def test_validation_names_camera_and_field(field: str, value: object, msg: str) -> None:
    d = _cam().to_dict()
    d[field] = value.tolist() if isinstance(value, np.ndarray) else value
    with pytest.raises(VisionError, match=rf"'left'.*{msg}"):
        Camera.from_dict(d)


def test_rig_json_round_trip(tmp_path: Path) -> None:
    left = _cam()
    right = look_at("right", (0.2, -1.0, 0.5), (0.1, 0.0, 0.6))
    rig = Rig((left, right))
    path = tmp_path / "rig.json"
    rig.save(path)
    d = json.loads(path.read_text())
    assert set(d) == {"cameras"}
    assert set(d["cameras"][0]) == {"name", "width", "height", "K", "R", "t", "dist"}
    back = Rig.load(path)
    assert back.names == ("left", "right")
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.t, b.t)
    # dist is optional
    del d["cameras"][1]["dist"]
    assert not Rig.from_dict(d).cameras[1].has_distortion


def test_rig_errors(tmp_path: Path) -> None:
    with pytest.raises(VisionError, match="cannot read rig"):
        Rig.load(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(VisionError, match="not valid JSON"):
        Rig.load(tmp_path / "bad.json")
    d = _cam().to_dict()
    del d["K"]
    with pytest.raises(VisionError, match=r"missing key.*K"):
        Rig.from_dict({"cameras": [d]})
    with pytest.raises(VisionError, match="duplicate"):
        Rig((_cam(), _cam()))
    with pytest.raises(VisionError, match="640x480"):
        Rig((_cam(),)).check_images([np.zeros((10, 10, 3), np.uint8)])
    with pytest.raises(VisionError, match="2 image"):
        Rig((_cam(),)).check_images([np.zeros((480, 640, 3), np.uint8)] * 2)
