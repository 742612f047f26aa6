"""The three matchers on synthetic detections (discs at projected points, with pixel noise)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from vision.camera import Rig
from vision.errors import VisionError
from vision.match import (
    AlignParams,
    EdgeParams,
    Match,
    MultiMatchParams,
    edge_pixel,
    epipolar_direction,
    match_multi,
    match_ncc,
    match_rose,
    refine_match,
    silhouette_ends,
)
from vision.pipeline import (
    CENTRE_BEHIND_M,
    CLOSE_AT_PX_PER_M,
    CLOSE_MIN_TARGETS,
    MIN_AGREEMENT,
    SPLIT_AREA_RATIO,
    PipelineParams,
    border_pixels,
    closing_for,
    localize,
    plausible_match,
    run_pipeline,
)
from vision.segment import (
    Region,
    RoseParams,
    Segmentation,
    cut_region,
    segment_rose,
    split_in_two,
)
from vision.synthetic import Leaf, Scene, Sphere, hsv_to_bgr, line_rig, make_scene, render_rig
from vision.target import Target


def _disc(centre: np.ndarray, radius: float) -> Region:
    r = int(np.ceil(radius)) + 1
    cu, cv = round(float(centre[0])), round(float(centre[1]))
    yy, xx = np.mgrid[cv - r : cv + r + 1, cu - r : cu + r + 1]
    mask = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius**2
    return Region(np.asarray(centre, float), (cu - r, cv - r, cu + r + 1, cv + r + 1),
                  int(mask.sum()), mask, float(radius))  # fmt: skip


def _segs(
    rig: Rig,
    X: np.ndarray,
    rng: np.random.Generator,
    noise_px: float,
    radius_m: float = 0.03,
    drop: dict[int, set[int]] | None = None,
) -> list[Segmentation]:
    """Per camera, one disc region per visible point (order shuffled); point ids in .area order."""
    segs = []
    for c, cam in enumerate(rig.cameras):
        uv = cam.project(X)
        z = cam.depth(X)
        regs = []
        for k in rng.permutation(len(X)):
            if drop and k in drop.get(c, set()):
                continue
            rpx = cam.K[0, 0] * radius_m / z[k]
            regs.append(_disc(uv[k] + rng.normal(0, noise_px, 2), rpx))
        segs.append(Segmentation(tuple(regs), np.zeros((cam.height, cam.width), np.uint8)))
    return segs


def _point_of(rig: Rig, X: np.ndarray, cam: int, uv: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(rig[cam].project(X) - uv, axis=1)))


def _spread_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points 0.7..1.2 m in front of the rig, 12 cm apart, on distinct image rows (unambiguous)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array([rng.uniform(-0.3, 0.3), rng.uniform(0.7, 1.2), rng.uniform(-0.2, 0.2)])
        # image rows (f = 800 px) at least 30 px apart: no two on one epipolar line
        if all(
            np.linalg.norm(p - q) > 0.12 and 800 * abs(p[2] / p[1] - q[2] / q[1]) > 30 for q in pts
        ):
            pts.append(p)
    return np.array(pts)


def _check_correct(rig: Rig, X: np.ndarray, matches: list) -> int:
    """Number of matches whose pixels all belong to one point; asserts none mixes points."""
    for m in matches:
        ids = {_point_of(rig, X, c, uv) for c, uv in zip(m.cameras, m.pixels, strict=True)}
        assert len(ids) == 1, f"match {m.cameras} mixes points {ids}"
    return len(matches)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("matcher", [match_rose, match_multi])
def test_stereo_matchers_recover_all_pairs(seed: int, matcher: object) -> None:
    rng = np.random.default_rng(seed)
    rig = line_rig(2, 0.1)
    X = _spread_points(rng, 8)
    segs = _segs(rig, X, rng, noise_px=0.3)
    matches = matcher(rig, segs, None)  # type: ignore[operator]
    assert _check_correct(rig, X, matches) == len(X)


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_multi_matches_use_every_camera(n: int) -> None:
    rng = np.random.default_rng(10 + n)
    rig = line_rig(n, 0.08, rows=2 if n >= 4 else 1)
    X = _spread_points(rng, 8)
    matches = match_multi(rig, _segs(rig, X, rng, noise_px=0.3), None)
    assert _check_correct(rig, X, matches) == len(X)
    assert all(len(m.cameras) == n for m in matches)


def test_multi_exactly_one_candidate_rule_and_more_cameras_find_more() -> None:
    # Two blooms side by side at the same height and depth: in a horizontal pair each lies on
    # the other's epipolar line within the working depth, so no camera has exactly one
    # candidate and nothing may be matched.
    X = np.array([[0.0, 1.0, 0.0], [0.06, 1.0, 0.0]])
    rng = np.random.default_rng(0)
    pair = line_rig(2, 0.1)
    assert match_multi(pair, _segs(pair, X, rng, 0.1), None) == []
    # A third camera above the pair disambiguates: both are found, correctly.
    grid = line_rig(4, 0.1, rows=2)
    three = grid.subset([0, 1, 2])
    m3 = match_multi(three, _segs(three, X, rng, 0.1), None)
    assert _check_correct(three, X, m3) == 2


def test_multi_keeps_greatest_consistent_subset() -> None:
    rng = np.random.default_rng(3)
    rig = line_rig(4, 0.1, rows=2)
    X = _spread_points(rng, 5)
    segs = _segs(rig, X, rng, 0.2)
    # camera 3 sees point 0 displaced 25 px across its epipolar lines: it must be left out
    regs = list(segs[3].regions)
    k = (
        _point_of(rig, X, 3, np.array([r.centroid for r in regs])[0:0].reshape(0, 2))
        if False
        else None
    )
    del k
    uv0 = rig[3].project(X[:1])[0]
    j = int(np.argmin([np.linalg.norm(r.centroid - uv0) for r in regs]))
    regs[j] = _disc(regs[j].centroid + np.array([0.0, 25.0]), regs[j].radius)
    segs[3] = Segmentation(tuple(regs), segs[3].foreground)
    matches = match_multi(rig, segs, None, MultiMatchParams(d_px=2.0, d_radius_frac=0.0))
    for m in matches:
        ids = {
            _point_of(rig, X, c, uv) for c, uv in zip(m.cameras, m.pixels, strict=True) if c != 3
        }
        assert len(ids) == 1
    m0 = [m for m in matches if _point_of(rig, X, m.cameras[0], m.pixels[0]) == 0]
    assert len(m0) == 1 and m0[0].cameras == (0, 1, 2)
    assert sum(len(m.cameras) == 4 for m in matches) == len(X) - 1


def _occlude(r: Region, keep: np.ndarray) -> Region:
    cut = r.mask & keep
    ys, xs = np.nonzero(cut)
    c = np.array([xs.mean() + r.bbox[0], ys.mean() + r.bbox[1]])
    return Region(c, r.bbox, int(cut.sum()), cut, r.radius)


def test_alignment_recovers_disparity_of_partly_hidden_disc() -> None:
    # In camera b a leaf hides the lower left of the disc: b's centroid moves right by 3 px;
    # silhouette alignment along the (horizontal) epipolar line removes most of that bias
    # (measured: 0.81 px left, the overlap's slope at the true shift is not zero).
    rig = line_rig(2, 0.1)
    X = np.array([[0.0, 0.9, 0.0]])
    segs = _segs(rig, X, np.random.default_rng(0), 0.0)
    rb = segs[1].regions[0]
    h, w = rb.mask.shape
    yy, xx = np.mgrid[0:h, 0:w]
    segs[1] = Segmentation((_occlude(rb, ~((xx < 0.4 * w) & (yy > 0.5 * h))),), segs[1].foreground)
    m = match_rose(rig, segs, None)
    assert len(m) == 1
    true_b = rig[1].project(X)[0]
    centroid_err = abs(m[0].pixels[1, 0] - true_b[0])
    assert centroid_err > 2.0  # centroid disparity: biased
    refined = refine_match(rig, segs, m[0])
    aligned_err = abs(refined.pixels[1, 0] - true_b[0])
    assert aligned_err < 0.4 * centroid_err and aligned_err < 1.0
    assert refined.agreement < 0.97


def test_alignment_flags_one_sided_occlusion() -> None:
    # A leaf hides the whole right 40 % in b: the silhouettes no longer pin the disparity
    # (a plateau); the aligned pixel is no worse than the centroid and the agreement drops.
    rig = line_rig(2, 0.1)
    X = np.array([[0.0, 0.9, 0.0]])
    segs = _segs(rig, X, np.random.default_rng(0), 0.0)
    rb = segs[1].regions[0]
    h, w = rb.mask.shape
    _, xx = np.mgrid[0:h, 0:w]
    segs[1] = Segmentation((_occlude(rb, xx < 0.6 * w),), segs[1].foreground)
    m = match_rose(rig, segs, None)[0]
    refined = refine_match(rig, segs, m)
    true_u = rig[1].project(X)[0, 0]
    assert abs(refined.pixels[1, 0] - true_u) <= abs(m.pixels[1, 0] - true_u)
    assert refined.agreement < 0.85
    full = refine_match(rig, _segs(rig, X, np.random.default_rng(0), 0.0), m)
    assert full.agreement > 0.99


@pytest.mark.parametrize("crop", ["rose", "litchi"])
def test_ncc_matcher_on_rendered_spheres(crop: str) -> None:
    rng = np.random.default_rng(5)
    scene = make_scene(rng, crop, n_blooms=8, n_leaves=10)
    rig = line_rig(2, 0.1)
    views = render_rig(scene, rig, rng)
    from vision.segment import SEGMENTERS

    segs = [SEGMENTERS[crop](v.image) for v in views]
    matches = match_ncc(rig, segs, [v.image for v in views])
    centres = np.array([b.centre for b in scene.blooms])
    good = 0
    for m in matches:
        ids = {_point_of(rig, centres, c, uv) for c, uv in zip(m.cameras, m.pixels, strict=True)}
        good += len(ids) == 1
    assert len(matches) >= 5
    assert good >= len(matches) - 1


def test_localize_on_synthetic_litchi_scene() -> None:
    rng = np.random.default_rng(2)
    scene = make_scene(rng, "litchi", n_blooms=15)
    rig = line_rig(2, 0.1)
    views = render_rig(scene, rig, rng)
    targets = localize([v.image for v in views], rig, "litchi")
    centres = np.array([b.centre for b in scene.blooms])
    seen = (np.array([v.visible_fraction for v in views]) >= 0.5).sum(0) >= 2
    err = np.array([np.linalg.norm(centres - t.position, axis=1).min() for t in targets])
    true = err <= 0.025
    found = {int(np.argmin(np.linalg.norm(centres - t.position, axis=1))) for t in targets}
    # measured on this seed: see docs/vision.md for the figures over many scenes
    assert true.mean() >= 0.85
    assert len(found & set(np.flatnonzero(seen))) >= 0.8 * seen.sum()
    assert np.mean(err[true]) < 0.010
    for t in targets:
        assert t.position.shape == (3,) and t.pixels.shape == (len(t.cameras), 2)
        assert t.reprojection_error_px < 4.0


def test_edges_recover_disparity_behind_a_nearer_occluder() -> None:
    # A stem nearer than the bloom hides the bloom's left part; between the views it moves
    # 6 px farther than the bloom (it is nearer), so the left end of the silhouette moves with
    # the stem. Silhouette alignment mixes the stem's disparity in; the line-by-line ends keep
    # the bloom's (the right ends are the bloom's own outline).
    rig = line_rig(2, 0.1)
    X = np.array([[0.0, 0.9, 0.0]])
    segs = _segs(rig, X, np.random.default_rng(0), 0.0)
    cut = []
    for c, extra in ((0, 0.0), (1, 6.0)):
        r = segs[c].regions[0]
        h, w = r.mask.shape
        _, xx = np.mgrid[0:h, 0:w]
        edge = r.centroid[0] - r.bbox[0] - 0.3 * r.radius - extra  # stem's right edge
        cut.append(Segmentation((_occlude(r, xx > edge),), segs[c].foreground))
    m = match_rose(rig, cut, None)
    assert len(m) == 1
    true_b = rig[0].back_project_depth(m[0].pixels[:1], rig[0].depth(X))
    true_u = rig[1].project(true_b)[0, 0]
    aligned = refine_match(rig, cut, m[0], AlignParams(edges=False))
    edged = refine_match(rig, cut, m[0])
    assert abs(aligned.pixels[1, 0] - true_u) > 1.0  # biased towards the stem's disparity
    assert abs(edged.pixels[1, 0] - true_u) < 0.35
    # unoccluded: the ends agree with the alignment
    full = edge_pixel(rig[0], rig[1], segs[0].regions[0], segs[1].regions[0])
    assert full is not None
    assert abs(full[0] - rig[1].project(X)[0, 0]) < 0.25


def test_ends_that_agree_with_the_centroids_are_averaged_with_them() -> None:
    """Where both sides' ends give a disparity within `centroid_blend_px` of the centroids',
    the pixel is the mean of the two estimates; farther apart, the ends' alone."""
    rig = line_rig(2, 0.1)
    segs = _segs(rig, np.array([[0.0, 0.9, 0.0]]), np.random.default_rng(0), 0.0)
    ra, rb = segs[0].regions[0], segs[1].regions[0]
    off = EdgeParams(centroid_blend_px=0.0)
    for shift, blended in ((0.6, True), (-0.8, True), (1.5, False)):
        # b's centroid moved along the line, as its moments would be by a ragged outline
        moved = replace(rb, centroid=rb.centroid + np.array([shift, 0.0]))
        alone = edge_pixel(rig[0], rig[1], ra, moved, off)
        pixel = edge_pixel(rig[0], rig[1], ra, moved)
        assert alone is not None and pixel is not None
        assert abs(alone[0] - rb.centroid[0]) < 0.25  # the ends follow the masks, not the centroid
        want = 0.5 * (alone[0] + moved.centroid[0]) if blended else alone[0]
        assert pixel[0] == pytest.approx(want, abs=1e-6)
        assert pixel[1] == pytest.approx(alone[1], abs=1e-9)


def test_each_estimate_that_agrees_with_the_ends_lowers_the_error() -> None:
    """On synthetic rose scenes (leaves in front, sensor noise), the ends' disparity alone, then
    averaged with the centroids' where they agree, then moved towards the alignment's peak
    near it: the mean error of the targets falls at each step, with the same targets found."""
    rig = line_rig(2, 0.1)
    steps = (
        EdgeParams(centroid_blend_px=0.0, align_blend_px=0.0),
        EdgeParams(align_blend_px=0.0),
        EdgeParams(),
    )
    errors: list[list[float]] = [[] for _ in steps]
    for seed in range(12):
        rng = np.random.default_rng(seed)
        scene = make_scene(rng, "rose")
        images = [v.image for v in render_rig(scene, rig, rng)]
        centres = np.array([b.centre for b in scene.blooms])
        for errs, ends in zip(errors, steps, strict=True):
            for t in run_pipeline(images, rig, "rose", params=PipelineParams(ends=ends)).targets:
                d = float(np.linalg.norm(centres - t.position, axis=1).min())
                if d < 0.025:
                    errs.append(d)
    assert len({len(e) for e in errors}) == 1 and len(errors[0]) > 60
    means = [float(np.mean(e)) for e in errors]  # (measured 6.04, 5.89, 5.84 mm)
    assert means[0] > means[1] > means[2], means


def test_plausibility_rejects_merged_and_border_cut_regions() -> None:
    rig = line_rig(2, 0.1)
    cam = rig[0]
    f = cam.K[0, 0]
    z = np.array([0.9, 0.9])
    p = PipelineParams(max_size_m=0.05, max_border_frac=1.0)

    def check(region: Region) -> bool:
        segs = [Segmentation((region,), np.zeros((cam.height, cam.width), np.uint8))] * 2
        m = Match((0, 1), (0, 0), np.zeros((2, 2)), 1.0)
        return plausible_match(segs, rig, m, z, p)

    centre = np.array([cam.width / 2, cam.height / 2])
    one = _disc(centre, 0.03 * f / 0.9)  # a 3 cm radius bloom at 0.9 m: sqrt(area) 5.3 cm
    assert check(_disc(centre, 0.025 * f / 0.9))
    assert not check(one)  # two blooms merged into one region look like this
    # a bloom whose lower half lies below the image: its outline runs along the border
    low = _disc(np.array([centre[0], cam.height - 1.0]), 0.02 * f / 0.9)
    x0, y0, x1, y1 = low.bbox
    keep = np.arange(y0, y1)[:, None] < cam.height
    cut = _occlude(low, np.broadcast_to(keep, low.mask.shape))
    rows = np.arange(y0, y1) < cam.height
    cut = Region(cut.centroid, (x0, y0, x1, cam.height), int(cut.mask[rows].sum()),
                 cut.mask[rows], cut.radius)  # fmt: skip
    assert border_pixels(cut, cam.width, cam.height) > 0.0
    assert not check(cut)
    assert check(_disc(np.array([centre[0], cam.height - 40.0]), 0.02 * f / 0.9))


def test_a_region_splits_in_two_at_its_waist() -> None:
    a, b = np.array([200.0, 150.0]), np.array([236.0, 162.0])  # discs of 24 px, 38 px apart
    both = _disc(a, 24.0)
    other = _disc(b, 24.0)
    x0, y0 = min(both.bbox[0], other.bbox[0]), min(both.bbox[1], other.bbox[1])
    x1, y1 = max(both.bbox[2], other.bbox[2]), max(both.bbox[3], other.bbox[3])
    yy, xx = np.mgrid[y0:y1, x0:x1]
    mask = (np.hypot(xx - a[0], yy - a[1]) <= 24) | (np.hypot(xx - b[0], yy - b[1]) <= 24)
    merged = Region(np.zeros(2), (x0, y0, x1, y1), int(mask.sum()), mask, 30.0)
    parts = split_in_two(merged)
    assert parts is not None
    got = sorted((p.centroid for p in parts), key=lambda c: c[0])
    assert np.linalg.norm(got[0] - a) < 5.0 and np.linalg.norm(got[1] - b) < 5.0
    assert sum(p.area for p in parts) == merged.area


def _side_by_side_merged(edges: bool) -> tuple[list[float], list[float]]:
    """Errors of the targets [m] without and with the merged-bloom split: one bloom half behind
    the other and 12 mm higher, one region in each view, too large for a bloom at its depth,
    and no neck for the erosion split."""
    a = Sphere(np.array([-0.02, 0.95, 0.0]), 0.025, hsv_to_bgr(340, 0.7, 0.9), 0.0)
    b = Sphere(np.array([0.02, 0.99, 0.012]), 0.025, hsv_to_bgr(355, 0.5, 0.9), 1.0)
    light = np.array([0.0, -1.0, 0.5]) / np.sqrt(1.25)
    scene = Scene("rose", (a, b), (), light, 0.9, 0.35, hsv_to_bgr(40, 0.35, 0.3))
    rig = line_rig(2, 0.1)
    images = [v.image for v in render_rig(scene, rig, np.random.default_rng(0))]
    centres = np.array([a.centre, b.centre])

    def found(split: bool) -> list[float]:
        params = PipelineParams(split_merged=split, edges=edges)
        targets = run_pipeline(images, rig, "rose", params=params).targets
        return [float(np.linalg.norm(centres - t.position, axis=1).min()) for t in targets]

    return found(False), found(True)


def test_a_larger_variety_is_one_target_a_bloom_when_its_size_is_given() -> None:
    """A bloom of 50 mm radius (the default variety's are 26-36 mm) is too large for one
    default bloom: it is cut as two merged ones, or dropped. Given the variety's radius, the
    size checks scale with it and the bloom is one target on its centre."""
    bloom = Sphere(np.array([0.0, 0.95, 0.0]), 0.05, hsv_to_bgr(340, 0.7, 0.9), 0.0)
    light = np.array([0.0, -1.0, 0.5]) / np.sqrt(1.25)
    scene = Scene("rose", (bloom,), (), light, 0.9, 0.35, hsv_to_bgr(40, 0.35, 0.3))
    rig = line_rig(2, 0.1)
    images = [v.image for v in render_rig(scene, rig, np.random.default_rng(0))]

    def errors(radius: float | None) -> list[float]:
        params = PipelineParams(unit_radius_m=radius)
        targets = run_pipeline(images, rig, "rose", params=params).targets
        return [float(np.linalg.norm(t.position - bloom.centre)) for t in targets]

    assert not (len(default := errors(None)) == 1 and default[0] < 0.01), default
    (err,) = errors(0.05)  # (measured 1.6 mm)
    assert err < 0.01
    with pytest.raises(VisionError, match="unit_radius_m"):
        errors(-0.01)


def _lit_scene(blooms: tuple[Sphere, ...], leaves: tuple[Leaf, ...] = ()) -> Scene:
    """Roses under one light from behind the rig and above, on a brown background."""
    light = np.array([0.0, -1.0, 0.5]) / np.sqrt(1.25)
    return Scene("rose", blooms, leaves, light, 0.9, 0.35, hsv_to_bgr(40, 0.35, 0.3))


def _pink(centre: np.ndarray, radius: float, k: int) -> Sphere:
    """The k-th pink bloom of a test scene (hues and texture phases apart)."""
    return Sphere(centre, radius, hsv_to_bgr(335 + 10 * k, 0.7 - 0.1 * k, 0.9 - 0.05 * k), float(k))


def test_the_rose_closing_follows_the_image_scale_at_the_targets() -> None:
    rig = line_rig(2, 0.1, f=800.0)

    def closing(scale_px_per_m: float, n: int = 3) -> int:
        z = 800.0 / scale_px_per_m  # targets straight ahead (+y) at that depth
        at = [Target(np.array([0.0, z, 0.0]), (0, 1), np.zeros((2, 2)), 0.1)] * n
        return closing_for(at, rig)

    default = RoseParams().close_px
    assert closing(CLOSE_AT_PX_PER_M) == default
    assert closing(1.15 * CLOSE_AT_PX_PER_M) == closing(0.85 * CLOSE_AT_PX_PER_M) == default
    assert closing(1.4 * CLOSE_AT_PX_PER_M) == 13  # 11 x sqrt(1.4) = 13.0
    assert closing(0.7 * CLOSE_AT_PX_PER_M) == 9  # 11 x sqrt(0.7) = 9.2
    assert closing(1.4 * CLOSE_AT_PX_PER_M, n=CLOSE_MIN_TARGETS - 1) == default


def test_near_blooms_cut_by_a_twig_are_joined_by_a_closing_of_their_scale() -> None:
    """Three blooms 0.55 m from the rig (1455 px/m: a closing of 13 px), each behind a green
    twig 7 mm (~11 px) wide. The default closing (11 px) cannot bridge the twig, so every
    bloom is two regions and its halves' targets lie 7-20 mm off (measured); the closing
    that follows the scale joins them: one region, one target a bloom."""
    blooms, twigs = [], []
    for i, x in enumerate((-0.12, 0.0, 0.12)):
        c = np.array([x, 0.55, 0.02 * i])
        blooms.append(Sphere(c, 0.03, hsv_to_bgr(330, 0.7, 0.9), float(i)))
        axis = np.array([0.0, 0.0, 0.1]), np.array([0.0034, 0.0, 0.0])
        twigs.append(Leaf(c + np.array([0.004, -0.05, 0.0]), *axis, hsv_to_bgr(100, 0.6, 0.4)))
    rig = line_rig(2, 0.1)
    images = [
        v.image
        for v in render_rig(_lit_scene(tuple(blooms), tuple(twigs)), rig, np.random.default_rng(0))
    ]

    def run(follow: bool) -> tuple[list[int], list[float]]:
        loc = run_pipeline(images, rig, "rose", params=PipelineParams(follow_image_scale=follow))
        err = [min(float(np.linalg.norm(t.position - b.centre)) for b in blooms)
               for t in loc.targets]  # fmt: skip
        return [len(s.regions) for s in loc.segmentations], err

    regions, _ = run(False)
    assert regions == [6, 6]
    regions, err = run(True)
    assert regions == [3, 3] and len(err) == 3 and max(err) < 0.01  # (measured 6.7 mm)


def test_a_bloom_that_hides_another_in_one_view_is_found() -> None:
    """A bloom 0.8 m ahead, and one 1.1 m ahead that the right camera sees behind it (5 %
    visible) and the left camera beside it (89 %): the left view merges the two, the match of
    the merged region with the right's single bloom agrees too little and is dropped. Cut
    along the epipolar lines, the left region's nearer half pairs with the right's region:
    the front bloom's target (measured 2.3 mm off; none without the cut)."""
    front = np.array([0.0, 0.8, 0.0])
    right = np.array([0.05, 0.0, 0.0])  # the right camera of line_rig(2, 0.1)
    behind = right + (front - right) * 1.1 / 0.8 + np.array([-0.005, 0.0, 0.0])
    rig = line_rig(2, 0.1)
    views = render_rig(
        _lit_scene((_pink(front, 0.02, 0), _pink(behind, 0.025, 1))), rig, np.random.default_rng(0)
    )
    assert views[0].visible_fraction[1] > 0.8 and views[1].visible_fraction[1] < 0.1
    loc = run_pipeline([v.image for v in views], rig, "rose")
    assert [len(sg.regions) for sg in loc.segmentations] == [1, 1]
    assert loc.matches[0].agreement < MIN_AGREEMENT["rose"]  # the merged match is dropped
    (target,) = loc.targets
    assert np.linalg.norm(target.position - front) < 0.01


def test_blooms_merged_at_two_depths_on_a_wide_baseline_give_two_targets() -> None:
    """Two blooms one above the other, 0.80 and 0.88 m ahead, merged in both views of a
    200 mm pair: they shift by disparities 18 px apart, so the merged silhouettes agree too
    little and the match is dropped; split as a merged match is, each half agrees and gives
    its bloom's target (measured 0.6 and 1.2 mm off; none without the split)."""
    near = np.array([0.0, 0.8, 0.0])
    far = np.array([0.0, 0.88, -0.035 * 0.88 / 0.8])
    blooms = (_pink(near, 0.022, 0), _pink(far, 0.022, 1))
    rig = line_rig(2, 0.2)
    loc = run_pipeline(
        [v.image for v in render_rig(_lit_scene(blooms), rig, np.random.default_rng(0))], rig
    )
    assert [len(sg.regions) for sg in loc.segmentations] == [1, 1]
    assert loc.matches[0].agreement < MIN_AGREEMENT["rose"]  # the merged match is dropped
    assert len(loc.targets) == 2
    for b in blooms:  # a target on each
        assert min(float(np.linalg.norm(t.position - b.centre)) for t in loc.targets) < 0.005


def test_two_blooms_merged_in_both_views_give_two_targets() -> None:
    whole, split = _side_by_side_merged(edges=False)  # the halves' centroids
    assert whole == []  # the merged target is rejected by its size
    assert len(split) == 2 and max(split) < 0.012  # measured 7.8 and 6.5 mm


def test_halves_side_by_side_take_the_disparity_of_their_outer_ends() -> None:
    whole, split = _side_by_side_merged(edges=True)  # the rose default
    assert whole == []
    assert len(split) == 2 and max(split) < 0.004  # measured 2.4 and 1.6 mm (centroids: 7.8, 6.5)


STACKED = np.array([[0.0, 0.95, 0.015], [0.004, 0.99, -0.015]])  # upper, lower bloom


def _stacked_blooms(rig: Rig, leaf_in_view: int | None) -> list[np.ndarray]:
    """Two discs merged one above the other (the lower one 4 cm behind), optionally a leaf in
    front of the lower one's lower left in one view only."""
    images = []
    for k, cam in enumerate(rig.cameras):
        im = np.full((cam.height, cam.width, 3), (60, 110, 70), np.uint8)
        for c, colour in ((STACKED[1], (150, 120, 235)), (STACKED[0], (120, 60, 220))):
            uv = cam.project(c[None])[0] * 16
            r = cam.K[0, 0] * 0.025 / cam.depth(c[None])[0] * 16
            cv2.circle(im, (round(uv[0]), round(uv[1])), round(r), colour, -1, cv2.LINE_AA, 4)
        if k == leaf_in_view:
            u, v = cam.project(STACKED[1][None])[0]
            cv2.rectangle(
                im, (int(u - 30), int(v + 2)), (int(u - 2), int(v + 30)), (40, 120, 40), -1
            )
        images.append(im)
    return images


def test_halves_of_stacked_merged_blooms_take_the_disparity_of_their_outline() -> None:
    """Blooms merged one above the other are split in each view; the halves' disparity comes
    from their outlines' ends on the epipolar lines, not from where the split cut them, so a
    leaf that moves the cut in one view neither shifts the upper bloom nor makes a false one.
    (With the halves' centroids: 5.4 / 4.9 mm without the leaf; with it 12.8 mm and a false
    target 52 mm off.)"""
    rig = line_rig(2, 0.1)
    # flat drawn blooms: their outline lies at their centre's depth (no petals nearer)
    flat = PipelineParams(centre_behind_m=0.0)

    def errors(leaf_in_view: int | None) -> np.ndarray:
        loc = run_pipeline(_stacked_blooms(rig, leaf_in_view), rig, "rose", params=flat)
        pos = np.array([t.position for t in loc.targets]).reshape(-1, 3)
        return np.linalg.norm(pos[:, None] - STACKED[None], axis=2)  # (targets, blooms)

    clear = errors(None)
    assert clear.shape == (2, 2) and np.all(clear.min(axis=0) < 0.005)
    leaf = errors(1)
    assert np.all(leaf.min(axis=1) < 0.025)  # no false target
    assert leaf[:, 0].min() < 0.006  # the upper bloom, whole in both views


def test_a_region_splits_across_a_given_axis() -> None:
    # two wide blooms one above the other, the union wider than tall: the long-axis cut runs
    # between left and right, the cut across the (vertical) axis between upper and lower
    yy, xx = np.mgrid[0:80, 0:140]
    mask = (((xx - 70) / 60) ** 2 + ((yy - 25) / 20) ** 2 <= 1) | (
        ((xx - 70) / 60) ** 2 + ((yy - 52) / 20) ** 2 <= 1
    )
    merged = Region(np.zeros(2), (100, 100, 240, 180), int(mask.sum()), mask, 40.0)
    free = split_in_two(merged)
    assert free is not None and abs(free[0].centroid[1] - free[1].centroid[1]) < 2
    parts = split_in_two(merged, axis=np.array([0.0, 1.0]))
    assert parts is not None
    ys = sorted(float(p.centroid[1]) for p in parts)
    assert abs(ys[0] - 122) < 4 and abs(ys[1] - 155) < 4
    assert all(abs(float(p.centroid[0]) - 170) < 1 for p in parts)


def test_a_region_is_cut_along_a_line() -> None:
    yy, xx = np.mgrid[0:40, 0:30]
    mask = (xx - 15) ** 2 + (yy - 20) ** 2 <= 14**2
    disc = Region(np.zeros(2), (100, 200, 130, 240), int(mask.sum()), mask, 14.0)
    parts = cut_region(disc, np.array([115.0, 225.0]), np.array([0.0, 1.0]))  # the row v 225
    assert parts is not None
    above, below = parts
    assert above.area + below.area == disc.area
    assert above.bbox[3] == 225 and below.bbox[1] == 225
    assert cut_region(disc, np.array([115.0, 300.0]), np.array([0.0, 1.0])) is None  # all above


# a bloom 0.70 m away and one 15 cm behind it, lower down: merged in both views, one region
# not too large for one bloom at the depth between them
STEPPED = np.array([[0.0, 0.70, 0.0], [0.006, 0.85, -0.028]])


def _stepped_blooms(rig: Rig, leaf: bool = False) -> list[np.ndarray]:
    """With `leaf`, a leaf in front of the lower half of the bloom behind, in view b only."""
    images = []
    for k, cam in enumerate(rig.cameras):
        im = np.full((cam.height, cam.width, 3), (230, 200, 170), np.uint8)  # flat sky
        for c, r_m, colour in (
            (STEPPED[1], 0.018, (150, 120, 235)),
            (STEPPED[0], 0.02, (120, 60, 220)),
        ):
            uv = cam.project(c[None])[0] * 16
            r = cam.K[0, 0] * r_m / cam.depth(c[None])[0] * 16
            cv2.circle(im, (round(uv[0]), round(uv[1])), round(r), colour, -1, cv2.LINE_AA, 4)
        if leaf and k == 1:
            u, v = cam.project(STEPPED[1][None])[0]
            cv2.rectangle(
                im, (int(u - 20), int(v + 6)), (int(u + 4), int(v + 30)), (40, 120, 40), -1
            )
        noise = np.random.default_rng(k).normal(0, 2.0, im.shape)  # sensor noise, per view
        images.append(np.clip(im + noise, 0, 255).astype(np.uint8))
    return images


def test_blooms_stacked_at_two_depths_and_merged_in_both_views_give_two_targets() -> None:
    """The silhouette ends of the one region on the lines through the front bloom shift 20 px
    less than on those through the bloom behind: the region is cut along the lines at the
    step (between the front bloom's lowest rows, v 262, and the one behind), and each part gives
    its bloom. Without the cut, one target between them (7.8 mm from the front bloom, the one
    behind not found); without the images the sky beyond the front bloom's ends cannot show
    them to be its own outline, not an occluder's, and there is no cut."""
    rig = line_rig(2, 0.1)
    ims = _stepped_blooms(rig)
    sa, sb = segment_rose(ims[0]), segment_rose(ims[1])
    assert len(sa.regions) == len(sb.regions) == 1
    ra, rb = sa.regions[0], sb.regions[0]
    ends = silhouette_ends(rig[0], rig[1], ra, rb, views=(ims[0], ims[1]))
    assert ends.step is not None
    _, e = epipolar_direction(rig[0], rig[1], ra.centroid)
    cut_v = float((ra.centroid + ends.step * np.array([-e[1], e[0]]))[1])
    assert 255 < cut_v < 266
    assert silhouette_ends(rig[0], rig[1], ra, rb).step is None
    flat = PipelineParams(centre_behind_m=0.0)  # drawn discs: no petals nearer than the centre
    loc = run_pipeline(ims, rig, "rose", params=flat)
    pos = np.array([t.position for t in loc.targets]).reshape(-1, 3)
    err = np.linalg.norm(pos[:, None] - STEPPED[None], axis=2)  # (targets, blooms)
    assert err.shape == (2, 2)
    assert err[:, 0].min() < 0.003 and err[:, 1].min() < 0.008  # measured 1.1 and 5.1 mm


def test_a_stacked_part_whose_silhouettes_disagree_gives_no_target() -> None:
    """A leaf hides the lower half of the bloom behind in one view only: its part's silhouettes
    agree less than a match's must (`MIN_AGREEMENT`), so it gives no target (without that
    check, one 83 mm off it); the front bloom's part is found as before."""
    rig = line_rig(2, 0.1)
    flat = PipelineParams(centre_behind_m=0.0)
    loc = run_pipeline(_stepped_blooms(rig, leaf=True), rig, "rose", params=flat)
    assert any(m.depth_step is not None for m in loc.matches)
    pos = np.array([t.position for t in loc.targets]).reshape(-1, 3)
    err = np.linalg.norm(pos[:, None] - STEPPED[None], axis=2)
    assert len(pos) == 1 and err[0, 0] < 0.003


def _wide_stacked(x_offset_px: float) -> tuple[list[np.ndarray], Rig, np.ndarray]:
    """Two wide blooms (34 mm, 0.6 as tall as wide) merged one above the other, the lower one
    10 cm behind; its centre `x_offset_px` to the left of the upper's midway between the views
    (0: to the right in one view, to the left in the other)."""
    rig = line_rig(2, 0.1)
    up, low = np.array([0.0, 0.95, 0.01]), np.array([0.0, 1.05, -0.01])
    mid = lambda c: np.mean([cam.project(c[None])[0][0] for cam in rig.cameras])  # noqa: E731
    low[0] += (mid(up) - mid(low) + x_offset_px) * 1.05 / rig.cameras[0].K[0, 0]
    images = []
    for cam in rig.cameras:
        im = np.full((cam.height, cam.width, 3), (60, 110, 70), np.uint8)
        for c, colour in ((low, (150, 120, 235)), (up, (120, 60, 220))):
            uv = np.round(cam.project(c[None])[0] * 16).astype(int)
            r = cam.K[0, 0] * 0.034 / cam.depth(c[None])[0] * 16
            axes = (round(r), round(0.6 * r))
            cv2.ellipse(im, (int(uv[0]), int(uv[1])), axes, 0, 0, 360, colour, -1, cv2.LINE_AA, 4)
        images.append(im)
    return images, rig, np.array([up, low])


@pytest.mark.parametrize("x_offset_px", [0.0, 6.0])
def test_wide_blooms_stacked_across_the_lines_split_the_same_way_in_both_views(
    x_offset_px: float,
) -> None:
    """The merged region's long axis differs between the views (or is the same but pairs
    crosswise on the same rows): the split falls back to the cut across the epipolar lines.
    Before, 0 targets at 6 px and at 0 px one false target 21 cm from both blooms."""
    images, rig, blooms = _wide_stacked(x_offset_px)
    loc = run_pipeline(images, rig, "rose")
    assert len(loc.matches) == 1  # one region in each view
    pos = np.array([t.position for t in loc.targets]).reshape(-1, 3)
    d = np.linalg.norm(pos[:, None] - blooms[None], axis=2)
    assert d.shape == (2, 2) and np.all(d.min(axis=0) < 0.012)  # measured 5.6 / 2.6, 5.6 / 11.2
    assert np.all(d.min(axis=1) < 0.012)  # no false target


def _one_view_merge(
    dx: float, dz: float = 0.004, shift_px: float = 0.0, back_radius: float = 0.03
) -> tuple[list[np.ndarray], Rig, np.ndarray]:
    """A bloom 0.9 m away and one 20 cm behind it, `dx` to its right and `dz` above: they merge
    into one region in one view and stand apart in the other (the disparities differ). With
    `shift_px`, view a's principal point moves that far left (its image content with it); the
    front bloom's radius is 30 mm, the back one's `back_radius`."""
    rig = line_rig(2, 0.1)
    if shift_px:
        K = rig[0].K.copy()
        K[0, 2] -= shift_px
        rig = Rig((replace(rig[0], K=K), rig[1]))
    blooms = np.array([[0.0, 0.9, 0.0], [dx, 1.1, dz]])
    images = []
    for cam in rig.cameras:
        im = np.full((cam.height, cam.width, 3), (60, 110, 70), np.uint8)
        for c, radius, colour in (
            (blooms[1], back_radius, (150, 120, 235)),
            (blooms[0], 0.03, (120, 60, 220)),
        ):
            uv = np.round(cam.project(c[None])[0] * 16).astype(int)
            r = cam.K[0, 0] * radius / cam.depth(c[None])[0] * 16
            axes = (round(r), round(0.6 * r))
            cv2.ellipse(im, (int(uv[0]), int(uv[1])), axes, 0, 0, 360, colour, -1, cv2.LINE_AA, 4)
        images.append(im)
    return images, rig, blooms


@pytest.mark.parametrize("dx", [0.05, 0.06])
def test_two_blooms_that_one_view_merges_give_two_targets(dx: float) -> None:
    """The merged region's halves pair with the other view's two regions (`_split_one_view`);
    before, the match failed the size check and neither bloom had a target."""
    images, rig, blooms = _one_view_merge(dx)
    assert [len(segment_rose(im).regions) for im in images] == [1, 2]
    pos = np.array([t.position for t in run_pipeline(images, rig, "rose").targets]).reshape(-1, 3)
    d = np.linalg.norm(pos[:, None] - blooms[None], axis=2)
    assert d.shape == (2, 2) and np.all(d.min(axis=0) < 0.008)  # measured 6.4 / 4.2, 4.4 / 1.2
    assert np.all(d.min(axis=1) < 0.008)


@pytest.mark.parametrize(("dx", "regions"), [(0.05, [1, 2]), (-0.05, [2, 1])])
def test_a_smaller_bloom_that_one_view_merges_into_a_matched_one_gives_its_target(
    dx: float, regions: list[int]
) -> None:
    """The back bloom smaller (25 mm): the merged region is less than `SPLIT_AREA_RATIO` times
    the front bloom's region it is matched with, and no check rejects the match. The other
    view's unmatched region of the back bloom, carried by the match's disparity, lies inside
    the merged region and makes up its area: the region is cut, and each half, agreeing with
    its partner as a match must, gives its bloom's target (before, the back bloom had none)."""
    images, rig, blooms = _one_view_merge(dx, 0.0, back_radius=0.025)
    segs = [segment_rose(im) for im in images]
    assert [len(sg.regions) for sg in segs] == regions
    merged, apart = (0, 1) if regions == [1, 2] else (1, 0)
    front = max(segs[apart].regions, key=lambda r: r.area)
    assert segs[merged].regions[0].area < SPLIT_AREA_RATIO * front.area
    pos = np.array([t.position for t in run_pipeline(images, rig, "rose").targets]).reshape(-1, 3)
    d = np.linalg.norm(pos[:, None] - blooms[None], axis=2)
    assert d.shape == (2, 2)  # measured 8.1 / 5.2 and 0.5 / 2.6 mm
    assert np.all(d.min(axis=0) < 0.01) and np.all(d.min(axis=1) < 0.01)


@pytest.mark.parametrize(("dx", "dz", "regions"), [(0.03, 0.04, [1, 2]), (-0.05, 0.03, [2, 1])])
def test_two_blooms_one_view_merges_with_no_match_proposed_give_two_targets(
    dx: float, dz: float, regions: list[int]
) -> None:
    """The blooms stand one above the other as well: the merged region's centroid lies on
    neither's epipolar line, so no match is proposed at all. Cut in two, its halves pair with
    the other view's two regions, whose areas add up to its own (`_split_unmatched`)."""
    images, rig, blooms = _one_view_merge(dx, dz)
    segs = [segment_rose(im) for im in images]
    assert [len(sg.regions) for sg in segs] == regions
    assert match_rose(rig, segs, images) == []
    pos = np.array([t.position for t in run_pipeline(images, rig, "rose").targets]).reshape(-1, 3)
    d = np.linalg.norm(pos[:, None] - blooms[None], axis=2)
    assert d.shape == (2, 2)  # measured 3.9 / 1.1 and 0.8 / 2.8 mm
    assert np.all(d.min(axis=0) < 0.006) and np.all(d.min(axis=1) < 0.006)


@pytest.mark.parametrize("shift_px", [340, 350])
def test_a_merged_region_the_border_cuts_still_splits_into_two_targets(shift_px: int) -> None:
    """As above with no match proposed, but view a's principal point moved `shift_px` so that
    its merged region runs into the image's left border (20-28 px of it) while b's two regions
    stay whole: the border only lowers the merged region's area, and its halves still pair
    with b's regions (before, a merged region on the border was never split: no target)."""
    images, rig, blooms = _one_view_merge(0.03, 0.04, shift_px)
    segs = [segment_rose(im) for im in images]
    assert [len(sg.regions) for sg in segs] == [1, 2]
    assert border_pixels(segs[0].regions[0], 640, 480) > 0
    assert all(border_pixels(r, 640, 480) == 0 for r in segs[1].regions)
    pos = np.array([t.position for t in run_pipeline(images, rig, "rose").targets]).reshape(-1, 3)
    d = np.linalg.norm(pos[:, None] - blooms[None], axis=2)
    assert d.shape == (2, 2)  # measured 1.2 / 3.9 and 4.6 / 2.2 mm
    assert np.all(d.min(axis=0) < 0.006) and np.all(d.min(axis=1) < 0.006)


def test_well_agreeing_silhouettes_keep_the_aligned_pixel_when_the_ends_disagree() -> None:
    """One bloom 8 px wider in the right view at its far end (e.g. an outline point nearer the
    camera there): the ends' median takes the far side's shift, 6 px from where the whole
    silhouettes align (correlation 0.97); the aligned pixel is kept. 4 px wider: the ends'
    pixel (2 px from the aligned one) stands."""
    rig = line_rig(2, 0.1)
    h, w = rig.cameras[0].height, rig.cameras[0].width

    def view(cx: int, half_w: int) -> np.ndarray:
        im = np.full((h, w, 3), (60, 110, 70), np.uint8)
        axes = (half_w * 16, 18 * 16)
        cv2.ellipse(im, (cx * 16, 240 * 16), axes, 0, 0, 360, (120, 60, 220), -1, cv2.LINE_AA, 4)
        return im

    p = AlignParams(edges=True, step_px=0.5)  # the pipeline's, with the ends
    for extra, keeps_aligned in ((8, True), (4, False)):
        sa, sb = segment_rose(view(360, 30)), segment_rose(view(270 + extra // 2, 30 + extra // 2))
        ra, rb = sa.regions[0], sb.regions[0]
        m = Match((0, 1), (0, 0), np.array([ra.centroid, rb.centroid]), 1.0)
        ends = edge_pixel(rig[0], rig[1], ra, rb)
        assert ends is not None and abs(ends[0] - (270 + extra)) < 0.5
        got = refine_match(rig, [sa, sb], m, p).pixels[1]
        off = refine_match(rig, [sa, sb], m, replace(p, edge_max_dev_px=np.inf)).pixels[1]
        assert np.allclose(off, ends)
        assert (np.linalg.norm(got - ends) > 3.5) == keeps_aligned


# (crop, whole unit's radius, fragment's radius, colour, background)
FRAGMENTS = [
    ("litchi", 0.016, 0.004, (40, 40, 200), (50, 120, 60)),
    ("rose", 0.03, 0.008, (120, 60, 220), (60, 110, 70)),
]


@pytest.mark.parametrize(("crop", "whole_r", "part_r", "colour", "ground"), FRAGMENTS)
def test_a_fragment_too_small_for_its_crop_gives_no_target(
    crop: str,
    whole_r: float,
    part_r: float,
    colour: tuple[int, int, int],
    ground: tuple[int, int, int],
) -> None:
    """A fragment matched in both views (a fruit's sliver or a bloom glimpsed between leaves,
    whose outline is the leaves') is no target by default (`MIN_SIZE_M`: litchi 9 mm, rose
    18 mm, the square root of the area at its depth; here 7 and 14 mm), while the whole fruit
    or bloom beside it is; allowed, the fragment is matched."""
    rig = line_rig(2, 0.1)
    whole, part = np.array([-0.06, 0.8, 0.0]), np.array([0.07, 0.8, 0.03])
    images = []
    for cam in rig.cameras:
        im = np.full((cam.height, cam.width, 3), ground, np.uint8)
        for c, r_m in ((whole, whole_r), (part, part_r)):
            uv = cam.project(c[None])[0] * 16
            r = cam.K[0, 0] * r_m / cam.depth(c[None])[0] * 16
            cv2.circle(im, (round(uv[0]), round(uv[1])), round(r), colour, -1, cv2.LINE_AA, 4)
        images.append(im)

    def targets(min_size_m: float | None) -> list[np.ndarray]:
        params = PipelineParams(min_size_m=min_size_m)
        return [t.position for t in run_pipeline(images, rig, crop, params=params).targets]

    kept = targets(None)
    assert len(kept) == 1 and np.linalg.norm(kept[0] - whole) < 0.006
    assert any(np.linalg.norm(t - part) < 0.006 for t in targets(0.0))  # matched, when allowed


def test_litchi_takes_its_own_silhouette_agreement() -> None:
    from vision.pipeline import MIN_AGREEMENT, PipelineParams, run_pipeline

    rng = np.random.default_rng(2)
    scene = make_scene(rng, "litchi", n_blooms=15)
    rig = line_rig(2, 0.1)
    images = [v.image for v in render_rig(scene, rig, rng)]
    default = run_pipeline(images, rig, "litchi")
    kept = [m for m in default.matches if m.agreement >= MIN_AGREEMENT["litchi"]]
    assert MIN_AGREEMENT["litchi"] > MIN_AGREEMENT["rose"]
    assert len(default.targets) <= len(kept)
    # an explicit threshold overrides the crop's
    loose = run_pipeline(images, rig, "litchi", params=PipelineParams(min_agreement=0.0))
    assert len(loose.targets) >= len(default.targets)


def test_a_weak_litchi_match_is_kept_only_beside_an_accepted_one_at_its_depth() -> None:
    from vision.pipeline import NEIGHBOUR_AGREEMENT, Target, _beside_accepted

    assert NEIGHBOUR_AGREEMENT["rose"] is None
    low = NEIGHBOUR_AGREEMENT["litchi"]
    assert low is not None and low < MIN_AGREEMENT["litchi"]
    r_px = 14.0
    here = np.array([300.0, 240.0])
    segs = [Segmentation((_disc(here, r_px),), np.zeros((480, 640), np.uint8))] * 2
    weak = Match((0, 1), (0, 0), np.vstack([here, here - [80.0, 0.0]]), 1.0, agreement=0.85)
    t = Target(np.zeros(3), (0, 1), weak.pixels, 0.1)
    z = np.array([1.0, 1.0])

    def accepted(du: float, dz: float) -> list[tuple[Target, np.ndarray]]:
        pix = weak.pixels + np.array([du, 0.0])
        return [(Target(np.zeros(3), (0, 1), pix, 0.1), z + dz)]

    assert _beside_accepted(segs, weak, t, z, accepted(2.0 * r_px, 0.01))  # a neighbour fruit
    assert not _beside_accepted(segs, weak, t, z, accepted(2.0 * r_px, 0.05))  # off in depth
    assert not _beside_accepted(segs, weak, t, z, accepted(5.0 * r_px, 0.0))  # far in the image
    assert not _beside_accepted(segs, weak, t, z, [])


def test_a_weak_litchi_match_standing_alone_at_the_fruits_depth_is_kept() -> None:
    from vision.pipeline import LONE_MIN_M, Target, _alone_at_depth

    assert LONE_MIN_M["rose"] is None
    lone = LONE_MIN_M["litchi"]
    assert lone is not None
    pix = np.zeros((2, 2))
    t = Target(np.array([0.9, 0.0, 0.8]), (0, 1), pix, 0.1)
    z = np.array([0.9, 0.9])

    def accepted(dy: float, dz: float) -> list[tuple[Target, np.ndarray]]:
        near = Target(np.array([0.9 + dz, dy, 0.8]), (0, 1), pix, 0.1)
        far = Target(np.array([0.7, dy, 0.8]), (0, 1), pix, 0.1)  # the canopy's near side
        return [(near, z + dz), (far, z - 0.2)]

    assert _alone_at_depth(t, z, accepted(lone + 0.05, 0.0), lone)  # a cluster of its own
    assert not _alone_at_depth(t, z, accepted(lone - 0.03, 0.0), lone)  # beside accepted fruit
    assert not _alone_at_depth(t, z + 0.1, accepted(lone + 0.05, 0.0), lone)  # behind them all
    assert not _alone_at_depth(t, z - 0.3, accepted(lone + 0.05, 0.0), lone)  # in front
    assert not _alone_at_depth(t, z, [], lone)  # nothing accepted: no depth to compare with


def test_the_assignment_keeps_the_order_along_the_epipolar_line() -> None:
    from vision.match import ORDER_BRANCHES, _assign_in_order

    # two alike regions on one epipolar line in each camera, a0 left of a1 and b0 left of b1;
    # the crossing pairing (a0-b1, a1-b0) has the greater summed overlap
    score = np.array([[0.59, 0.71], [0.68, 0.54]])
    dist = np.zeros((2, 2))
    tol = np.full(2, 5.0)
    coord = np.array([[0.0, 10.0], [0.0, 10.0]])
    crossed = _assign_in_order(score, dist, tol, coord, coord, 0)
    assert [(i, j) for i, j, _ in crossed] == [(0, 1)]  # the ordering removes the other pair
    assert ORDER_BRANCHES > 0
    kept = _assign_in_order(score, dist, tol, coord, coord, ORDER_BRANCHES)
    assert sorted((i, j) for i, j, _ in kept) == [(0, 0), (1, 1)]


def test_rose_targets_move_back_along_their_cameras_ray_by_the_crop_default() -> None:
    """A rose target is the outline's triangulated point moved CENTRE_BEHIND_M farther from
    its cameras (the outline is widest at the petals, nearer than the head's centre); the
    pixels stay the ones measured."""
    rig = line_rig(2, 0.1)
    images = _stacked_blooms(rig, None)
    outline = run_pipeline(images, rig, "rose", params=PipelineParams(centre_behind_m=0.0))
    moved = run_pipeline(images, rig, "rose")
    assert len(outline.targets) == len(moved.targets) == 2
    origin = np.mean([c.centre for c in rig.cameras], axis=0)
    for a, b in zip(outline.targets, moved.targets, strict=True):
        step = np.asarray(b.position) - np.asarray(a.position)
        ray = np.asarray(a.position) - origin
        assert np.linalg.norm(step) == pytest.approx(CENTRE_BEHIND_M["rose"], rel=1e-9)
        assert step @ ray / (np.linalg.norm(step) * np.linalg.norm(ray)) > 0.999999
        assert np.array_equal(a.pixels, b.pixels)


def _tilted_views(half_b: float, leaf_shift: float | None) -> list[np.ndarray]:
    """A bloom 30 px half-wide in view a (centre u 360) and `half_b` in view b (centre u 270)
    over a flat sky; with `leaf_shift`, a textured leaf over the bloom's left part whose right
    edge stands at u 340 in a and `leaf_shift` px beyond the bloom's shift (-90 px) in b."""
    tex = cv2.GaussianBlur(np.random.default_rng(3).normal(0, 40, (480, 200)), (0, 0), 2.0)
    ims = []
    for cx, half, edge in ((360, 30.0, 340.0), (270, half_b, 250.0 + (leaf_shift or 0.0))):
        im = np.full((480, 640, 3), (230, 200, 170), np.uint8)  # sky
        cv2.ellipse(im, (cx * 16, 240 * 16), (round(half * 16), 18 * 16), 0, 0, 360,
                    (120, 60, 220), -1, cv2.LINE_AA, 4)  # fmt: skip
        if leaf_shift is not None:
            x1 = round(edge)
            leaf = np.array([50.0, 140.0, 60.0]) + tex[200:280, 100:160, None]  # moves with it
            im[200:280, x1 - 60 : x1] = np.clip(leaf, 0, 255).astype(np.uint8)
        noise = np.random.default_rng(cx).normal(0, 2.0, im.shape)  # sensor noise, per view
        ims.append(np.clip(im + noise, 0, 255).astype(np.uint8))
    return ims


def test_a_bloom_wider_in_one_view_keeps_both_ends_unless_an_occluder_forms_one() -> None:
    """A tilted head is 3.5 px wider in one view than in the other: its two sides' ends disagree
    by 3.5 px and, without the images, the farther side alone gives the disparity, 1.75 px off.
    With the images, the flat sky beyond the nearer end does not move with it: both sides'
    median, on the head's centre. A leaf whose edge forms the nearer end, 3 px nearer than the
    bloom (its texture moves with that end): the farther side, the bloom's own outline."""
    rig = line_rig(2, 0.1)
    ims = _tilted_views(31.75, None)
    sa, sb = segment_rose(ims[0]), segment_rose(ims[1])
    ra, rb = sa.regions[0], sb.regions[0]
    alone = silhouette_ends(rig[0], rig[1], ra, rb)
    both = silhouette_ends(rig[0], rig[1], ra, rb, views=(ims[0], ims[1]))
    one, one_with_views = alone.one_side, both.one_side
    alone, both = alone.pixel, both.pixel
    assert one and not one_with_views
    assert alone is not None and both is not None
    assert abs(abs(alone[0] - 270) - 1.75) < 0.4
    assert abs(both[0] - 270) < 0.4
    # the leaf in front: 93 px of disparity against the bloom's 90
    ims = _tilted_views(30.0, -93.0 + 90.0)
    sa, sb = segment_rose(ims[0]), segment_rose(ims[1])
    ra, rb = sa.regions[0], sb.regions[0]
    leaf = silhouette_ends(rig[0], rig[1], ra, rb, views=(ims[0], ims[1]))
    kept, one_leaf = leaf.pixel, leaf.one_side
    assert one_leaf and kept is not None
    assert abs(kept[0] - (ra.centroid[0] - 90.0)) < 0.4  # the leaf cut a's region: its centroid


def test_the_ends_of_a_pair_one_above_the_other_keep_both_sides() -> None:
    """Seen by a pair one above the other, an upright head's ends along the lines are its top
    and bottom, whose outlines differ between views from different heights (here the head is
    3.5 px taller in the lower view): the farther side alone would put the pixel over 1 px off
    (`side_min_cos` 0: the rule of lines along the rows, where an occluder forms one side);
    the median over both sides stays on the head's centre."""
    rig = line_rig(2, 0.1, rows=2)  # cam0 100 mm above cam1: 90 px of disparity at 0.89 m
    ra, rb = _heads_one_above_the_other(30.0, (18.0, 19.75))
    _, e = epipolar_direction(rig[0], rig[1], ra.centroid)
    assert abs(e[0]) < 1e-6  # the lines run along the columns
    both = silhouette_ends(rig[0], rig[1], ra, rb)
    one = silhouette_ends(rig[0], rig[1], ra, rb, EdgeParams(side_min_cos=0.0))
    assert one.one_side and not both.one_side
    assert one.pixel is not None and both.pixel is not None
    assert abs(one.pixel[1] - 195.0) > 1.0  # (up to 1.75 px on the middle lines)
    assert abs(both.pixel[1] - 195.0) < 0.4
    # a head taller than wide in the image (a camera on its side): the lines run along its long
    # axis, its ends are its sides, and the farther side is kept as for a pair along the rows
    ra, rb = _heads_one_above_the_other(18.0, (30.0, 31.75))
    assert silhouette_ends(rig[0], rig[1], ra, rb).one_side


def _heads_one_above_the_other(half_w: float, half_h: tuple[float, float]) -> tuple[Region, Region]:
    """A head (half-width `half_w`, half-height `half_h` in each view) at v 285 in the upper view
    and 195 in the lower one, over a flat sky: the two views' regions."""
    ims = []
    for cv_, half in zip((285, 195), half_h, strict=True):
        im = np.full((480, 640, 3), (230, 200, 170), np.uint8)  # sky
        cv2.ellipse(im, (320 * 16, cv_ * 16), (round(half_w * 16), round(half * 16)), 0, 0, 360,
                    (120, 60, 220), -1, cv2.LINE_AA, 4)  # fmt: skip
        noise = np.random.default_rng(cv_).normal(0, 2.0, im.shape)
        ims.append(np.clip(im + noise, 0, 255).astype(np.uint8))
    return segment_rose(ims[0]).regions[0], segment_rose(ims[1]).regions[0]


def _caned_views(sliver_px: float, width_px: int = 8) -> list[np.ndarray]:
    """A bloom 30 px half-wide at u 360 in view a and 270 in view b (90 px of disparity) over a
    flat sky, behind a green cane `width_px` wide and 10 px nearer (100 px of disparity). In a
    the cane leaves a `sliver_px` wide sliver of the bloom to its left (negative: it covers
    the bloom's end); in b it stands 10 px farther left."""
    ims = []
    for cx, cane_x in ((360, 330.0 + sliver_px), (270, 230.0 + sliver_px)):
        im = np.full((480, 640, 3), (230, 200, 170), np.uint8)  # sky
        cv2.ellipse(im, (cx * 16, 240 * 16), (30 * 16, 18 * 16), 0, 0, 360,
                    (120, 60, 220), -1, cv2.LINE_AA, 4)  # fmt: skip
        im[:, round(cane_x) : round(cane_x) + width_px] = (60, 140, 50)
        noise = np.random.default_rng(cx).normal(0, 2.0, im.shape)
        ims.append(np.clip(im + noise, 0, 255).astype(np.uint8))
    return ims


def test_ends_beyond_a_cane_in_one_view_only_are_not_the_blooms() -> None:
    """The closing joins a's sliver across the cane, so a's left end is the bloom's own while
    b's is the cane's edge: that side looks 6 px farther than the bloom, and keeping the
    farther side would place the bloom 6 px of disparity too deep. Where the bloom resumes
    inside the cane in a, the cane moves 10 px more than the near side: the near side's ends
    give the disparity. With the cane at the bloom's end in both views (no sliver), the cane's
    edge is an occluder's in both, and the farther side is kept as before."""
    rig = line_rig(2, 0.1)
    ims = _caned_views(8.0)
    sa, sb = segment_rose(ims[0]), segment_rose(ims[1])
    assert len(sa.regions) == 1 and len(sb.regions) == 1  # the sliver joined in a
    ra, rb = sa.regions[0], sb.regions[0]
    assert ra.bbox[0] <= 331 and rb.bbox[0] >= 237  # a's sliver; b starts at the cane
    ends = silhouette_ends(rig[0], rig[1], ra, rb, views=(ims[0], ims[1]))
    assert ends.pixel is not None and ends.one_side
    assert abs(ends.pixel[0] - (ra.centroid[0] - 90.0)) < 0.5
    off = silhouette_ends(
        rig[0], rig[1], ra, rb, EdgeParams(bridge_min_frac=0.0), views=(ims[0], ims[1])
    )
    assert off.pixel is not None
    assert off.pixel[0] - (ra.centroid[0] - 90.0) > 4.0  # the sliver's side: too far
    # a wider cane over the bloom's left end in both views: the right side, the bloom's own
    ims = _caned_views(-2.0, 16)
    sa, sb = segment_rose(ims[0]), segment_rose(ims[1])
    ra, rb = sa.regions[0], sb.regions[0]
    ends = silhouette_ends(rig[0], rig[1], ra, rb, views=(ims[0], ims[1]))
    assert ends.pixel is not None and ends.one_side
    assert abs(ends.pixel[0] - (ra.centroid[0] - 90.0)) < 0.5


def test_the_pipeline_passes_its_ends_parameters_on() -> None:
    """`PipelineParams.ends` reaches the silhouette ends. With the cane test, the bloom behind
    the cane of `_caned_views` lies at its 90 px disparity (0.889 m, moved back by the crop's
    centre offset). With the test off, the ends keep the sliver's side (about 50 mm too deep);
    the whole silhouettes' alignment overrules them here, and the target still lies several
    mm deeper."""
    rig = line_rig(2, 0.1)
    ims = _caned_views(8.0)
    runs = [
        run_pipeline(ims, rig, "rose", "epipolar", PipelineParams(fit_cut=False, ends=ends))
        for ends in (EdgeParams(), EdgeParams(bridge_min_frac=0.0))
    ]
    assert [len(r.targets) for r in runs] == [1, 1]
    on, off = (float(rig[0].depth(r.targets[0].position[None])[0]) for r in runs)
    true_z = float(rig[0].K[0, 0]) * 0.1 / 90.0
    assert abs(on - true_z - CENTRE_BEHIND_M["rose"]) < 0.001
    assert off > on + 0.004
