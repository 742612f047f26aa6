"""The stem follower and its line triangulation, on drawn stereo views of a tilted bloom."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.camera import Rig
from vision.match import region_at
from vision.segment import segment_rose
from vision.stem import StemAxis, StemLine, follow_stem, stem_axis
from vision.synthetic import line_rig

SKY = (235, 200, 170)  # BGR
PINK = (150, 60, 230)
GREEN = (40, 110, 60)
HEAD_R = 0.03
STEM_R = 0.0025


SHIFT = 4  # sub-pixel drawing: fixed-point coordinates with 4 fractional bits


def _fixed(uv: np.ndarray) -> tuple[int, int]:
    return (round(float(uv[0]) * 2**SHIFT), round(float(uv[1]) * 2**SHIFT))


def _draw(rig: Rig, centre: np.ndarray, axis: np.ndarray, cane: bool) -> list[np.ndarray]:
    """Each camera's view: a pink head, its green stem along `axis`, maybe a crossing cane."""
    images = []
    for cam in rig.cameras:
        img = np.full((cam.height, cam.width, 3), SKY, np.uint8)
        f = float(cam.K[0, 0])
        top = centre - 0.4 * HEAD_R * axis
        bottom = centre - 0.12 * axis
        (a, b) = cam.project(np.array([top, bottom]))
        width = max(1, round(2 * STEM_R * f / float(cam.depth(bottom[None])[0])))
        cv2.line(img, _fixed(a), _fixed(b), GREEN, width, cv2.LINE_8, SHIFT)
        if cane:
            ends = centre + np.array([[-0.08, 0.05, -0.03], [0.06, 0.05, -0.09]])
            p, q = cam.project(ends)
            cv2.line(img, _fixed(p), _fixed(q), GREEN, 7, cv2.LINE_8, SHIFT)
        (u, v) = cam.project(centre[None])[0]
        r = HEAD_R * f / float(cam.depth(centre[None])[0])
        cv2.ellipse(img, (round(u), round(v)), (round(r), round(0.6 * r)), 0, 0, 360, PINK, -1)
        images.append(img)
    return images


def _axis(
    rig: Rig, images: list[np.ndarray], centre: np.ndarray
) -> tuple[list[tuple[int, StemLine]], StemAxis | None]:
    lines: list[tuple[int, StemLine]] = []
    for c, (cam, img) in enumerate(zip(rig.cameras, images, strict=True)):
        seg = segment_rose(img)
        px = cam.project(centre[None])[0]
        k = region_at(seg, px)
        assert k >= 0
        line = follow_stem(
            img, seg.regions[k], px, float(cam.K[0, 0]) / float(cam.depth(centre[None])[0])
        )
        if line is not None:
            lines.append((c, line))
    return lines, stem_axis(rig, lines, centre) if len(lines) >= 2 else None


@pytest.mark.parametrize("cane", [False, True])
def test_a_tilted_stem_is_triangulated_along_its_axis(cane: bool) -> None:
    rig = line_rig(2, baseline=0.1)
    centre = np.array([0.02, 0.9, 0.03])
    # Tilted 25 degrees, mostly towards the cameras: the depth a stereo pair sees worst.
    tilt = np.deg2rad(25.0)
    axis = np.array([0.3 * np.sin(tilt), -np.sin(tilt), np.cos(tilt)])
    axis /= np.linalg.norm(axis)
    lines, found = _axis(rig, _draw(rig, centre, axis, cane), centre)
    assert len(lines) == 2 and found is not None
    angle = np.degrees(np.arccos(abs(float(found.direction @ axis))))
    assert angle < 3.0  # a crossing cane hides rows of the stem and shares edges in others
    cut = centre - 0.055 * axis
    assert np.linalg.norm(found.point - 0.055 * found.direction - cut) < 0.002
    # Straight below the head would put the cut ~23 mm off, most of it in depth.
    assert np.linalg.norm(centre - [0.0, 0.0, 0.055] - cut) > 0.02


def test_no_stem_no_axis() -> None:
    rig = line_rig(2, baseline=0.1)
    centre = np.array([0.0, 0.9, 0.0])
    images = _draw(rig, centre, np.array([0.0, 0.0, 1.0]), cane=False)
    for img in images:  # paint the stem over with sky
        img[img[:, :, 1] == GREEN[1]] = SKY
    lines, found = _axis(rig, images, centre)
    assert lines == [] and found is None


def test_another_stem_beside_the_head_is_refused() -> None:
    """Two views' lines of a stem that does not continue the head's axis give no axis."""
    rig = line_rig(2, baseline=0.1)
    centre = np.array([0.0, 0.9, 0.0])
    images = _draw(rig, centre, np.array([0.0, 0.0, 1.0]), cane=False)
    lines, found = _axis(rig, images, centre)
    assert found is not None
    assert stem_axis(rig, lines, centre + np.array([0.0, -0.03, 0.0])) is None
