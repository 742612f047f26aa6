"""Localisation pipelines: images + rig -> 3D targets (segment, match, triangulate).

`localize(images, rig, crop="rose", method=None)` is the entry point the episode calls. A rose
target is one bloom; a litchi target is one fruit (the episode groups fruit into clusters).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import cv2
import numpy as np

from vision.camera import Camera, FloatArray, Rig
from vision.errors import VisionError
from vision.fuse import along_rows, fuse_targets, stereo_pairs
from vision.match import (
    MATCHERS,
    AlignParams,
    EdgeParams,
    Match,
    align_pixel,
    edge_pixel,
    epipolar_direction,
    get_matcher,
    line_frame,
    refine_match,
    region_at,
    silhouette_agreement,
)
from vision.segment import (
    SEGMENTERS,
    Region,
    RoseParams,
    Segmentation,
    U8Array,
    cut_region,
    segment_litchi_views,
    segment_rose,
    split_in_two,
)
from vision.shape import BloomFit, BloomFitParams, fit_bloom
from vision.target import Target
from vision.triangulate import Triangulation, triangulate_many

# The method that fuses the stereo pipeline of the rig's nearest pairs with the multi-camera
# matcher (`_fused`, `vision.fuse`): not a matcher of its own.
FUSED = "fused"
METHODS = (*MATCHERS, FUSED)
# The default method per crop, for a stereo pair and for three or more cameras: the best as
# measured on rendered scenes (recall, precision, 3D error; docs/vision.md,
# scripts/bench_vision.py). On pairs the epipolar matcher leads. For 3+ cameras the fused method:
# on held-out rose_multicam seeds 32-47 (4 cameras) the multi-camera matcher alone found 128 of
# the 150 blooms that two cameras see (5.85 mm), the stereo pair of the top layer 110, the fused
# method 145 (3.38 mm); on litchi_multicam 16-31 89 of 90 clusters against 77, at 93.3 against
# 96.5 % precision (harvest 54 against 53 of 60 on seeds 0-9).
DEFAULT_METHOD: Mapping[str, tuple[str, str]] = {
    "rose": ("epipolar", FUSED),
    "litchi": ("epipolar", FUSED),
}


# Silhouette agreement needed to keep a match, per crop. Litchi clusters are alike discs on the
# same epipolar lines, and once touching fruit are split most false litchi targets are
# cross-matches 25-90 mm off in depth whose silhouettes agree less: on litchi_default seeds
# 0-7, 0.8 -> 0.9 took precision from 89 % to 98 % for 98 % -> 91 % of the clusters
# (docs/vision.md).
MIN_AGREEMENT: Mapping[str, float] = {"rose": 0.8, "litchi": 0.9}
# A match whose agreement falls short of MIN_AGREEMENT but reaches this is kept when an accepted
# target lies beside it in the image (within NEIGHBOUR_RADII of its region's radius, in a camera
# both matched) at nearly its depth (within NEIGHBOUR_DEPTH_M along that camera's axis): the
# fruit of a cluster hang side by side at one depth, and the cross-matches that the agreement
# threshold is there for lie 25-90 mm off in depth. None: no second chance (roses). First
# looks of litchi_default (truth read for analysis only): seeds 0-19, 292 targets of which 281
# within 25 mm of a fruit -> 313 / 300 (every match of agreement >= 0.8 kept: 351 / 313, 28 of
# them > 40 mm off); seeds 20-59, 584 / 557 -> 628 / 595, none more > 40 mm off.
NEIGHBOUR_AGREEMENT: Mapping[str, float | None] = {"rose": None, "litchi": 0.8}
NEIGHBOUR_RADII = 3.0
NEIGHBOUR_DEPTH_M = 0.025
# A weak match (agreement between NEIGHBOUR_AGREEMENT and MIN_AGREEMENT) with no accepted
# neighbour is also kept when it stands alone: farther than LONE_MIN_M (3D) from every accepted
# target, so that it cannot be taken for a fruit of theirs, and at the depth of the fruit
# accepted (within LONE_DEPTH_MARGIN_M of their depth span in each matched camera): a fruit
# or a merged blob of fruit of a cluster of which nothing else was accepted. The cross-matches
# that the agreement threshold is there for mostly lie 0.1-1 m off, in front of or behind the
# tree. None: off (roses). First looks of litchi_default (truth read for analysis only), of 72
# weak matches dropped on seeds 0-39 28 lay > 40 mm from any fruit; kept alone: seeds 0-19
# targets 313 -> 320, within 25 mm of a fruit 300 -> 303, > 40 mm off 9 -> 11, clusters with a
# target within 25 mm of one of their fruit 107 -> 110; seeds 20-39 321 -> 334, 303 -> 313,
# 7 -> 9, 104 -> 111.
LONE_MIN_M: Mapping[str, float | None] = {"rose": None, "litchi": 0.1}
LONE_DEPTH_MARGIN_M = 0.03


@dataclass(frozen=True)
class PipelineParams:
    """Post-triangulation checks.

    Attributes:
        max_reprojection_px: Reject targets whose RMS reprojection error exceeds this [px].
        near_m: Reject targets nearer than this to every matched camera [m].
        far_m: Reject targets farther than this [m] (the arm reaches ~1 m; the rose paper
            works at 0.5..1.25 m).
        align: Refine matched pixels by silhouette alignment along the epipolar line.
        min_agreement: With `align`, reject matches whose silhouettes correlate less than this
            after alignment (a bloom hidden differently in two views gives an unreliable depth);
            None takes the crop's measured default (`MIN_AGREEMENT`).
        neighbour_agreement: With `align`, keep a match whose agreement falls short of
            `min_agreement` but reaches this when an accepted target stands beside it at its
            depth (`NEIGHBOUR_AGREEMENT`); None takes the crop's default, and a value of
            `min_agreement` or more gives no second chance.
        lone_min_m: ... or when it stands farther than this from every accepted target, at
            their depth (`LONE_MIN_M`); None takes the crop's default, inf turns it off.
        edges: With `align`, take the disparity from the silhouette ends line by line
            (`vision.match.edge_pixel`; an occluder's end moves with the occluder). None: the
            crop's default (`CROP_CHECKS`: on for roses).
        ends: With `edges`, the parameters of the silhouette ends (`vision.match.EdgeParams`).
        max_size_m: Reject targets whose region, in some matched camera, is larger than this at
            the target's depth (square root of its area, back-projected) [m]: one bloom seen
            from the side covers about 2r x 1.1r, i.e. sqrt(area) ~ 1.3 r (<= 47 mm for the
            largest default bloom, r = 36 mm); a larger region is several blooms merged, and
            its centre lies on none of them. None: the crop's default (`CROP_CHECKS`).
        min_size_m: Reject targets whose region, in some matched camera, is smaller than this at
            the target's depth (square root of its area, back-projected) [m]: a fragment of a
            fruit cut off by a leaf or a twig matches other fragments along its epipolar line.
            None: the crop's default (`MIN_SIZE_M`).
        max_border_frac: Reject targets whose region, in some matched camera, runs along the
            image border for more than this fraction of its diameter (2 sqrt(area / pi)): the
            bloom's centre lies beyond the visible part, and no camera sees its outline there.
            None: the crop's default (`CROP_CHECKS`).
        fit_cut: Re-centre targets whose region touches the image border in some matched
            camera: an ellipse fitted to the region's own outline (not the border, not a
            touching region), its semi-major axis bounded by the bloom radius prior at the
            triangulated depth (`vision.shape.fit_bloom`), gives that camera's centre; the
            target is the mean of the cameras' centres back-projected at their depths. A
            target whose fit is ill-conditioned keeps its centroid, or is dropped when its
            region runs along the border for more than `max_border_frac`. None: the crop's
            default (`CROP_CHECKS`: on for roses).
        bloom_fit: The ellipse fit's parameters (radius prior, conditioning thresholds).
        max_fits: With `fit_cut`, stop after this many cameras' well-conditioned fits: their
            mean is the centre (measured on rose_default 0-15: 2 instead of 1 gives the same
            recall and precision, 0.02-0.04 mm less error, for twice the fitting time).
        fit_below_solidity: With `fit_cut`, also fit regions inside the image whose area is
            less than this fraction of their convex hull's (a bloom cut by an occluder). Off
            (0): at 0.95, rose_default 0-7 / 8-15 mean error 4.74 -> 4.60 / 4.98 -> 4.79 mm,
            same recall and precision, +8 ms per pair (a fit for most targets).
        split_merged: A stereo match rejected because its regions are too large for one
            bloom in both views is split: each region in two (`vision.segment.split_in_two`),
            the halves paired across the views by the lower reprojection error, and each half
            pair kept when it passes the checks; with `edges` the halves take the disparity of
            their outline's ends (`edge_pixel`: both ends for halves stacked across the
            epipolar lines, the outer end for halves side by side). A match whose ends'
            disparity steps between two blooms one above the other (`Match.depth_step`) is
            cut at the step instead, whatever its size (`_split_stacked`). None: the crop's
            default (`SPLIT_MERGED`).
        unit_radius_m: The radius of the crop's unit (a rose bloom, a litchi fruit) [m], for a
            variety other than the default's (`UNIT_RADIUS_M`): the checks that are sizes
            (`max_size_m` and `min_size_m` when left to the crop's default, the cut-bloom fit's
            radius prior, the halves' separation `SPLIT_MIN_SEP_M`) scale with it. None: the
            crop's default.
        centre_behind_m: Move each target this far back along the ray from its cameras'
            mean centre [m]: the triangulated point is that of the outline the cameras see,
            and a bloom's outline is widest at its splayed outer petals, above the head's
            centre and, the head facing up and towards the rig, nearer than it. None: the
            crop's default (`CENTRE_BEHIND_M`).
        split_min_sep_m: A half of a merged region nearer than this to its other half or to
            a target of its own is one bloom with it (`SPLIT_MIN_SEP_M`) [m]; None: the
            default, scaled by `unit_radius_m`.
        follow_image_scale: Roses: when the first pass's targets put the blooms at another
            image scale (px per m) than the closing was set for (a rig nearer to or farther
            from the plant than the default), segment and match again with the closing that
            scale calls for (`closing_for`).
    """

    max_reprojection_px: float = 4.0
    near_m: float = 0.2
    far_m: float = 2.0
    align: bool = True
    min_agreement: float | None = None
    neighbour_agreement: float | None = None
    lone_min_m: float | None = None
    edges: bool | None = None
    ends: EdgeParams = field(default_factory=EdgeParams)
    max_size_m: float | None = None
    min_size_m: float | None = None
    max_border_frac: float | None = None
    fit_cut: bool | None = None
    bloom_fit: BloomFitParams = field(default_factory=BloomFitParams)
    max_fits: int = 1
    fit_below_solidity: float = 0.0
    split_merged: bool | None = None
    unit_radius_m: float | None = None
    centre_behind_m: float | None = None
    split_min_sep_m: float | None = None
    follow_image_scale: bool = True


# Per crop, the defaults of PipelineParams.edges / max_size_m / max_border_frac / fit_cut
# (measured on the rendered rose scenes, docs/vision.md; litchi keeps the behaviour it was
# measured with).
CROP_CHECKS: Mapping[str, tuple[bool, float, float, bool]] = {
    "rose": (True, 0.05, 1.0, True),
    "litchi": (False, np.inf, np.inf, False),
}


# Per crop, the default of PipelineParams.min_size_m. Litchi: 9 mm, a tenth of a 16 mm fruit's
# disc (sqrt(0.1 pi) r). On litchi_default seeds 0-23, 7 of the 14 false targets had a region
# under a fifth of that disc, as had 15 of the 374 true ones; at a tenth 5 false and 7 true
# targets go, and every cluster keeps a target (docs/vision.md). Rose: 18 mm, a ninth of a
# 30 mm bloom's disc: a smaller fragment is a bloom seen through a gap in the leaves, whose
# outline's ends are the occluders' (the false targets so made lay ~50 mm too near). On
# rose_default 0-63 false targets 16 -> 11, on fresh seeds 64-95 16 -> 12, rose_dense 5 -> 1,
# no seen bloom lost on any set (a seen bloom shows at least half of itself) (docs/vision.md).
MIN_SIZE_M: Mapping[str, float] = {"rose": 0.018, "litchi": 0.009}

# Per crop, the default of PipelineParams.centre_behind_m. Rose: the targets of the blooms two
# cameras see lay a median 1.7 mm nearer than the bloom centres along camera 0's axis, and
# 0.0-0.4 mm off across it (rose_default seeds 0-15 and 16-31 alike, truth read to measure
# only; the single blooms of `harvest experiment stereo-error`: -0.7 to -1.8 mm at 0.5-1.25 m);
# 1.5 mm back, the mean error of those blooms went 3.91 -> 3.61 mm (0-15) and 3.77 -> 3.36 mm
# (16-31), 3.92 -> 3.65 mm over 0-63 (docs/vision.md). Litchi: not applied (per-fruit bias
# -1.2 to -1.9 mm against ~7 mm of per-fruit error: no gain).
CENTRE_BEHIND_M: Mapping[str, float] = {"rose": 0.0015, "litchi": 0.0}

# Per crop, the unit radius the size checks were set for [m]: the middle of the default plants'
# bloom / fruit radii (rose 26-36 mm, litchi 14-18 mm; sim.scenario) (`unit_radius_m`).
UNIT_RADIUS_M: Mapping[str, float] = {"rose": 0.031, "litchi": 0.016}

# The rose closing (`RoseParams.close_px`) was set for this image scale at the blooms: f / the
# depth, the median over a scene's first-pass targets and their cameras (1016 px/m the median
# over rose_default 0-127, 939-1133 px/m over it, rose_dense and rose_low_light; a 31 mm bloom
# then 29-35 px in radius) [px/m].
# At a scale s the closing is close_px x (s / CLOSE_AT_PX_PER_M) ** CLOSE_SCALE_EXPONENT (the
# nearest odd size). Measured on rigs 0.75 and 1.25 m from the shrub (1290 and 716 px/m,
# docs/vision.md "Other distances"): 13 px best near (of 11 / 13 / 15), 9 px far (of 7 / 9 /
# 11), which the square root gives and a proportional closing (7 px far) does not. The scale,
# not the bloom's size: the stems and leaves whose gaps it bridges keep their size in a variety
# of larger blooms (42-50 mm, a closing of 13 px: 2 blooms fewer of 138).
CLOSE_AT_PX_PER_M = 1016.0
CLOSE_SCALE_EXPONENT = 0.5
# Fewer first-pass targets than this give no scale: the default closing stays.
CLOSE_MIN_TARGETS = 3

# Per crop, the default of PipelineParams.split_merged (docs/vision.md).
SPLIT_MERGED: Mapping[str, bool] = {"rose": True, "litchi": False}
# Two blooms' centres stand at least about a bloom's diameter apart: a half of a merged region
# nearer than this to a target of its own is a duplicate of it [m].
SPLIT_MIN_SEP_M = 0.035
# The halves' centroids of two merged blooms correspond, and so lie on each other's epipolar
# lines; the halves of three or more merged blooms need not (rose scenes: kept halves 0.0-1.4
# px, the halves that fell between blooms 0.9-2.2 px) [px].
SPLIT_MAX_RMS_PX = 1.5
# A region that one view merges, cut in two and paired with two regions of the other view: the
# cut falls where one bloom hides the other, not where the other view's outlines part, so the
# halves' centroids correspond less well [px]. 3.0 (2.5 until session 19): a pair one above
# the other cuts side-by-side heads across their long axis, and its correct pairings lay at
# 1.1-3.1 px (rose_vertical 0-47); recall there 92.9 -> 94.1 %, held-out 48-63 92.2 -> 94.1 %,
# toed in 90.7 -> 92.2 %, with no false target more; the horizontal sets kept their figures
# (rose_default 0-127, dense, low light, turned, the 50 / 200 mm baselines, near and far,
# rose_multicam; near: one duplicate target more).
SPLIT_ONE_VIEW_RMS_PX = 3.0
SPLIT_AREA_RATIO = 2.0
# A region that one view merges and the other shows as two: its area over the two's sum (the
# blooms hide a little of each other where they overlap) (docs/vision.md).
UNMATCHED_AREA_SUM = (0.6, 1.15)
# Halves whose centroids lie fewer pixels apart along the epipolar lines have no clear order.
SPLIT_ORDER_PX = 3.0


@dataclass(frozen=True)
class Localization:
    """Everything one run produced (for overlays and diagnostics).

    Attributes:
        targets: The accepted targets.
        segmentations: One per camera.
        matches: The matcher's output (before the post-triangulation checks).
        timing_ms: Wall time of segment / match / triangulate / total [ms].
        method: The matching method used.
    """

    targets: tuple[Target, ...]
    segmentations: tuple[Segmentation, ...] = field(repr=False)
    matches: tuple[Match, ...] = field(repr=False)
    timing_ms: Mapping[str, float]
    method: str


def resolve_method(crop: str, method: str | None, n_cameras: int = 2) -> str:
    """The matching method for a crop (its measured default when `method` is None)."""
    if crop not in SEGMENTERS:
        raise VisionError(f"unknown crop {crop!r} (choose from: {', '.join(SEGMENTERS)})")
    m = DEFAULT_METHOD[crop][0 if n_cameras <= 2 else 1] if method is None else method
    if m not in METHODS:
        raise VisionError(f"unknown matching method {m!r} (choose from: {', '.join(METHODS)})")
    if m == FUSED and n_cameras < 3:
        raise VisionError(f"method {FUSED!r} needs three or more cameras, got {n_cameras}")
    return m


def run_pipeline(
    images: Sequence[U8Array],
    rig: Rig,
    crop: str = "rose",
    method: str | None = None,
    params: PipelineParams | None = None,
) -> Localization:
    """Segment every image, match across cameras, triangulate; with timings.

    Args:
        images: One BGR uint8 image (H, W, 3) per camera, in rig order.
        rig: The calibrated cameras.
        crop: "rose" or "litchi" (selects the segmentation).
        method: "epipolar", "ncc", "multi" or "fused" (3+ cameras); None takes the crop's
            measured default.
        params: Post-triangulation checks.
    """
    p = params or PipelineParams()
    m = resolve_method(crop, method, len(rig))
    edges, max_size, max_border, fit_cut = CROP_CHECKS[crop]
    # a variety of other size: the checks that are sizes scale with its unit (x 1: the defaults)
    scale = 1.0 if p.unit_radius_m is None else p.unit_radius_m / UNIT_RADIUS_M[crop]
    if not scale > 0 or not np.isfinite(scale):
        raise VisionError(f"unit_radius_m must be a positive length, got {p.unit_radius_m}")
    lo, hi = p.bloom_fit.radius_m
    p = replace(
        p,
        edges=edges if p.edges is None else p.edges,
        max_size_m=max_size * scale if p.max_size_m is None else p.max_size_m,
        min_size_m=MIN_SIZE_M[crop] * scale if p.min_size_m is None else p.min_size_m,
        max_border_frac=max_border if p.max_border_frac is None else p.max_border_frac,
        fit_cut=fit_cut if p.fit_cut is None else p.fit_cut,
        bloom_fit=replace(p.bloom_fit, radius_m=(lo * scale, hi * scale)),
        split_min_sep_m=SPLIT_MIN_SEP_M * scale if p.split_min_sep_m is None else p.split_min_sep_m,
    )
    if len(rig) < 2:
        raise VisionError("localize needs a rig of at least two cameras")
    rig.check_images(images)
    t0 = time.perf_counter()
    if crop == "litchi":  # one colour model for all the views
        segs = segment_litchi_views(images)
    else:
        seg_fn = SEGMENTERS[crop]
        segs = tuple(seg_fn(img) for img in images)
    seg_s = time.perf_counter() - t0
    localize = _fused if m == FUSED else partial(_localize, method=m)
    targets, matches, match_s = localize(images, rig, segs, crop, p=p)
    if crop == "rose" and p.follow_image_scale:
        size = closing_for(targets, rig)
        if size != RoseParams().close_px:
            t = time.perf_counter()
            segs = tuple(segment_rose(img, RoseParams(close_px=size)) for img in images)
            seg_s += time.perf_counter() - t
            targets, matches, again_s = localize(images, rig, segs, crop, p=p)
            match_s += again_s
    t3 = time.perf_counter()
    timing = {
        "segment": seg_s * 1e3,
        "match": match_s * 1e3,
        "triangulate": (t3 - t0 - seg_s - match_s) * 1e3,
        "total": (t3 - t0) * 1e3,
    }
    return Localization(tuple(targets), segs, matches, timing, m)


def closing_for(targets: Sequence[Target], rig: Rig) -> int:
    """The rose closing's size [px, odd] for the image scale at these targets: f / depth, the
    median over the targets and their cameras, against the scale the default closing was set
    for (`CLOSE_AT_PX_PER_M`, `CLOSE_SCALE_EXPONENT`). Fewer than `CLOSE_MIN_TARGETS` targets:
    the default closing."""
    default = RoseParams().close_px
    if len(targets) < CLOSE_MIN_TARGETS:
        return default
    scales = [
        rig[c].K[0, 0] / float(rig[c].depth(np.asarray(t.position)[None])[0])
        for t in targets
        for c in t.cameras
    ]
    size = default * (float(np.median(scales)) / CLOSE_AT_PX_PER_M) ** CLOSE_SCALE_EXPONENT
    return max(3, 2 * round((size - 1) / 2) + 1)


def _fused(
    images: Sequence[U8Array],
    rig: Rig,
    segs: Sequence[Segmentation],
    crop: str,
    p: PipelineParams,
) -> tuple[list[Target], tuple[Match, ...], float]:
    """The `FUSED` method: the stereo pipeline on each of the rig's nearest pairs and the
    multi-camera matcher on all the cameras, their targets fused (`vision.fuse`)."""
    sources: list[list[Target]] = []
    matches: list[Match] = []
    match_s = 0.0
    pairs = stereo_pairs(rig)
    for pair in pairs:
        views = ([images[c] for c in pair], rig.subset(pair), [segs[c] for c in pair])
        ts, ms, dt = _localize(*views, crop, "epipolar", p)
        match_s += dt
        sources.append([replace(t, cameras=tuple(pair[c] for c in t.cameras)) for t in ts])
        matches += [replace(mt, cameras=tuple(pair[c] for c in mt.cameras)) for mt in ms]
    ts, ms, dt = _localize(images, rig, segs, crop, "multi", p)
    sources.append(ts)
    # a bloom's place from the pairs along the image rows when they found it (a rose head is
    # wider than tall), else from the other pairs, else from the multi-camera matcher
    rank = [0 if along_rows(rig, pair) else 1 for pair in pairs] + [2]
    return fuse_targets(rig, sources, rank), (*matches, *ms), match_s + dt


def _localize(
    images: Sequence[U8Array],
    rig: Rig,
    segs: Sequence[Segmentation],
    crop: str,
    method: str,
    p: PipelineParams,
) -> tuple[list[Target], tuple[Match, ...], float]:
    """Match the segmented views with a method and triangulate: the targets, the matches and
    the matching's wall time [s] (the rest is triangulation and checks)."""
    t1 = time.perf_counter()
    split_merged = SPLIT_MERGED[crop] if p.split_merged is None else p.split_merged
    min_size = MIN_SIZE_M[crop] if p.min_size_m is None else p.min_size_m
    sep = _split_min_sep(p)
    # with the cut-bloom fit, the border check applies only to targets the fit cannot centre
    p_check = replace(p, max_border_frac=np.inf) if p.fit_cut else p
    # with the ends giving the disparity, the alignment only measures the agreement: coarser
    align = AlignParams(edges=True, step_px=0.5) if p.edges else AlignParams(edges=False)
    matches = tuple(get_matcher(method)(rig, segs, images))
    if p.align:
        # with the ends, the images let an occluder's end be told from the bloom's own
        views = images if p.edges else None
        matches = tuple(refine_match(rig, segs, mt, align, views, p.ends) for mt in matches)
    t2 = time.perf_counter()
    min_agreement = MIN_AGREEMENT[crop] if p.min_agreement is None else p.min_agreement
    second = NEIGHBOUR_AGREEMENT[crop] if p.neighbour_agreement is None else p.neighbour_agreement
    low = min_agreement if second is None else min(second, min_agreement)
    dropped = [mt for mt in matches if p.align and mt.agreement < low]
    kept = [mt for mt in matches if not (p.align and mt.agreement < low)]
    # triangulate the matches of each camera set at once (vectorised over the matches)
    groups: dict[tuple[int, ...], list[int]] = {}
    for k, mt in enumerate(kept):
        groups.setdefault(mt.cameras, []).append(k)
    tris: list[Triangulation | None] = [None] * len(kept)
    for cam_ids, ks in groups.items():
        pix = np.stack([kept[k].pixels for k in ks])
        for k, one in zip(ks, triangulate_many([rig[c] for c in cam_ids], pix), strict=True):
            tris[k] = one
    # regions in no match, per camera (partners for a bloom that one view merges with another)
    used: list[set[int]] = [set() for _ in rig.cameras]
    for mt in matches:
        for c, k in zip(mt.cameras, mt.regions, strict=True):
            used[c].add(k)
    unmatched = [
        [k for k in range(len(sg.regions)) if k not in used[c]] for c, sg in enumerate(segs)
    ]
    # (target, match, depth in each matched camera, agreement below min_agreement)
    found: list[tuple[Target, Match | None, FloatArray, bool]] = []
    # of merged blooms (split_merged); no match for those that no match proposed
    halves: list[tuple[Target, Match | None, FloatArray, bool]] = []
    for mt, tri in zip(kept, tris, strict=True):
        assert tri is not None
        cams = [rig[c] for c in mt.cameras]
        depths = _usable_depths(cams, tri, p)
        if depths is None or _undersize(segs, mt, cams, depths, min_size):
            continue
        # two blooms at two depths, one above the other: cut at the step, whatever the size
        parts = _split_stacked(segs, rig, mt, p, min_agreement) if split_merged else []
        if not parts and not plausible_match(segs, rig, mt, depths, p_check):
            if split_merged:
                parts = _split_merged(segs, rig, mt, tri, depths, p)
                parts = parts or _split_one_view(segs, rig, mt, depths, p, unmatched)
                parts = parts or _split_merged(segs, rig, mt, tri, depths, p, all_views=False)
                halves += [(t, mt, z, False) for t, z in parts]
            continue
        if split_merged and not parts:
            parts = _merged_in_one_view(segs, rig, mt, p, unmatched, min_agreement)
        if parts:
            halves += [(t, mt, z, False) for t, z in parts]
            continue
        pos, pix = tri.position, mt.pixels
        if p.fit_cut:
            keep, fitted = centre_cut_bloom(segs, rig, mt, depths, p)
            if not keep:
                continue
            if fitted is not None:
                pos = fitted
                pix = np.vstack([c.project(pos[None])[0] for c in cams])
        target = Target(pos, mt.cameras, pix, tri.rms_px)
        found.append((target, mt, depths, p.align and mt.agreement < min_agreement))
    if split_merged:
        halves += [
            (t, None, z, False)
            for t, z in _split_unmatched(segs, rig, p, unmatched, dropped, min_agreement)
        ]
        halves += [
            (t, mt, z, False)
            for mt in dropped
            for t, z in _split_dropped(segs, rig, mt, p, min_agreement)
        ]
    # A half of a merged region that lies on a bloom matched on its own is that bloom again.
    whole = [np.asarray(t.position) for t, *_ in found]
    found += [
        h for h in halves if all(np.linalg.norm(np.asarray(h[0].position) - q) > sep for q in whole)
    ]
    # A weak match stays when an accepted target stands beside it, or when it stands alone.
    strong = [(t, z) for t, _, z, weak in found if not weak]
    lone = LONE_MIN_M[crop] if p.lone_min_m is None else p.lone_min_m
    targets = [
        t
        for t, mt, z, weak in found
        if not weak
        or (mt is not None and _beside_accepted(segs, mt, t, z, strong))
        or (lone is not None and _alone_at_depth(t, z, strong, lone))
    ]
    behind = CENTRE_BEHIND_M[crop] if p.centre_behind_m is None else p.centre_behind_m
    if behind:
        targets = [moved_back(t, rig, behind) for t in targets]
    return targets, matches, t2 - t1


def moved_back(t: Target, rig: Rig, distance_m: float) -> Target:
    """The target moved `distance_m` farther along the ray from its cameras' mean centre."""
    origin = np.mean([rig[c].centre for c in t.cameras], axis=0)
    ray = np.asarray(t.position) - origin
    pos = np.asarray(t.position) + distance_m * ray / np.linalg.norm(ray)
    return replace(t, position=pos)


def _beside_accepted(
    segs: Sequence[Segmentation],
    mt: Match,
    t: Target,
    depths: FloatArray,
    strong: Sequence[tuple[Target, FloatArray]],
) -> bool:
    """Whether an accepted target stands beside a weakly agreeing one, at its depth."""
    for c, k, uv, z in zip(mt.cameras, mt.regions, t.pixels, depths, strict=True):
        if k < 0:
            continue
        reach = NEIGHBOUR_RADII * segs[c].regions[k].radius
        for s, zs in strong:
            if c not in s.cameras:
                continue
            i = s.cameras.index(c)
            if (
                np.linalg.norm(s.pixels[i] - uv) <= reach
                and abs(float(zs[i]) - float(z)) <= NEIGHBOUR_DEPTH_M
            ):
                return True
    return False


def _alone_at_depth(
    t: Target, depths: FloatArray, strong: Sequence[tuple[Target, FloatArray]], min_m: float
) -> bool:
    """Whether a weak target stands farther than `min_m` from every accepted target, at their
    depth (within LONE_DEPTH_MARGIN_M of the accepted targets' depth span in each camera)."""
    if not strong:
        return False
    pos = np.asarray(t.position, dtype=float)
    if any(float(np.linalg.norm(np.asarray(s.position) - pos)) <= min_m for s, _ in strong):
        return False
    for c, z in zip(t.cameras, depths, strict=True):
        zs = [float(d[s.cameras.index(c)]) for s, d in strong if c in s.cameras]
        if not zs or not (
            min(zs) - LONE_DEPTH_MARGIN_M <= float(z) <= max(zs) + LONE_DEPTH_MARGIN_M
        ):
            return False
    return True


def border_pixels(r: Region, width: int, height: int) -> int:
    """Pixels of a region's mask on the image's outermost rows and columns."""
    x0, y0, x1, y1 = r.bbox
    n = 0
    if x0 == 0:
        n += int(r.mask[:, 0].sum())
    if x1 == width:
        n += int(r.mask[:, -1].sum())
    if y0 == 0:
        n += int(r.mask[0, :].sum())
    if y1 == height:
        n += int(r.mask[-1, :].sum())
    return n


def plausible_match(
    segs: Sequence[Segmentation], rig: Rig, mt: Match, depths: FloatArray, p: PipelineParams
) -> bool:
    """Size-at-depth and image-border checks of a triangulated match (see PipelineParams)."""
    for c, k, z in zip(mt.cameras, mt.regions, depths, strict=True):
        if k < 0:
            continue
        r = segs[c].regions[k]
        cam = rig[c]
        if _oversize(r, cam, float(z), p):
            return False
        diameter = 2.0 * np.sqrt(r.area / np.pi)
        limit = np.inf if p.max_border_frac is None else p.max_border_frac * diameter
        if border_pixels(r, cam.width, cam.height) > limit:
            return False
    return True


def _size_m(r: Region, cam: Camera, z: float) -> float:
    """A region's size at depth z: the square root of its area, back-projected [m]."""
    return float(np.sqrt(r.area) * z / cam.K[0, 0])


def _oversize(r: Region, cam: Camera, z: float, p: PipelineParams) -> bool:
    """Whether a region is larger than `max_size_m` at depth z."""
    return p.max_size_m is not None and _size_m(r, cam, z) > p.max_size_m


def _undersize(
    segs: Sequence[Segmentation],
    mt: Match,
    cams: Sequence[Camera],
    depths: FloatArray,
    min_m: float,
) -> bool:
    """Whether a matched region is smaller than `min_m` at its depth."""
    return min_m > 0 and any(
        k >= 0 and _size_m(segs[c].regions[k], cam, float(z)) < min_m
        for c, k, cam, z in zip(mt.cameras, mt.regions, cams, depths, strict=True)
    )


def _in_range(depths: FloatArray, p: PipelineParams) -> bool:
    return bool(np.all(depths >= p.near_m) and np.all(depths <= p.far_m))


def _crossed(order_a: float, order_b: float) -> bool:
    """Whether two halves' order along the epipolar lines [px] is reversed between the views,
    both clearly ordered (more than `SPLIT_ORDER_PX` apart; order_a 0: no order to keep)."""
    return order_a * order_b < 0 and min(abs(order_a), abs(order_b)) > SPLIT_ORDER_PX


def _across(e: FloatArray, d: FloatArray) -> float:
    """The component of d across the unit direction e (2-D cross product)."""
    return float(e[0] * d[1] - e[1] * d[0])


def _order_along(d: FloatArray, e: FloatArray) -> float:
    """Two halves' offset d along the lines e, when they stand more along than across them
    (side by side); else 0, no order to keep."""
    along = float(d @ e)
    return along if abs(along) > abs(_across(e, d)) else 0.0


def _match_regions(segs: Sequence[Segmentation], mt: Match) -> list[Region] | None:
    """The two regions of a stereo match, or None (more cameras, or a camera without one)."""
    if len(mt.cameras) != 2 or min(mt.regions) < 0:
        return None
    return [segs[c].regions[k] for c, k in zip(mt.cameras, mt.regions, strict=True)]


def _oversized(
    regions: Sequence[Region], cams: Sequence[Camera], depths: FloatArray, p: PipelineParams
) -> list[bool]:
    """Per view, whether its region is too large for one bloom at its depth (`_oversize`)."""
    return [_oversize(r, c, float(z), p) for r, c, z in zip(regions, cams, depths, strict=True)]


def _split_merged(
    segs: Sequence[Segmentation],
    rig: Rig,
    mt: Match,
    tri: Triangulation,
    depths: FloatArray,
    p: PipelineParams,
    all_views: bool = True,
    min_agreement: float = 0.0,
    whole: bool = True,
) -> list[tuple[Target, FloatArray]]:
    """Targets of the two blooms merged in a stereo match's regions (see `split_merged`): its
    regions are too large for one bloom at the match's depth in every view (`all_views`) or in
    one at least (the merged match's depth is itself uncertain). With `min_agreement`, a half
    whose silhouettes agree less than that gives no target, as a match's would not.

    Halves nearer than `SPLIT_MIN_SEP_M` to each other are one large bloom: its target is the
    whole match's (`whole`), or there is none.
    """
    if len(mt.cameras) != 2 or min(mt.regions) < 0:
        return []
    cams = [rig[c] for c in mt.cameras]
    regions = [segs[c].regions[k] for c, k in zip(mt.cameras, mt.regions, strict=True)]
    over = _oversized(regions, cams, depths, p)
    if not (all(over) if all_views else any(over)):
        return []
    # The cut along each region's long axis first; when its halves do not correspond (the
    # merged region's long axis differs between the views: two blooms stacked across the
    # epipolar lines, the pair wider than tall in one view), the cut across the lines, which
    # keeps the halves' rows in both views. Every half of a with every half of b; the pairing
    # of lower reprojection error wins. (The cut across the lines always corresponds across the
    # lines, so its error cannot rank it against the other.)
    _, e = epipolar_direction(cams[0], cams[1], regions[0].centroid)
    across = np.array([-e[1], e[0]])
    best: list[tuple[Region, Region, Triangulation]] = []
    for axis in (None, across):
        a, b = split_in_two(regions[0], axis=axis), split_in_two(regions[1], axis=axis)
        if a is None or b is None:
            continue
        ij = ((0, 0), (1, 1), (0, 1), (1, 0))
        tris = triangulate_many(cams, np.array([[a[i].centroid, b[j].centroid] for i, j in ij]))
        pairs = [(a[i], b[j], t) for (i, j), t in zip(ij, tris, strict=True)]
        # halves side by side along the lines keep their order in both views (the ordering
        # constraint): crossed, two halves on the same rows pair with no reprojection error
        # at a depth where no bloom is
        order_a = _order_along(a[1].centroid - a[0].centroid, e)
        pairings = [
            two
            for two in (pairs[:2], pairs[2:])
            if not _crossed(order_a, float((two[1][1].centroid - two[0][1].centroid) @ e))
        ]
        best = min(pairings, key=lambda two: max(t.rms_px for *_, t in two))
        if min(t.rms_px for *_, t in best) <= SPLIT_MAX_RMS_PX:
            break
    if not best:
        return []
    out = _half_targets(cams, mt.cameras, best, 0, p, min_agreement=min_agreement)
    apart = np.linalg.norm(out[0][0].position - out[1][0].position) if len(out) == 2 else np.inf
    if apart < _split_min_sep(p):
        return [(Target(tri.position, mt.cameras, mt.pixels, tri.rms_px), depths)] if whole else []
    return out


def _split_dropped(
    segs: Sequence[Segmentation],
    rig: Rig,
    mt: Match,
    p: PipelineParams,
    min_agreement: float,
) -> list[tuple[Target, FloatArray]]:
    """Targets of merged blooms in a match dropped for poor silhouette agreement, where the
    merge itself makes the silhouettes disagree.

    - Its regions too large for one bloom at the match's depth in both views: two blooms at
      two depths merged in both, which shift by two disparities (a wide baseline); split as a
      merged match is (`_split_merged`), each half agreeing at least `min_agreement`. Not
      when the image border cuts a region (no outer end for a half's disparity).
    - In one view only: the farther of two blooms hidden behind the nearer in the other view.
      Parallax hides a bloom behind another along the epipolar lines, so that view's region
      is cut in two along them, each half paired with the other view's region
      (`_half_targets`, with `min_agreement`), and the nearer half's target kept: the bloom
      in front is the one that both views show.
    """
    regions = _match_regions(segs, mt)
    if regions is None:
        return []
    cams = [rig[c] for c in mt.cameras]
    tri = triangulate_many(cams, mt.pixels[None])[0]
    depths = _usable_depths(cams, tri, p)
    if depths is None:
        return []
    over = _oversized(regions, cams, depths, p)
    if all(over):
        if any(border_pixels(r, c.width, c.height) for r, c in zip(regions, cams, strict=True)):
            return []
        # halves too near each other are one large bloom: the dropped match itself, no target
        return _split_merged(
            segs, rig, mt, tri, depths, p, min_agreement=min_agreement, whole=False
        )
    if not any(over):
        return []
    m = 0 if over[0] else 1  # the view that merges
    _, e = epipolar_direction(cams[0], cams[1], regions[0].centroid)
    parts = split_in_two(regions[m], axis=e)
    if parts is None:
        return []
    pairs = [(h, regions[1]) if m == 0 else (regions[0], h) for h in parts]
    tris = triangulate_many(cams, np.array([[a.centroid, b.centroid] for a, b in pairs]))
    best = [(a, b, t) for (a, b), t in zip(pairs, tris, strict=True)]
    out = _half_targets(cams, mt.cameras, best, m, p, SPLIT_MAX_RMS_PX, min_agreement)
    return [min(out, key=lambda tz: float(np.mean(tz[1])))] if out else []


def _usable_depths(
    cams: Sequence[Camera], tri: Triangulation, p: PipelineParams
) -> FloatArray | None:
    """A match's depth in each of its cameras, or None when its triangulation failed, its
    reprojection error exceeds `max_reprojection_px` or a depth lies out of range."""
    if not np.all(np.isfinite(tri.position)) or tri.rms_px > p.max_reprojection_px:
        return None
    depths = np.array([c.depth(tri.position[None])[0] for c in cams])
    return depths if _in_range(depths, p) else None


def _split_min_sep(p: PipelineParams) -> float:
    """`PipelineParams.split_min_sep_m` (`run_pipeline` resolves it; unresolved, the default)."""
    return SPLIT_MIN_SEP_M if p.split_min_sep_m is None else p.split_min_sep_m


def _split_stacked(
    segs: Sequence[Segmentation],
    rig: Rig,
    mt: Match,
    p: PipelineParams,
    min_agreement: float = 0.0,
) -> list[tuple[Target, FloatArray]]:
    """Targets of two blooms one above the other across the epipolar lines, at depths the
    silhouette ends' disparity steps between (`Match.depth_step`), merged in both views: each
    view's region is cut along the lines at the step and the parts on the same side of the cut
    are paired (`_half_targets`: each takes the disparity of its own outline's ends). A part
    whose silhouettes agree less than `min_agreement` at that disparity gives no target, as a
    match's would not."""
    regions = _match_regions(segs, mt)
    if regions is None or mt.depth_step is None:
        return []
    cams = [rig[c] for c in mt.cameras]
    _, n, q0 = line_frame(cams[0], cams[1], regions[0], regions[1])
    a = cut_region(regions[0], regions[0].centroid + mt.depth_step * n, n)
    b = cut_region(regions[1], q0 + mt.depth_step * n, n)
    if a is None or b is None:
        return []
    tris = triangulate_many(cams, np.array([[a[i].centroid, b[i].centroid] for i in (0, 1)]))
    pairs = [(a[i], b[i], tris[i]) for i in (0, 1)]
    return _half_targets(cams, mt.cameras, pairs, 0, p, min_agreement=min_agreement)


def _half_targets(
    cams: Sequence[Camera],
    cam_ids: tuple[int, ...],
    best: Sequence[tuple[Region, Region, Triangulation]],
    split_view: int,
    p: PipelineParams,
    max_rms_px: float = SPLIT_MAX_RMS_PX,
    min_agreement: float = 0.0,
) -> list[tuple[Target, FloatArray]]:
    """Targets of paired halves (region in camera 0, region in camera 1, their centroids'
    triangulation), the halves cut from `split_view`'s region(s), that pass the checks (with
    `min_agreement`, also a match's: silhouettes agreeing at least that at the half's pixel)."""
    # The halves' disparity comes from the ends of their outline on the epipolar lines, as a
    # whole bloom's does (`edge_pixel`), not from their centroids: the split cuts the two views
    # at different places when a leaf or the other bloom hides a different part in each (such
    # centroids were 30-40 mm off in depth). Halves stacked across the lines (one above the
    # other in a side-by-side rig) have their own outline at both ends of each line; halves side
    # by side only at their outer end, the inner one being the split's cut.
    views = [(ra, rb) for ra, rb, _ in best]
    d = views[1][split_view].centroid - views[0][split_view].centroid
    _, e = epipolar_direction(cams[0], cams[1], best[0][0].centroid)
    sides: tuple[int | None, int | None] = (None, None)  # both ends
    if abs(_across(e, d)) <= abs(float(e @ d)):  # side by side along e
        sides = (0, 1) if float(e @ d) > 0 else (1, 0)
    out = []
    for (ra, rb, half), side in zip(best, sides, strict=True):
        if not np.all(np.isfinite(half.position)) or half.rms_px > max_rms_px:
            continue
        pix = np.array([ra.centroid, rb.centroid])
        ep = edge_pixel(cams[0], cams[1], ra, rb, p.ends, side=side) if p.edges else None
        if ep is not None:
            pix[1] = ep
            half = triangulate_many(cams, pix[None])[0]
        z = np.array([c.depth(half.position[None])[0] for c in cams])
        if not _in_range(z, p) or any(
            _oversize(r, c, float(zi), p) for r, c, zi in zip((ra, rb), cams, z, strict=True)
        ):
            continue
        if min_agreement > 0 and silhouette_agreement(ra, rb, pix[1]) < min_agreement:
            continue
        out.append((Target(half.position, cam_ids, pix, half.rms_px), z))
    return out


def _split_one_view(
    segs: Sequence[Segmentation],
    rig: Rig,
    mt: Match,
    depths: FloatArray,
    p: PipelineParams,
    unmatched: Sequence[Sequence[int]],
    m: int | None = None,
    min_agreement: float = 0.0,
) -> list[tuple[Target, FloatArray]]:
    """Targets of two blooms that one view of a stereo match merges and the other separates.

    The match's region in view `m` (None: the one view whose region is too large for one bloom
    at the match's depth, if only one is) is cut in two
    (`split_in_two`) and its halves paired with the match's region in the other view and one
    of that view's unmatched regions (`unmatched[c]`: region indices of camera c in no match),
    the pairing of lowest reprojection error that keeps side-by-side halves in order (with
    `min_agreement`, only halves whose silhouettes agree at least that, `_half_targets`).
    """
    regions = _match_regions(segs, mt)
    if regions is None:
        return []
    cams = [rig[c] for c in mt.cameras]
    if m is None:
        over = _oversized(regions, cams, depths, p)
        if over[0] == over[1]:
            return []
        m = 0 if over[0] else 1  # the view that merges
    others = [segs[mt.cameras[1 - m]].regions[k] for k in unmatched[mt.cameras[1 - m]]]
    if not others:
        return []
    partners = [pq for rc in others for pq in ((regions[1 - m], rc), (rc, regions[1 - m]))]
    worst, best = _pair_halves(cams, regions[m], m, regions[0].centroid, partners)
    if worst > SPLIT_ONE_VIEW_RMS_PX:
        return []
    return _half_targets(cams, mt.cameras, best, m, p, SPLIT_ONE_VIEW_RMS_PX, min_agreement)


def _pair_halves(
    cams: Sequence[Camera],
    region: Region,
    m: int,
    uv0: FloatArray,
    partners: Sequence[tuple[Region, Region]],
) -> tuple[float, list[tuple[Region, Region, Triangulation]]]:
    """The lowest reprojection error, and its pairing, of view m's region cut in two (the long
    axis, and across the lines through camera 0's pixel uv0) with a pair of the other view's
    regions (`partners`, in order), that keeps side-by-side halves in order."""
    _, e = epipolar_direction(cams[0], cams[1], uv0)
    best: list[tuple[Region, Region, Triangulation]] = []
    worst = np.inf
    # both cuts: the other view's two regions show how the blooms stand, and the pairing of
    # lowest reprojection error picks the cut
    for axis in (None, np.array([-e[1], e[0]])):
        halves = split_in_two(region, axis=axis)
        if halves is None:
            continue
        order_m = _order_along(halves[1].centroid - halves[0].centroid, e)
        for two in partners:
            if _crossed(order_m, float((two[1].centroid - two[0].centroid) @ e)):
                continue
            pairs = [(h, q) if m == 0 else (q, h) for h, q in zip(halves, two, strict=True)]
            tris = triangulate_many(cams, np.array([[a.centroid, b.centroid] for a, b in pairs]))
            rms = max(t.rms_px for t in tris)
            if rms < worst:
                worst, best = rms, [(a, b, t) for (a, b), t in zip(pairs, tris, strict=True)]
    return worst, best


def _split_unmatched(
    segs: Sequence[Segmentation],
    rig: Rig,
    p: PipelineParams,
    unmatched: Sequence[Sequence[int]],
    dropped: Sequence[Match] = (),
    min_agreement: float = 0.0,
) -> list[tuple[Target, FloatArray]]:
    """Targets of two blooms that one view merges into a region in no match, while the other
    view shows them apart as two regions in no match (the merged region's centroid, between
    the blooms, lies on neither's epipolar line, so no match was proposed); or that one view
    merges into the region of a match `dropped` for poor silhouette agreement (a merged region
    against one bloom), the other bloom's region in the other view in no match.

    A region is cut in two (`_pair_halves`) when two regions of the other view lie within its
    reach across the epipolar lines and their areas add up to its own (`UNMATCHED_AREA_SUM`:
    the blooms may hide a little of each other). Those two may not touch the image border (a
    region the border cuts has no whole area to add); the region cut in two may, since the
    border only lowers its area, and the sum must still hold.
    The pairing of lowest reprojection error, at most `SPLIT_ONE_VIEW_RMS_PX`, each half's
    silhouette agreeing with its partner's at least `min_agreement` (as a match's must), gives
    the halves' targets; each region takes part in one split at most.
    """
    if len(rig) != 2:
        return []
    cams = list(rig.cameras)

    def inside(c: int, r: Region) -> bool:  # a partner the border cuts has no whole area
        return border_pixels(r, cams[c].width, cams[c].height) == 0

    free = [[r for k in unmatched[c] if inside(c, r := segs[c].regions[k])] for c in (0, 1)]
    splits: list[tuple[float, int, Region, list[tuple[Region, Region, Triangulation]]]] = []
    for m in (0, 1):
        for k in unmatched[m]:
            r = segs[m].regions[k]
            splits += _split_merge(cams, r, m, None, free[1 - m], min_agreement)
    for mt in dropped:
        regions = _match_regions(segs, mt)
        if regions is None or not all(
            inside(c, r) for c, r in zip(mt.cameras, regions, strict=True)
        ):
            continue
        m = int(np.argmax([r.area for r in regions]))
        splits += _split_merge(cams, regions[m], m, regions[1 - m], free[1 - m], min_agreement)
    # each region in one split at most: the best-fitting first
    out: list[tuple[Target, FloatArray]] = []
    taken: set[int] = set()
    for _, m, r, best in sorted(splits, key=lambda x: x[0]):
        ids = {id(r)} | {id(a if m == 1 else b) for a, b, _ in best}
        if ids & taken:
            continue
        taken |= ids
        out += _half_targets(cams, (0, 1), best, m, p, SPLIT_ONE_VIEW_RMS_PX)
    return out


def _split_merge(
    cams: Sequence[Camera],
    r: Region,
    m: int,
    fixed: Region | None,
    others: Sequence[Region],
    min_agreement: float,
) -> list[tuple[float, int, Region, list[tuple[Region, Region, Triangulation]]]]:
    """View m's region r cut in two and paired with two of the other view's regions (`fixed`
    and one of `others`, or two of `others`) whose areas add up to its own: [(reprojection
    error, m, r, the pairing)] when that error is at most `SPLIT_ONE_VIEW_RMS_PX` and every
    pair's silhouettes agree at least `min_agreement`, else []."""
    reach = np.sqrt(r.area / np.pi)
    near = [
        q
        for q in others
        if q.area < r.area and _across_lines(cams, m, r.centroid, q.centroid) <= reach
    ]
    if fixed is None:
        two = list(itertools.permutations(near, 2))
    else:
        two = [pq for q in near for pq in ((fixed, q), (q, fixed))]
    partners = [(a, b) for a, b in two if _adds_up(r, a, b)]
    if not partners:
        return []
    uv0 = r.centroid if m == 0 else partners[0][0].centroid
    worst, best = _pair_halves(cams, r, m, uv0, partners)
    if worst > SPLIT_ONE_VIEW_RMS_PX:
        return []
    # a wrong pairing of halves and whole blooms shows in their shapes (measured: kept pairs
    # 0.89-0.99, the pairings 30-840 mm off 0.67-0.79 at their worst half)
    if any(align_pixel(cams[0], cams[1], a, b)[1] < min_agreement for a, b, _ in best):
        return []
    return [(worst, m, r, best)]


def _across_lines(cams: Sequence[Camera], m: int, uv_m: FloatArray, uv_o: FloatArray) -> float:
    """The distance [px] of the other view's pixel uv_o from the epipolar line of view m's
    pixel uv_m."""
    p0, e = epipolar_direction(cams[m], cams[1 - m], uv_m)
    return abs(_across(e, uv_o - p0))


def _merged_in_one_view(
    segs: Sequence[Segmentation],
    rig: Rig,
    mt: Match,
    p: PipelineParams,
    unmatched: Sequence[Sequence[int]],
    min_agreement: float = 0.0,
) -> list[tuple[Target, FloatArray]]:
    """Both halves' targets when one view's region of a stereo match holds two blooms that the
    other view shows apart, their halves paired with the other view's region and an unmatched
    one there (`_split_one_view`): when that region is much the larger (`SPLIT_AREA_RATIO`),
    or else when an unmatched region of the other view lies inside it (`_partner_inside`) and
    the halves agree as a match must (`min_agreement`); else none."""
    regions = _match_regions(segs, mt)
    if regions is None:
        return []
    areas = [r.area for r in regions]
    m = int(np.argmax(areas))
    guard = 0.0
    if max(areas) < SPLIT_AREA_RATIO * min(areas):
        if not _partner_inside(segs, mt, regions, m, unmatched):
            return []
        guard = min_agreement
    parts = _split_one_view(segs, rig, mt, np.zeros(2), p, unmatched, m, guard)
    return parts if len(parts) == 2 else []


def _partner_inside(
    segs: Sequence[Segmentation],
    mt: Match,
    regions: Sequence[Region],
    m: int,
    unmatched: Sequence[Sequence[int]],
) -> bool:
    """Whether a region in no match of the other view than m, carried into view m by the
    match's disparity, has its centroid inside view m's region, and with the match's region
    there makes up its area: their sum over it within `UNMATCHED_AREA_SUM`'s bounds (the
    merged area 0.87-1.67 times the sum; the merged-over-sum ratio of `_adds_up` measured one
    false target more on rose_dense 0-35, nothing else changed)."""
    c = mt.cameras[1 - m]
    shift = mt.pixels[m] - mt.pixels[1 - m]
    lo, hi = UNMATCHED_AREA_SUM
    return any(
        lo <= (regions[1 - m].area + r.area) / regions[m].area <= hi
        and region_at(segs[mt.cameras[m]], r.centroid + shift) == mt.regions[m]
        for r in (segs[c].regions[k] for k in unmatched[c])
    )


def _adds_up(merged: Region, a: Region, b: Region) -> bool:
    """Whether two regions' areas add up to a merged one's (`UNMATCHED_AREA_SUM`: its area
    over theirs; the blooms hide a little of each other where they overlap)."""
    lo, hi = UNMATCHED_AREA_SUM
    return lo <= merged.area / (a.area + b.area) <= hi


def solidity(r: Region) -> float:
    """Area over convex-hull area of a region (the hull grown by half a pixel all round)."""
    c, _ = cv2.findContours(r.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(max(c, key=len))
    return float(r.area / max(1.0, cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True)))


def centre_cut_bloom(
    segs: Sequence[Segmentation], rig: Rig, mt: Match, depths: FloatArray, p: PipelineParams
) -> tuple[bool, FloatArray | None]:
    """Whether to keep a target, and its position when its region touches the image border.

    Per camera, the centre is the fitted bloom ellipse's (`vision.shape.fit_bloom`) when the
    region touches the border and the fit is well-conditioned (at most `max_fits` cameras
    are fitted; further cut cameras are skipped), else the region's centroid; the position is
    the mean of these centres back-projected at the cameras' depths (of the fitted ones only
    when a camera's region runs along the border beyond the limit without a fit). Returns
    (True, None) when no fit was used (keep the triangulated position), and (False, None) when
    a region that runs along the border for more than `max_border_frac` of its diameter has no
    well-conditioned fit (its centre lies beyond the image, unknown).
    """
    centres: list[FloatArray] = []
    fitted: list[FloatArray] = []
    failed = False
    prev: tuple[BloomFit, FloatArray] | None = None  # a fit, and its offset to the match pixel
    views = []
    for c, k, z, uv in zip(mt.cameras, mt.regions, depths, mt.pixels, strict=True):
        if k >= 0:
            r = segs[c].regions[k]
            b = float(border_pixels(r, rig[c].width, rig[c].height))
            if b == 0 and p.fit_below_solidity > 0 and solidity(r) < p.fit_below_solidity:
                b = 1e-9  # fitted like a cut one, never counted as cut beyond the limit
            views.append((b / (2.0 * np.sqrt(r.area / np.pi)), c, r, b, float(z), uv))
    if all(v[3] == 0 for v in views):
        return True, None  # no view touches the border: nothing to fit
    # the views least cut by the border first: the likeliest well-conditioned fit
    views.sort(key=lambda v: (v[0], v[1]))
    for _, c, r, on_border, z, uv in views:
        cam = rig[c]
        centre = r.centroid
        if on_border > 0:
            if len(fitted) >= p.max_fits:
                continue  # enough cameras' fits give the centre
            # another camera's fit, moved by the match's correspondence, starts this one
            start = None if prev is None else (prev[0], uv + prev[1])
            fit = fit_bloom(
                r, cam.width, cam.height, float(cam.K[0, 0]), float(z), segs[c].foreground,
                p.bloom_fit, start,
            )  # fmt: skip
            if fit is not None and fit.ok:
                fitted.append(cam.back_project_depth(fit.centre[None], z)[0])
                prev = (fit, fit.centre - uv)
                continue
            diameter = 2.0 * np.sqrt(r.area / np.pi)
            limit = np.inf if p.max_border_frac is None else p.max_border_frac * diameter
            failed |= on_border > limit
        centres.append(cam.back_project_depth(centre[None], z)[0])
    if fitted:
        # the cameras whose fit determined the centre; the others' centroids when they are not
        # cut by the border beyond the limit
        return True, np.asarray(np.mean(fitted if failed else fitted + centres, axis=0))
    return (False, None) if failed else (True, None)


def localize(
    images: Sequence[U8Array], rig: Rig, crop: str = "rose", method: str | None = None
) -> list[Target]:
    """3D targets (world frame) from one image per camera.

    Args:
        images: One BGR uint8 image (H, W, 3) per camera, in rig order.
        rig: The calibrated cameras (n >= 2).
        crop: "rose" (a target per bloom) or "litchi" (a target per fruit).
        method: "epipolar", "ncc", "multi" or "fused" (3+ cameras); None takes the crop's
            measured default.
    """
    return list(run_pipeline(images, rig, crop, method).targets)


def localize_timed(
    images: Sequence[U8Array], rig: Rig, crop: str = "rose", method: str | None = None
) -> tuple[list[Target], dict[str, float]]:
    """As `localize`, also returning timing_ms {segment, match, triangulate, total} [ms]."""
    loc = run_pipeline(images, rig, crop, method)
    return list(loc.targets), dict(loc.timing_ms)


def answer(loc: Localization) -> dict[str, Any]:
    """The localisation answer document (DESIGN.md) of one run."""
    return {
        "targets": [t.to_dict() for t in loc.targets],
        "timing_ms": {k: round(v, 3) for k, v in loc.timing_ms.items()},
    }
