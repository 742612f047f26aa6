"""Segmentation on real photos (measured floors) and on synthetic renders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vision.errors import VisionError
from vision.segment import (
    normalize_illumination,
    rose_mask,
    segment,
    segment_litchi,
    segment_rose,
)
from vision.synthetic import line_rig, make_scene, render

# 24 real photos with boxes (CC BY 4.0, credit in its README.txt), kept with the tests so that
# they run on any machine.
REALDATA = Path(__file__).resolve().parent / "fixtures" / "tomato_plant_factory"


def _inside(c: np.ndarray, b: list[float]) -> bool:
    return b[0] <= c[0] <= b[2] and b[1] <= c[1] <= b[3]


@pytest.fixture(scope="module")
def real_scores() -> tuple[float, float]:
    """Red-box recall and region precision of segment_litchi over the 24 annotated photos."""
    ann = json.loads((REALDATA / "annotations.json").read_text())["images"]
    boxes = hit = regions = inside = 0
    for rec in ann:
        img = cv2.imread(str(REALDATA / rec["file"]))
        assert img is not None
        cents = segment_litchi(img).centroids
        red = [o["bbox"] for o in rec["objects"] if o["class"] == "red"]
        every = [o["bbox"] for o in rec["objects"]]
        boxes += len(red)
        hit += sum(any(_inside(c, b) for c in cents) for b in red)
        regions += len(cents)
        inside += sum(any(_inside(c, b) for b in every) for c in cents)
    return hit / boxes, inside / regions


def test_red_fruit_recall_on_real_photos(real_scores: tuple[float, float]) -> None:
    # issue 3 target: >= 90 % of the red boxes hold a region centroid (measured 90.5 %)
    assert real_scores[0] >= 0.90


def test_red_fruit_precision_floor_on_real_photos(real_scores: tuple[float, float]) -> None:
    # measured 84.9 %; a plain HSV threshold reaches 82 % (issue 3)
    assert real_scores[1] >= 0.84


@pytest.mark.xfail(strict=True, reason="target not met: precision measured 84.9 % (docs/vision.md)")
def test_red_fruit_precision_target_on_real_photos(real_scores: tuple[float, float]) -> None:
    assert real_scores[1] >= 0.90


@pytest.mark.parametrize("lighting", ["day", "low"])
@pytest.mark.parametrize("crop", ["rose", "litchi"])
def test_segmentation_finds_rendered_blooms(crop: str, lighting: str) -> None:
    rng = np.random.default_rng(11)
    scene = make_scene(rng, crop, n_blooms=10, n_leaves=25, lighting=lighting, min_separation=1.6)
    cam = line_rig(1)[0]
    view = render(scene, cam, rng)
    seg = segment(view.image, crop)
    centres = cam.project(np.array([b.centre for b in scene.blooms]))
    radius = np.array([cam.K[0, 0] * b.radius / cam.depth(b.centre[None])[0] for b in scene.blooms])
    visible = (view.visible_fraction >= 0.7) & cam.in_image(centres, margin=20)
    c = seg.centroids
    d = np.linalg.norm(centres[:, None] - c[None], axis=2)
    found = (d.min(axis=1) < 0.5 * radius) & visible
    assert found.sum() >= 0.8 * visible.sum()
    # no region far from every bloom (leaves, twigs, background are not blooms)
    assert (d.min(axis=0) < 1.2 * radius.max()).mean() >= 0.9


def test_rose_splits_touching_blooms() -> None:
    img = np.full((200, 300, 3), (40, 120, 40), np.uint8)  # green leaves
    for cx in (110, 178):  # two pink discs of radius 36 px overlapping by 4 px
        cv2.circle(img, (cx, 100), 36, (180, 80, 230), -1)
    seg = segment_rose(img)
    assert len(seg.regions) == 2
    xs = sorted(float(r.centroid[0]) for r in seg.regions)
    assert abs(xs[0] - 110) < 3 and abs(xs[1] - 178) < 3
    # an opening removes isolated pink noise
    noisy = img.copy()
    noisy[10, 10] = (180, 80, 230)
    assert rose_mask(noisy)[10, 10] == 0


def test_illumination_normalisation_evens_brightness() -> None:
    img = np.full((240, 320, 3), (60, 60, 200), np.uint8)
    img[:, 160:] //= 4  # the right half in shadow
    out = normalize_illumination(img)
    left, right = out[:, 40:120].mean(), out[:, 200:280].mean()
    assert abs(left - right) / left < 0.25
    assert abs(float(img[:, 40:120].mean()) - float(img[:, 200:280].mean())) / img.mean() > 0.9


def test_bad_input() -> None:
    with pytest.raises(VisionError, match="unknown crop"):
        segment(np.zeros((10, 10, 3), np.uint8), "tulip")
    with pytest.raises(VisionError, match="BGR"):
        segment_rose(np.zeros((10, 10), np.uint8))
