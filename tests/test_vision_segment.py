"""Segmentation on real photos (measured floors) and on synthetic renders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vision.errors import VisionError
from vision.segment import (
    LitchiParams,
    SplitParams,
    _components,
    fill_holes,
    long_axis,
    normalize_illumination,
    regions_from_mask,
    rose_mask,
    segment,
    segment_litchi,
    segment_litchi_views,
    segment_rose,
    split_in_two,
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
    # issue 3 target: >= 90 % of the red boxes hold a region centroid (measured 92.2 %)
    assert real_scores[0] >= 0.90


def test_red_fruit_precision_target_on_real_photos(real_scores: tuple[float, float]) -> None:
    # issue 3 target: >= 90 % of the regions lie in a fruit box (measured 91.9 %; 84.9 % before
    # the disc split and the darkness test; a plain HSV threshold reaches 70 %)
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


@pytest.mark.parametrize("sep", [1.0, 1.2])
def test_litchi_splits_overlapping_fruit(sep: float) -> None:
    # two red discs of radius 24 px whose centres are only 1.0 / 1.2 radii apart: the neck is
    # too shallow for the erosion split, the disc cover separates them
    img = np.full((240, 320, 3), (40, 110, 40), np.uint8)
    centres = [(130, 120), (130 + round(sep * 24), 120)]
    for c in centres:
        cv2.circle(img, c, 24, (40, 40, 200), -1)
    cv2.circle(img, (250, 60), 20, (40, 40, 200), -1)  # a lone fruit stays whole
    eroded = segment_litchi(img, LitchiParams(split_by_discs=False, hough=False))
    assert len(eroded.regions) == 2
    seg = segment_litchi(img, LitchiParams(hough=False))
    assert len(seg.regions) == 3
    c = seg.centroids
    # a part's centroid moves away from the overlap (~3 px here); within 0.2 radii
    for cx, cy in [*centres, (250, 60)]:
        assert np.linalg.norm(c - (cx, cy), axis=1).min() < 0.2 * 24


def test_litchi_fills_a_highlight_inside_a_fruit() -> None:
    # a large red fruit with a white specular highlight in its middle: left open, the hole makes
    # the disc split cut the fruit into wedges around it; filled (an option), one region
    img = np.full((240, 320, 3), (40, 110, 40), np.uint8)
    cv2.circle(img, (160, 120), 50, (40, 40, 200), -1)
    cv2.circle(img, (160, 120), 10, (200, 230, 240), -1)
    seg = segment_litchi(img, LitchiParams(hough=False, hole_max_frac=0.1))
    assert len(seg.regions) == 1
    assert np.allclose(seg.regions[0].centroid, (160, 120), atol=1.0)
    wedges = segment_litchi(img, LitchiParams(hough=False))  # the default leaves holes open
    assert len(wedges.regions) >= 3


def test_fill_holes_keeps_large_holes_open() -> None:
    m = np.zeros((120, 240), np.uint8)
    cv2.circle(m, (60, 60), 40, 255, -1)
    cv2.circle(m, (60, 60), 8, 0, -1)  # 4 % of the disc: filled
    cv2.circle(m, (180, 60), 40, 255, -1)
    cv2.circle(m, (180, 60), 30, 0, -1)  # 56 %: a ring of fruit around a gap stays open
    out = fill_holes(m, 0.1)
    assert out[60, 60] == 255 and out[60, 180] == 0
    assert np.array_equal(out[:, 120:], m[:, 120:])
    assert np.array_equal(fill_holes(m, 0.0), m)


def test_litchi_views_share_one_colour_model() -> None:
    rng = np.random.default_rng(5)
    scene = make_scene(rng, "litchi", n_blooms=8, n_leaves=20, lighting="day", min_separation=1.6)
    cams = line_rig(2)
    views = [render(scene, cam, rng).image for cam in cams]
    segs = segment_litchi_views(views)
    assert len(segs) == 2 and all(len(s.regions) >= 4 for s in segs)
    # the same image twice: the same regions in both (one colour model, deterministic)
    a, b = segment_litchi_views([views[0], views[0]])
    assert np.array_equal(a.centroids, b.centroids)
    # the working resolution is half the image's; regions come back at full resolution
    for r in segs[0].regions:
        x0, y0, x1, y1 = r.bbox
        assert r.mask.shape == (y1 - y0, x1 - x0) and int(r.mask.sum()) == r.area
        assert 0 <= x0 < x1 <= views[0].shape[1] and 0 <= y0 < y1 <= views[0].shape[0]


def test_litchi_drops_dark_red_specks() -> None:
    # a bright red fruit and a dim red speck that the illumination normalisation lifts
    img = np.full((240, 320, 3), (30, 90, 30), np.uint8)
    img[:, 200:] = (4, 6, 4)  # a dark background on the right
    cv2.circle(img, (90, 120), 24, (40, 40, 200), -1)
    cv2.circle(img, (260, 120), 10, (5, 5, 22), -1)  # red, but 9x darker
    kept = segment_litchi(img, LitchiParams(hough=False))
    assert len(kept.regions) == 1 and abs(kept.regions[0].centroid[0] - 90) < 2
    both = segment_litchi(img, LitchiParams(hough=False, min_rel_brightness=0.0))
    assert len(both.regions) == 2


def test_illumination_normalisation_evens_brightness() -> None:
    img = np.full((240, 320, 3), (60, 60, 200), np.uint8)
    img[:, 160:] //= 4  # the right half in shadow
    out = normalize_illumination(img)
    left, right = out[:, 40:120].mean(), out[:, 200:280].mean()
    assert abs(left - right) / left < 0.25
    assert abs(float(img[:, 40:120].mean()) - float(img[:, 200:280].mean())) / img.mean() > 0.9


def test_components_from_contours_equal_the_labelling_of_the_whole_mask() -> None:
    # blobs inside holes of others, diagonal-only contacts, pixels on the border
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = (rng.random((60, 80)) < 0.45).astype(np.uint8) * 255
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
        m[20:40, 20:40] = 255
        m[24:36, 24:36] = 0
        m[28:31, 28:31] = 255
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        got = _components(m)
        assert len(got) == n - 1
        # each component once, with its box and its pixels; in raster order of first pixels
        firsts = []
        for x, y, crop in got:
            h, w = crop.shape
            j = int(lab[y : y + h, x : x + w][crop > 0][0])
            assert [x, y, w, h] == stats[j, :4].tolist()
            assert np.array_equal(crop > 0, lab[y : y + h, x : x + w] == j)
            ys, xs = np.nonzero(lab == j)
            firsts.append((int(ys[0]), int(xs[0])))
        assert firsts == sorted(firsts) and len(set(firsts)) == n - 1


def test_the_long_axis_of_a_region_follows_its_outline() -> None:
    for angle in (0.0, 30.0, 90.0, 135.0):
        m = np.zeros((120, 120), np.uint8)
        cv2.ellipse(m, (60, 60), (40, 15), angle, 0, 360, 255, -1)
        (r,) = regions_from_mask(m, SplitParams(min_area_px=10))
        a = np.deg2rad(angle)  # OpenCV's angle turns from +u towards +v
        assert abs(abs(float(long_axis(r) @ [np.cos(a), np.sin(a)])) - 1.0) < 1e-3


def test_bad_input() -> None:
    with pytest.raises(VisionError, match="unknown crop"):
        segment(np.zeros((10, 10, 3), np.uint8), "tulip")
    with pytest.raises(VisionError, match="BGR"):
        segment_rose(np.zeros((10, 10), np.uint8))


def test_a_rose_region_keeps_the_colour_thresholds_own_outline() -> None:
    """The closing that joins a bloom's petals also fills a notch in its outline; the region's
    outline mask is the threshold's own pixels: the notch stays out of it, the rest of the
    region is in, and the halves of a split keep their share of it."""
    im = np.full((480, 640, 3), (230, 200, 170), np.uint8)  # sky
    cv2.circle(im, (320, 240), 25, (120, 60, 220), -1)  # a pink bloom
    im[236:244, 338:346] = (230, 200, 170)  # a notch 8 px deep in its right edge
    r = segment_rose(im).regions[0]
    assert r.outline is not None and r.outline.shape == r.mask.shape
    assert not (r.outline & ~r.mask).any()
    x0, y0 = r.bbox[:2]
    assert r.mask[240 - y0, 340 - x0] and not r.outline[240 - y0, 340 - x0]  # closed, not own
    assert r.area - 80 <= np.count_nonzero(r.outline) < r.area
    halves = split_in_two(r)
    assert halves is not None
    for h in halves:
        assert h.outline is not None
        hx, hy = h.bbox[0] - x0, h.bbox[1] - y0
        own = r.outline[hy : hy + h.mask.shape[0], hx : hx + h.mask.shape[1]]
        assert np.array_equal(h.outline, h.mask & own)
