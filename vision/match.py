"""Correspondence of segmented regions between calibrated cameras (rectified or not).

Three matchers, after the papers (../shared/papers/README.md):

- `match_rose` (Rosa damascena paper): the epipolar line of a region's centroid, the shape
  overlap of the two regions when their centroids are laid on each other, and the ordering
  constraint along the epipolar direction.
- `match_ncc` (litchi paper): the region's label template (its image patch, masked by the
  region) is slid along the epipolar line in the other image; the normalised cross-correlation
  peak gives the corresponding pixel.
- `match_multi` (multi-camera paper): a loosely held epipolar constraint with tolerance d; a
  camera is matched only when exactly one candidate lies within d of the epipolar line; the
  greatest mutually consistent subset of matched cameras is kept. Works for any n >= 2 cameras.

Pixels in a `Match` are measured (distorted) pixels; epipolar geometry is evaluated on ideal
(undistorted) pixels internally.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from vision.camera import Camera, FloatArray, Rig
from vision.errors import VisionError
from vision.segment import Region, Segmentation, U8Array, long_axis


@dataclass(frozen=True)
class Match:
    """One object seen in several cameras.

    Attributes:
        cameras: Indices of the cameras (rig order, ascending).
        regions: Index of the region in each camera's segmentation (-1 when the pixel came from
            template matching rather than from a region of that camera).
        pixels: (n, 2) measured pixels [px], one per camera.
        score: Matcher-specific quality (overlap, NCC, or minus the summed epipolar distance).
        agreement: Lowest silhouette correlation after alignment (`refine_match`), else NaN.
        depth_step: With the silhouette ends of a stereo match, where their disparity steps
            across the epipolar lines (`Ends.step`), else None.
    """

    cameras: tuple[int, ...]
    regions: tuple[int, ...]
    pixels: FloatArray
    score: float
    agreement: float = float("nan")
    depth_step: float | None = None


@dataclass(frozen=True)
class DepthRange:
    """The working range along each optical axis [m]: candidates outside it are rejected."""

    near_m: float = 0.2
    far_m: float = 3.0


@dataclass(frozen=True)
class RoseMatchParams:
    """Epipolar + overlap + ordering matching.

    Attributes:
        tol_px: Epipolar distance tolerance, constant part [px].
        tol_radius_frac: ... plus this fraction of the region radius (occlusion moves centroids).
        min_overlap: Minimum intersection-over-union of the centroid-aligned shapes.
        min_area_ratio: Minimum ratio of the smaller to the larger region area.
        depth: Working depth range.
    """

    tol_px: float = 3.0
    tol_radius_frac: float = 0.25
    min_overlap: float = 0.4
    min_area_ratio: float = 0.4
    depth: DepthRange = DepthRange()


@dataclass(frozen=True)
class NccMatchParams:
    """Label-template NCC along the epipolar line.

    Attributes:
        min_ncc: Minimum normalised cross-correlation of an accepted peak.
        band_px: Half-width of the band around the epipolar line searched [px].
        template_scale: Template half-size as a multiple of the region radius.
        max_template_px: Cap on the template half-size [px] (speed).
        require_foreground: The peak must lie on the other image's foreground mask.
        depth: Working depth range.
    """

    min_ncc: float = 0.6
    band_px: float = 2.0
    template_scale: float = 1.3
    max_template_px: int = 40
    require_foreground: bool = True
    depth: DepthRange = DepthRange()


@dataclass(frozen=True)
class MultiMatchParams:
    """Loosely held epipolar constraint.

    Attributes:
        d_px: Tolerance d: distance of a candidate centroid to the epipolar line [px].
        d_radius_frac: ... plus this fraction of the reference region's radius.
        depth: Working depth range.
    """

    d_px: float = 3.0
    d_radius_frac: float = 0.2
    depth: DepthRange = DepthRange()


# ---- geometry helpers -------------------------------------------------------------------------
def _ideal(cam: Camera, uv: FloatArray) -> FloatArray:
    if uv.size == 0 or not cam.has_distortion:
        return np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return cam.undistort_pixels(uv)


def _distort(cam: Camera, uv_ideal: FloatArray) -> FloatArray:
    """Ideal pixels (N, 2) -> measured (distorted) pixels of the same camera."""
    if not cam.has_distortion or uv_ideal.size == 0:
        return uv_ideal
    K = cam.K
    y = (uv_ideal[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv_ideal[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    xd = cam.distort_normalized(np.stack([x, y], 1))
    return np.stack(
        [K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2], K[1, 1] * xd[:, 1] + K[1, 2]], 1
    )


def epipolar_segments(
    cam_a: Camera, cam_b: Camera, uv_a: npt.ArrayLike, depth: DepthRange
) -> tuple[FloatArray, FloatArray]:
    """End points (N, 2), (N, 2) in ideal pixels of b of the rays of a's pixels over a depth range.

    The segment is the part of the epipolar line where a point in the working range projects; a
    candidate off the segment would lie nearer than `near_m` or farther than `far_m` from a.
    """
    pts = np.atleast_2d(np.asarray(uv_a, dtype=np.float64))
    n = pts.shape[0]
    # both ends at once: a's rays at the near and the far depth (`Camera.back_project_depth`)
    xn = cam_a.normalize(pts)
    z_a = np.repeat(np.array([depth.near_m, depth.far_m]), n)[:, None]
    X = (np.hstack([np.vstack([xn, xn]) * z_a, z_a]) - cam_a.t) @ cam_a.R
    # project without distortion (ideal pixels of b)
    Xc = X @ cam_b.R.T + cam_b.t
    z = np.maximum(Xc[:, 2], 1e-6)  # a point behind b: clamp onto the image plane's horizon
    xb, yb = Xc[:, 0] / z, Xc[:, 1] / z
    K = cam_b.K
    uv = np.stack([K[0, 0] * xb + K[0, 1] * yb + K[0, 2], K[1, 1] * yb + K[1, 2]], 1)
    return uv[:n], uv[n:]


def segment_distances(p0: FloatArray, p1: FloatArray, uv_b: FloatArray) -> FloatArray:
    """Distances (N, M) [px] of M points to N segments p0[i]-p1[i]."""
    if p0.shape[0] == 0 or uv_b.shape[0] == 0:
        return np.zeros((p0.shape[0], uv_b.shape[0]))
    d = p1 - p0
    L2 = np.maximum((d * d).sum(1), 1e-12)
    w = uv_b[None, :, :] - p0[:, None, :]
    s = np.clip((w * d[:, None, :]).sum(2) / L2[:, None], 0.0, 1.0)
    closest = p0[:, None, :] + s[..., None] * d[:, None, :]
    return np.asarray(np.linalg.norm(uv_b[None] - closest, axis=2))


def _line_coord(p0: FloatArray, p1: FloatArray, uv_b: FloatArray) -> FloatArray:
    """Position (N, M) of M points projected on N segment directions [px along the segment]."""
    d = p1 - p0
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.asarray(((uv_b[None, :, :] - p0[:, None, :]) * d[:, None, :]).sum(2))


def shape_overlap(ra: Region, rb: Region) -> float:
    """Intersection over union of two region masks laid with their centroids on each other."""
    # in Python floats (the same double arithmetic; round() is np.rint's half-to-even)
    (cax, cay), (cbx, cby) = ra.centroid.tolist(), rb.centroid.tolist()
    ox = round((cbx - rb.bbox[0]) - (cax - ra.bbox[0]))  # a's mask origin in b's mask frame
    oy = round((cby - rb.bbox[1]) - (cay - ra.bbox[1]))
    ha, wa = ra.mask.shape
    hb, wb = rb.mask.shape
    x0, y0 = max(0, ox), max(0, oy)
    x1, y1 = min(wb, ox + wa), min(hb, oy + ha)
    inter = 0
    if x1 > x0 and y1 > y0:
        sub_b = rb.mask[y0:y1, x0:x1]
        sub_a = ra.mask[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
        inter = int(np.count_nonzero(sub_a & sub_b))
    union = ra.area + rb.area - inter
    return inter / union if union > 0 else 0.0


# ---- (1) rose: epipolar + overlap + ordering --------------------------------------------------
def _match_pair_rose(
    cam_a: Camera, cam_b: Camera, seg_a: Segmentation, seg_b: Segmentation, p: RoseMatchParams
) -> list[tuple[int, int, float]]:
    ra, rb = seg_a.regions, seg_b.regions
    if not ra or not rb:
        return []
    ua = _ideal(cam_a, seg_a.centroids)
    ub = _ideal(cam_b, seg_b.centroids)
    p0, p1 = epipolar_segments(cam_a, cam_b, ua, p.depth)
    dist = segment_distances(p0, p1, ub)
    rad = np.array([r.radius for r in ra])
    tol = p.tol_px + p.tol_radius_frac * rad
    score = np.zeros(dist.shape)
    for i, j in zip(*np.nonzero(dist <= tol[:, None]), strict=True):
        a, b = ra[i], rb[j]
        if min(a.area, b.area) < p.min_area_ratio * max(a.area, b.area):
            continue
        ov = shape_overlap(a, b)
        if ov >= p.min_overlap:
            # overlap first; the epipolar distance breaks ties
            score[i, j] = ov - 0.01 * dist[i, j] / tol[i]
    # position of a's centroids along b's epipolar direction, and of b's
    coord_a = _line_coord(p0, p1, ua)
    coord_b = _line_coord(p0, p1, ub)
    return _assign_in_order(score, dist, tol, coord_a, coord_b, ORDER_BRANCHES)


# When the ordering constraint removes a pair of the assignment, the assignment is solved again
# without the removed pair, and again without the pair that removed it (this deep), and the
# order-respecting pairs of greatest summed score are kept: a wrong pairing of two alike
# regions can win the assignment, and the ordering then removes the right pairs with it.
# First looks (truth read for analysis only): litchi_default seeds 0-39, targets 654 -> 670,
# within 25 mm of a fruit 616 -> 630, > 40 mm off 20 -> 18, clusters with a target within
# 25 mm of one of their fruit 221 -> 224; rose_default seeds 0-19 with the harvest's settings:
# the same targets.
ORDER_BRANCHES = 3


def _ordering_keep(
    pairs: Sequence[tuple[int, int, float]],
    dist: FloatArray,
    tol: FloatArray,
    coord_a: FloatArray,
    coord_b: FloatArray,
) -> tuple[list[bool], tuple[int, int] | None]:
    """Ordering constraint: matches on (nearly) the same epipolar line keep their order.

    Returns which pairs are kept (a pair crossing one of higher score is removed) and the first
    removal (the higher-scoring pair, the removed pair), if any.
    """
    keep = [True] * len(pairs)
    first: tuple[int, int] | None = None
    if len(pairs) < 2:
        return keep, first
    i = np.array([q[0] for q in pairs])
    j = np.array([q[1] for q in pairs])
    # crossing[x, y]: x and y lie on (nearly) the same epipolar line, and their order along it
    # in a (measured in a's own image, via x's direction) differs from their order in b
    near = dist[i[:, None], j[None, :]] <= tol[i][:, None]
    sa = np.sign(coord_a[i, i][:, None] - coord_a[i[:, None], i[None, :]])
    sb = np.sign(coord_b[i, j][:, None] - coord_b[i[:, None], j[None, :]])
    crossing = (near & near.T & (sa != 0) & (sb != 0) & (sa != sb)).tolist()
    order = sorted(range(len(pairs)), key=lambda k: -pairs[k][2])
    for x, y in itertools.combinations(order, 2):
        if keep[x] and keep[y] and crossing[x][y]:
            keep[y] = False  # y has the lower score (order is by descending score)
            if first is None:
                first = (x, y)
    return keep, first


def _assign_in_order(
    score: FloatArray,
    dist: FloatArray,
    tol: FloatArray,
    coord_a: FloatArray,
    coord_b: FloatArray,
    branches: int,
) -> list[tuple[int, int, float]]:
    """The assignment of greatest score, then the ordering constraint (see ORDER_BRANCHES)."""
    rows, cols = linear_sum_assignment(-score)
    pairs = [(int(i), int(j), float(score[i, j])) for i, j in zip(rows, cols, strict=True)]
    pairs = [q for q in pairs if q[2] > 0]
    keep, first = _ordering_keep(pairs, dist, tol, coord_a, coord_b)
    best = [q for q, k in zip(pairs, keep, strict=True) if k]
    if first is None or branches <= 0:
        return best
    total = sum(q[2] for q in best)
    for k in first:
        i, j, _ = pairs[k]
        without = score.copy()
        without[i, j] = 0.0
        alt = _assign_in_order(without, dist, tol, coord_a, coord_b, branches - 1)
        alt_total = sum(q[2] for q in alt)
        if alt_total > total + 1e-9:
            best, total = alt, alt_total
    return best


def match_rose(
    rig: Rig,
    segs: Sequence[Segmentation],
    images: Sequence[U8Array] | None = None,
    params: RoseMatchParams | None = None,
) -> list[Match]:
    """Epipolar + shape overlap + ordering matching of camera 0 against every other camera.

    Args:
        rig: The cameras.
        segs: One segmentation per camera.
        images: Unused (uniform matcher signature).
        params: Tolerances.
    """
    del images
    p = params or RoseMatchParams()
    return _merge_reference(
        rig, segs, lambda j: _match_pair_rose(rig[0], rig[j], segs[0], segs[j], p)
    )


def _merge_reference(
    rig: Rig,
    segs: Sequence[Segmentation],
    pair_fn: Callable[[int], list[tuple[int, int, float]]],
    pixels_fn: Callable[[int, int, int], FloatArray] | None = None,
) -> list[Match]:
    """Merge pair matches (camera 0 -> camera j) into multi-camera matches by camera-0 region."""
    per_ref: dict[int, list[tuple[int, int, float]]] = {}
    for j in range(1, len(rig)):
        for i, k, s in pair_fn(j):
            per_ref.setdefault(i, []).append((j, k, s))
    out = []
    for i, obs in sorted(per_ref.items()):
        cams = (0, *[o[0] for o in obs])
        regs = (i, *[o[1] for o in obs])
        pix = [segs[0].regions[i].centroid]
        for j, k, _ in obs:
            pix.append(pixels_fn(i, j, k) if pixels_fn else segs[j].regions[k].centroid)
        out.append(Match(cams, regs, np.array(pix), float(np.mean([o[2] for o in obs]))))
    return out


# ---- (2) litchi: label-template NCC along the epipolar line ----------------------------------
def _grey(img: U8Array) -> npt.NDArray[np.float32]:
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), dtype=np.float32)


def _ncc_pair(
    cam_a: Camera,
    cam_b: Camera,
    seg_a: Segmentation,
    seg_b: Segmentation,
    img_a: U8Array,
    img_b: U8Array,
    p: NccMatchParams,
) -> list[tuple[int, FloatArray, float]]:
    """For each region of a, (region index, pixel in b, NCC) of its best template position."""
    if not seg_a.regions:
        return []
    ga, gb = _grey(img_a), _grey(img_b)
    H, W = gb.shape
    ua = _ideal(cam_a, seg_a.centroids)
    p0, p1 = epipolar_segments(cam_a, cam_b, ua, p.depth)
    # the search runs in b's measured image: distort the segment ends (a distorted epipolar line
    # is slightly curved; the band absorbs the bow over a short segment)
    p0, p1 = _distort(cam_b, p0), _distort(cam_b, p1)
    out: list[tuple[int, FloatArray, float]] = []
    for i, r in enumerate(seg_a.regions):
        h = int(min(p.max_template_px, max(4, round(p.template_scale * r.radius))))
        cu, cv_ = (round(float(c)) for c in r.centroid)
        if cu - h < 0 or cv_ - h < 0 or cu + h >= ga.shape[1] or cv_ + h >= ga.shape[0]:
            h = min(h, cu, cv_, ga.shape[1] - 1 - cu, ga.shape[0] - 1 - cv_)
        if h < 4:
            continue
        tmpl = ga[cv_ - h : cv_ + h + 1, cu - h : cu + h + 1]
        # the label template: the region's pixels (the rest of the patch is masked out)
        lab = np.zeros(tmpl.shape, np.uint8)
        x0, y0 = r.bbox[0] - (cu - h), r.bbox[1] - (cv_ - h)
        mh, mw = r.mask.shape
        ys, xs = (
            slice(max(0, y0), min(2 * h + 1, y0 + mh)),
            slice(max(0, x0), min(2 * h + 1, x0 + mw)),
        )
        lab[ys, xs] = r.mask[ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0]
        lab = np.asarray(cv2.dilate(lab, np.ones((5, 5), np.uint8)), dtype=np.uint8)
        if int(lab.sum()) < 16:
            continue
        a, b = p0[i], p1[i]
        # clip the search segment to the image (template centres must fit)
        lo = np.array([h, h], float)
        hi = np.array([W - 1 - h, H - 1 - h], float)
        seg = _clip_segment(a, b, lo, hi)
        if seg is None:
            continue
        a, b = seg
        band = p.band_px
        x_lo = int(np.floor(min(a[0], b[0]) - band)) - h
        x_hi = int(np.ceil(max(a[0], b[0]) + band)) + h
        y_lo = int(np.floor(min(a[1], b[1]) - band)) - h
        y_hi = int(np.ceil(max(a[1], b[1]) + band)) + h
        x_lo, y_lo = max(0, x_lo), max(0, y_lo)
        x_hi, y_hi = min(W - 1, x_hi), min(H - 1, y_hi)
        roi = gb[y_lo : y_hi + 1, x_lo : x_hi + 1]
        if roi.shape[0] < tmpl.shape[0] or roi.shape[1] < tmpl.shape[1]:
            continue
        res = _masked_ncc(roi, tmpl, lab)
        # keep only template centres within the band around the segment
        ry, rx = np.mgrid[0 : res.shape[0], 0 : res.shape[1]]
        centres = np.stack([rx.ravel() + x_lo + h, ry.ravel() + y_lo + h], 1).astype(float)
        dseg = segment_distances(a[None], b[None], centres)[0].reshape(res.shape)
        score = np.where(dseg <= band, res, -1.0)
        if p.require_foreground:
            fg = seg_b.foreground[
                y_lo + h : y_lo + h + res.shape[0], x_lo + h : x_lo + h + res.shape[1]
            ]
            score = np.where(fg > 0, score, -1.0)
        k = int(np.argmax(score))
        best = float(score.flat[k])
        if best < p.min_ncc:
            continue
        py, px = divmod(k, res.shape[1])
        dx = _parabola(score, py, px, axis=1)
        dy = _parabola(score, py, px, axis=0)
        uv_b = np.array([px + dx + x_lo + h, py + dy + y_lo + h], float)
        out.append((i, uv_b, best))
    return out


def _masked_ncc(
    roi: npt.NDArray[np.float32], tmpl: npt.NDArray[np.float32], mask: U8Array
) -> npt.NDArray[np.float32]:
    """Zero-mean NCC of a masked template over an image (TM_CCOEFF_NORMED with a mask)."""
    res = cv2.matchTemplate(roi, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask)
    return np.asarray(np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0), dtype=np.float32)


def _parabola(score: npt.NDArray[np.floating], y: int, x: int, axis: int) -> float:
    """Sub-pixel offset of a peak by a parabola through three samples along an axis."""
    if axis == 1:
        if x == 0 or x == score.shape[1] - 1:
            return 0.0
        lo, c, hi = score[y, x - 1], score[y, x], score[y, x + 1]
    else:
        if y == 0 or y == score.shape[0] - 1:
            return 0.0
        lo, c, hi = score[y - 1, x], score[y, x], score[y + 1, x]
    if min(lo, hi) < -0.5:
        return 0.0
    den = lo - 2 * c + hi
    return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5)) if den < 0 else 0.0


def _clip_segment(
    a: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """Liang-Barsky clip of segment a-b to the box lo..hi, or None if it misses."""
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(2):
        for pk, qk in ((-d[k], a[k] - lo[k]), (d[k], hi[k] - a[k])):
            if abs(pk) < 1e-12:
                if qk < 0:
                    return None
                continue
            t = qk / pk
            if pk < 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    if t0 > t1:
        return None
    return a + t0 * d, a + t1 * d


def match_ncc(
    rig: Rig,
    segs: Sequence[Segmentation],
    images: Sequence[U8Array] | None = None,
    params: NccMatchParams | None = None,
) -> list[Match]:
    """Label-template NCC matching along the epipolar line, camera 0 against every other camera.

    Args:
        rig: The cameras.
        segs: One segmentation per camera.
        images: One BGR image per camera (required).
        params: Thresholds.
    """
    if images is None:
        raise VisionError("match_ncc needs the images (template matching)")
    p = params or NccMatchParams()
    found: dict[int, dict[int, tuple[FloatArray, float]]] = {}
    for j in range(1, len(rig)):
        res = _ncc_pair(rig[0], rig[j], segs[0], segs[j], images[0], images[j], p)
        # one object per pixel of b: two templates on the same spot keep the better one
        res.sort(key=lambda q: -q[2])
        taken: list[tuple[FloatArray, float]] = []
        for i, uv, s in res:
            r = segs[0].regions[i].radius
            if any(np.linalg.norm(uv - t) < 0.7 * max(r, tr) for t, tr in taken):
                continue
            taken.append((uv, r))
            found.setdefault(i, {})[j] = (uv, s)
    out = []
    for i, obs in sorted(found.items()):
        cams = (0, *sorted(obs))
        pix = [segs[0].regions[i].centroid, *[obs[j][0] for j in sorted(obs)]]
        regs = (i, *[region_at(segs[j], obs[j][0]) for j in sorted(obs)])
        out.append(Match(cams, regs, np.array(pix), float(np.mean([o[1] for o in obs.values()]))))
    return out


def region_at(seg: Segmentation, uv: FloatArray) -> int:
    """Index of the region whose mask holds pixel uv, or -1."""
    u, v = round(float(uv[0])), round(float(uv[1]))
    for k, r in enumerate(seg.regions):
        x0, y0, x1, y1 = r.bbox
        if x0 <= u < x1 and y0 <= v < y1 and r.mask[v - y0, u - x0]:
            return k
    return -1


# ---- (3) multi-camera loosely held epipolar constraint ----------------------------------------
def match_multi(
    rig: Rig,
    segs: Sequence[Segmentation],
    images: Sequence[U8Array] | None = None,
    params: MultiMatchParams | None = None,
) -> list[Match]:
    """Loosely held epipolar matching over n >= 2 cameras.

    Every camera serves in turn as the reference. For a reference region, a camera is matched
    when exactly one of its regions lies within d of the epipolar line (segment over the working
    depth); the greatest subset of matched cameras whose candidates also satisfy the constraint
    pairwise is kept. Hypotheses are accepted greedily, most cameras first, each region used once.

    Args:
        rig: The cameras.
        segs: One segmentation per camera.
        images: Unused (uniform matcher signature).
        params: Tolerance d and depth range.
    """
    del images
    p = params or MultiMatchParams()
    n = len(rig)
    ideal = [_ideal(rig[c], segs[c].centroids) for c in range(n)]
    rad = [np.array([r.radius for r in s.regions]) for s in segs]
    # pairwise distance tables: D[(a, b)][i, k] = distance of b's region k to a's region i's line
    D: dict[tuple[int, int], FloatArray] = {}
    for a, b in itertools.permutations(range(n), 2):
        p0, p1 = epipolar_segments(rig[a], rig[b], ideal[a], p.depth)
        D[(a, b)] = segment_distances(p0, p1, ideal[b])

    def ok(a: int, i: int, b: int, k: int) -> bool:
        d = p.d_px + p.d_radius_frac * max(rad[a][i], rad[b][k])
        return bool(D[(a, b)][i, k] <= d and D[(b, a)][k, i] <= d)

    hyps: list[tuple[int, float, tuple[int, ...], tuple[int, ...]]] = []
    for ref in range(n):
        for i in range(len(segs[ref].regions)):
            cand: dict[int, int] = {}
            for c in range(n):
                if c == ref or len(segs[c].regions) == 0:
                    continue
                d = p.d_px + p.d_radius_frac * np.maximum(rad[ref][i], rad[c])
                within = np.nonzero(D[(ref, c)][i] <= d)[0]
                if len(within) == 1:  # the matched-camera rule: exactly one candidate
                    cand[c] = int(within[0])
            if not cand:
                continue
            cams = sorted(cand)
            best: tuple[int, ...] = ()
            for size in range(len(cams), 0, -1):
                for sub in itertools.combinations(cams, size):
                    if all(ok(x, cand[x], y, cand[y]) for x, y in itertools.combinations(sub, 2)):
                        best = sub
                        break
                if best:
                    break
            allc: tuple[int, ...] = tuple(sorted((ref, *best)))
            regs = tuple(i if c == ref else cand[c] for c in allc)
            cost = sum(
                D[(x, y)][regs[allc.index(x)], regs[allc.index(y)]]
                for x, y in itertools.permutations(allc, 2)
            )
            hyps.append((len(allc), float(cost), allc, regs))
    hyps.sort(key=lambda h: (-h[0], h[1]))
    used: set[tuple[int, int]] = set()
    out = []
    seen: set[tuple[tuple[int, ...], tuple[int, ...]]] = set()
    for size, cost, hcams, regs in hyps:
        key = (hcams, regs)
        if key in seen:
            continue
        seen.add(key)
        obs = set(zip(hcams, regs, strict=True))
        if obs & used:
            continue
        used |= obs
        pix = np.array([segs[c].regions[r].centroid for c, r in zip(hcams, regs, strict=True)])
        out.append(Match(hcams, regs, pix, -cost / max(1, size * (size - 1))))
    return out


MatchFn = Callable[[Rig, Sequence[Segmentation], Sequence[U8Array] | None], list[Match]]

MATCHERS: Mapping[str, MatchFn] = {
    "epipolar": match_rose,
    "ncc": match_ncc,
    "multi": match_multi,
}


def get_matcher(method: str) -> MatchFn:
    """The matcher of a method name; VisionError lists the valid names."""
    try:
        return MATCHERS[method]
    except KeyError:
        raise VisionError(
            f"unknown matching method {method!r} (choose from: {', '.join(MATCHERS)})"
        ) from None


# ---- silhouette alignment along the epipolar line --------------------------------------------
@dataclass(frozen=True)
class AlignParams:
    """Sub-pixel silhouette alignment of matched regions along the epipolar line.

    Attributes:
        search_radius_frac: Shifts searched either side of the centroid difference, as a
            fraction of the region radius.
        blur_px: Gaussian sigma that softens the binary masks (a smooth overlap peak) [px].
        step_px: Sampling step along the line [px].
        symmetric: Also align b onto a and average the two disparities (measured: no clear
            gain on the rendered scenes, so off by default; docs/vision.md).
        edges: Then take the disparity from the silhouette ends line by line (`edge_pixel`:
            robust to an occluder forming one side of the silhouette), when enough ends exist.
        edge_trust_agreement: With `edges`, keep the aligned pixel instead when the aligned
            silhouettes correlate at least this well (the views see the same outline, so the
            alignment is not biased by an occluder) ...
        edge_max_dev_px: ... and the ends' pixel lies farther than this from it [px]: an end
            that belongs to something else (a bloom behind, merged into the region in one
            view) moved the disparity. Measured on five rose scene sets (docs/vision.md).
    """

    search_radius_frac: float = 0.6
    blur_px: float = 1.0
    step_px: float = 0.25
    symmetric: bool = False
    edges: bool = True
    edge_trust_agreement: float = 0.92
    edge_max_dev_px: float = 3.5


def _soft_mask(
    r: Region, pad: int, sigma: float, outline_min_frac: float | None = None
) -> npt.NDArray[np.float32]:
    """The region's mask padded by `pad` and blurred; with `outline_min_frac`, its outline mask
    instead when that holds at least this fraction of its pixels (`EdgeParams`)."""
    mask = r.mask
    if (
        outline_min_frac is not None
        and r.outline is not None
        and int(np.count_nonzero(r.outline)) >= outline_min_frac * r.area
    ):
        mask = r.outline
    m = cv2.copyMakeBorder(mask.view(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    m = m.astype(np.float32)
    return np.asarray(cv2.GaussianBlur(m, (0, 0), sigma) if sigma > 0 else m, dtype=np.float32)


def epipolar_direction(
    cam_a: Camera, cam_b: Camera, uv_a: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The epipolar line in b's measured pixels of a's measured pixel uv_a: the point p0 of a's
    ray at 0.05 m and the unit direction e towards 50 m (the lines of the alignment).

    Without distortion, the ray's camera-b points are z (R_b R_a^T K_a^-1 [u, v, 1]) + c in one
    small product (the same points as `epipolar_segments`, to rounding).
    """
    near, far = 0.05, 50.0
    if cam_a.has_distortion or cam_b.has_distortion:
        ua = _ideal(cam_a, np.asarray(uv_a, float)[None])
        q0, q1 = epipolar_segments(cam_a, cam_b, ua, DepthRange(near, far))
        p0, p1 = _distort(cam_b, q0)[0], _distort(cam_b, q1)[0]
    else:
        # plain floats past the two products: numpy's overhead on (2, 3) arrays was most of
        # the time, and its element-wise arithmetic rounds as Python's does
        (a00, a01, a02), (_, a11, a12), _ = cam_a.K.tolist()
        (b00, b01, b02), (_, b11, b12), _ = cam_b.K.tolist()
        y = (float(uv_a[1]) - a12) / a11
        x = (float(uv_a[0]) - a02 - a01 * y) / a00
        M = cam_b.R @ cam_a.R.T
        m0, m1, m2 = (M @ np.array([x, y, 1.0])).tolist()
        c0, c1, c2 = (cam_b.t - M @ cam_a.t).tolist()
        uv = []
        for depth in (near, far):  # the ray's points in b's frame, projected
            z = max(depth * m2 + c2, 1e-6)  # behind b: clamped onto the horizon, as there
            xb, yb = (depth * m0 + c0) / z, (depth * m1 + c1) / z
            uv.append((b00 * xb + b01 * yb + b02, b11 * yb + b12))
        (u0, v0), (u1, v1) = uv
        du, dv = u1 - u0, v1 - v0
        nd = max(math.hypot(du, dv), 1e-12)
        return np.array([u0, v0]), np.array([du / nd, dv / nd])
    d = p1 - p0
    return p0, d / max(float(np.hypot(d[0], d[1])), 1e-12)


def line_frame(
    cam_a: Camera, cam_b: Camera, ra: Region, rb: Region
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The frame of the lines along which a's region is compared with b's: the epipolar
    direction e of a's centroid (towards larger depth), the normal n = (-e_y, e_x) across the
    lines, and q0, the point of a's centroid's epipolar line in b nearest b's centroid."""
    p0, e = epipolar_direction(cam_a, cam_b, ra.centroid)
    q0 = p0 + e * float((rb.centroid - p0) @ e)
    return e, np.array([-e[1], e[0]]), q0


def align_pixel(
    cam_a: Camera,
    cam_b: Camera,
    ra: Region,
    rb: Region,
    p: AlignParams | None = None,
    near: FloatArray | None = None,
    reach_px: float = 2.0,
) -> tuple[FloatArray, float]:
    """The pixel of b that corresponds to a's centroid, by silhouette alignment.

    a's mask is translated along the epipolar line of its centroid; the translation that best
    overlaps b's mask (normalised cross-correlation of the softened masks) maps a's centroid
    into b. Unlike the centroid of b, this is not moved by a part of the bloom that only one
    camera sees (a leaf in front of it in one view). With `near` (a pixel of b's), only the
    shifts within `reach_px` of its place along the line are searched: the peak near it.

    Returns:
        (2,) measured pixel of b [px], and the peak normalised correlation of the two softened
        masks (1 = the silhouettes agree; a leaf in front in one view only lowers it).
    """
    p = p or AlignParams()
    pad_a = int(np.ceil(3 * p.blur_px))
    ta = _soft_mask(ra, pad_a, p.blur_px)
    # a's centroid relative to the top-left of its (padded) soft mask
    ca_local = ra.centroid - np.array(ra.bbox[:2], float) + pad_a
    e, _, q0 = line_frame(cam_a, cam_b, ra, rb)  # q0, nearest b's centroid: the search centre
    if near is None:
        search = max(2.0, p.search_radius_frac * max(ra.radius, rb.radius))
        s = np.arange(-search, search + 1e-9, p.step_px)
    else:
        s = float((near - q0) @ e) + np.arange(-reach_px, reach_px + 1e-9, p.step_px)
    q = q0[None] + s[:, None] * e[None]
    tl_glob = q - ca_local[None]  # a's mask top-left in b's image coordinates
    lo_x, lo_y = tl_glob.min(0).tolist()
    hi_x, hi_y = tl_glob.max(0).tolist()
    ox, oy = math.floor(lo_x) - 1, math.floor(lo_y) - 1  # the canvas origin in b's image
    ch = math.ceil(hi_y) + 1 - oy + ta.shape[0]
    cw = math.ceil(hi_x) + 1 - ox + ta.shape[1]
    canvas = np.zeros((ch, cw), np.float32)
    tb = _soft_mask(rb, pad_a, p.blur_px)
    bx, by = rb.bbox[0] - pad_a - ox, rb.bbox[1] - pad_a - oy  # tb's origin in canvas
    x0, y0 = max(0, bx), max(0, by)
    x1, y1 = min(cw, bx + tb.shape[1]), min(ch, by + tb.shape[0])
    if x1 <= x0 or y1 <= y0:
        return np.asarray(rb.centroid, dtype=np.float64), 0.0
    canvas[y0:y1, x0:x1] = tb[y0 - by : y1 - by, x0 - bx : x1 - bx]
    # normalised correlation of the soft masks (measured better than the plain overlap on the
    # rendered scenes: docs/vision.md)
    corr = cv2.matchTemplate(canvas, ta, cv2.TM_CCORR_NORMED)
    tl = tl_glob - np.array([ox, oy], float)
    tx, ty = tl[:, 0], tl[:, 1]
    ok = (tx >= 0) & (ty >= 0) & (tx <= corr.shape[1] - 1) & (ty <= corr.shape[0] - 1)
    if not ok.any():
        return np.asarray(rb.centroid, dtype=np.float64), 0.0
    vals = cv2.remap(
        corr,
        tx.astype(np.float32)[None],
        ty.astype(np.float32)[None],
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )[0]
    vals = np.where(ok, vals, -1.0)
    k = int(np.argmax(vals))
    dk = 0.0
    # (float32 arithmetic on the correlation samples, as they come)
    if 0 < k < len(vals) - 1 and min(vals[k - 1], vals[k + 1]) > -0.5:
        den = vals[k - 1] - 2 * vals[k] + vals[k + 1]
        if den < 0:
            dk = float(np.clip(0.5 * (vals[k - 1] - vals[k + 1]) / den, -0.5, 0.5))
    return np.asarray(q0 + (s[k] + dk * p.step_px) * e, dtype=np.float64), float(vals[k])


def silhouette_agreement(
    ra: Region, rb: Region, pixel_b: FloatArray, p: AlignParams | None = None
) -> float:
    """The normalised correlation of the softened masks with a's centroid laid on `pixel_b`.

    The value `align_pixel` reports at that shift (TM_CCORR_NORMED at the 4 integer offsets
    around it, interpolated bilinearly), without searching the other shifts.
    """
    p = p or AlignParams()
    pad = int(np.ceil(3 * p.blur_px))
    ta = _soft_mask(ra, pad, p.blur_px)
    tb = _soft_mask(rb, pad, p.blur_px)
    ca_local = ra.centroid - np.array(ra.bbox[:2], float) + pad
    tl = np.asarray(pixel_b, float) - ca_local  # a's soft mask top-left in b's image
    org = np.floor(tl).astype(int)
    fx, fy = float(tl[0] - org[0]), float(tl[1] - org[1])
    th, tw = ta.shape
    canvas = np.zeros((th + 1, tw + 1), np.float32)
    bx, by = rb.bbox[0] - pad - int(org[0]), rb.bbox[1] - pad - int(org[1])
    x0, y0 = max(0, bx), max(0, by)
    x1, y1 = min(tw + 1, bx + tb.shape[1]), min(th + 1, by + tb.shape[0])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    canvas[y0:y1, x0:x1] = tb[y0 - by : y1 - by, x0 - bx : x1 - bx]
    c = cv2.matchTemplate(canvas, ta, cv2.TM_CCORR_NORMED)  # (2, 2)
    return float(
        (1 - fy) * ((1 - fx) * c[0, 0] + fx * c[0, 1]) + fy * ((1 - fx) * c[1, 0] + fx * c[1, 1])
    )


def refine_match(
    rig: Rig,
    segs: Sequence[Segmentation],
    m: Match,
    p: AlignParams | None = None,
    views: Sequence[U8Array] | None = None,
    ends: EdgeParams | None = None,
) -> Match:
    """Replace the pixels of a match (other than its first camera's) by silhouette alignment.

    Cameras whose region is unknown (-1) keep their pixel. The match's `agreement` becomes the
    lowest silhouette correlation over its cameras. `views` (the rig's images) let the ends'
    disparity tell an occluder's end from the bloom's own (`silhouette_ends`, with `ends`);
    where both ends' sides were kept, the alignment's peak near them is a third estimate
    (`EdgeParams.align_blend_px`).
    """
    ends = ends or EdgeParams()
    c0, r0 = m.cameras[0], m.regions[0]
    if r0 < 0:
        return m
    ra = segs[c0].regions[r0]
    pix = m.pixels.copy()
    pix[0] = ra.centroid
    agree = 1.0
    step: float | None = None
    for k in range(1, len(m.cameras)):
        c, r = m.cameras[k], m.regions[k]
        if r >= 0:
            rb = segs[c].regions[r]
            ep, one_side = None, False
            if p is None or p.edges:
                pair = None if views is None else (views[c0], views[c])
                found = silhouette_ends(rig[c0], rig[c], ra, rb, ends, views=pair)
                ep, one_side = found.pixel, found.one_side
                if len(m.cameras) == 2:
                    step = found.step
            if ep is not None and not (p is not None and p.symmetric):
                # the ends give the disparity (the agreement is measured there), unless one
                # side's ends alone gave it and the whole silhouettes agree well at a pixel far
                # from it: then that side's ends were not an occluder's
                q = p or AlignParams()
                pix[k], a = ep, silhouette_agreement(ra, rb, ep, p)
                reach = ends.align_blend_px
                if not one_side and reach > 0:
                    # the alignment's peak near the ends' pixel: a third estimate of the disparity
                    al, _ = align_pixel(rig[c0], rig[c], ra, rb, p, ep, 2.0 * reach)
                    if np.linalg.norm(al - ep) < reach:
                        pix[k] = ep + (al - ep) / 3.0
                if one_side and np.isfinite(q.edge_max_dev_px):
                    al, a_al = align_pixel(rig[c0], rig[c], ra, rb, p)
                    if (
                        a_al >= q.edge_trust_agreement
                        and np.linalg.norm(al - ep) > q.edge_max_dev_px
                    ):
                        pix[k], a = al, a_al
                agree = min(agree, a)
                continue
            pix[k], a = align_pixel(rig[c0], rig[c], ra, rb, p)
            if p is not None and p.symmetric:
                # b -> a as well: the disparity of b's centroid, averaged with a's
                back, a2 = align_pixel(rig[c], rig[c0], rb, ra, p)
                fwd = pix[k] - ra.centroid
                rev = rb.centroid - back
                pix[k] = ra.centroid + 0.5 * (fwd + rev)
                a = min(a, a2)
            if ep is not None:
                pix[k] = ep
            agree = min(agree, a)
    return Match(m.cameras, m.regions, pix, m.score, agree, step)


# ---- disparity from the bloom's outline, line by line -----------------------------------------
@dataclass(frozen=True)
class EdgeParams:
    """Disparity of a matched pair from the two ends of its silhouette on each epipolar line.

    On every line parallel to the epipolar direction through a region, the silhouette has a
    near-side and a far-side end; each end's shift between the views is one disparity sample.
    An end formed by an occluder (a leaf, a stem or a bloom in front) moves with the nearer
    occluder, so it gives a sample biased towards the camera; the bloom's own outline gives
    the bloom's disparity. The median over both ends estimates the disparity when the ends
    agree; when the two ends' medians differ by more than `side_gap_px`, one side is taken to
    be formed by an occluder, and the farther (larger-depth) side is kept.

    Attributes:
        blur_px: Gaussian sigma softening the masks, for sub-pixel ends [px].
        step_px: Sampling step along the lines [px].
        max_slope: An end is used only where it moves less than this between neighbouring
            lines (the ends on the top and bottom of a blob are ill-defined) [px per line].
        border_px: Ends within this distance of the image border are not used [px].
        min_samples: Fewer usable ends than this on both sides: keep the aligned pixel.
        side_gap_px: Side medians differing more than this: keep the farther side [px] ...
        side_min_cos: ... where the lines run within acos(this) of the image rows or of a's
            long axis (`vision.segment.long_axis`): across both (a pair one above the other
            seeing a side-on head, wider than tall) the ends are the head's top and bottom,
            whose outlines come from different parts of the head in views from different
            heights, so their disagreement does not tell an occluder's end, and the median
            over both sides is kept (rose_vertical, docs/vision.md). 0: along any direction ...
        own_gap_px: ... unless they differ by at most this and the texture just outside the
            nearer side does not move with it (`outside_shift`): then both sides are the
            bloom's own outline, whose width differs between the views (a tilted head seen
            from two places), and the median over both sides is kept [px]. Needs the grey
            images; 0 turns the test off.
        own_margin_px: The texture moves with the bloom's outline, not the nearer end, when
            its shift is at least the farther side's less this: what lies beyond an outline
            is farther than the bloom, or level with it [px].
        outside_px: The texture's band outside the ends, from / to this distance [px].
        outside_min_ncc: Its best correlation below this, or ...
        outside_min_std: ... its grey-level spread in a below this: no texture to follow ...
        outside_max_foliage: ... and then an occluder's only when at least this fraction of
            it is green: a leaf in front can be smooth, and under low light its shading drowns
            in the sensor noise; sky and bare soil are not green.
        step_gap_px: Both sides' ends on the lines on one side of a cut across them shift by
            at least this more than on the other side, and the nearer lines' ends are the
            region's own outline: two blooms one above the other at depths apart by more than
            a bloom's depth (`Ends.step`); 0 turns the test off [px] ...
        step_min_lines: ... each part holding at least this many lines with usable ends.
        outline_min_frac: The ends are those of the region's outline mask (`Region.outline`:
            the pixels the colour threshold itself passed, before the closing that joins a
            bloom's petals into one region, which also fills notches and bridges gaps
            differently in each view) when it holds at least this fraction of the region's
            pixels; a dimmer or noisier region, of which the threshold passes fewer, keeps its
            closed mask, whose closing smooths its ragged outline. Above 1: never.
        bridge_span_px: When the farther side was kept, it is dropped for the nearer one
            where its ends lie beyond a cane in one view only (`_beyond_cane`): a sliver of
            the bloom that the closing joined across a cane or leaf to the rest of it, at
            most this far inside the end (sliver and cane together) [px] ...
        bridge_min_px: ... the cane at least this wide along the line, green, with the bloom
            on both sides of it [px] ...
        bridge_min_frac: ... on at least this fraction of the side's usable lines, and the
            other view beyond a cane on at most this fraction as many lines; 0 turns the
            test off ...
        bridge_edge_px: ... the other view's end having foliage within this distance outside
            it (the cane's edge) [px] ...
        bridge_front_px: ... and the cane's shift, from where the bloom resumes inside it,
            at least this much nearer than the near side's [px].
        centroid_blend_px: Where both sides' ends were kept and their disparity lies within
            this of the centroids' (b's centroid's place along a's centroid's line), the
            disparity is the mean of the two: two estimates of one disparity with errors of
            their own (the ends' sub-pixel crossings, the centroids' whole-mask moments).
            Mean 3D error of the seen blooms, rose_default 0-63: 3.35 -> 3.08 mm, held-out
            seeds 224-287 3.18 -> 2.79 mm, the same blooms found (docs/vision.md). 0 turns it
            off [px].
        align_blend_px: Where both sides' ends were kept, the silhouette alignment's peak
            (`align_pixel`) within this of the ends' pixel (searched within twice this) is a
            third estimate of the disparity: the pixel moves a third of the way to it (the
            ends' pixel being the mean of the ends' and the centroids' where those agree).
            Seen error rose_default 0-63 3.08 -> 2.96 mm, 0-287 pooled 3.00 -> 2.89 mm, for
            ~2 ms a pair (docs/vision.md). 0 turns it off [px].
    """

    blur_px: float = 0.7
    step_px: float = 0.5
    max_slope: float = 1.5
    border_px: float = 1.5
    min_samples: int = 6
    side_gap_px: float = 2.5
    side_min_cos: float = 0.7071
    own_gap_px: float = 4.0
    own_margin_px: float = 1.0
    outside_px: tuple[float, float] = (3.0, 10.0)
    outside_min_ncc: float = 0.5
    outside_min_std: float = 1.0
    outside_max_foliage: float = 0.8
    step_gap_px: float = 10.0
    step_min_lines: int = 5
    outline_min_frac: float = 0.98
    bridge_span_px: float = 30.0
    bridge_min_px: float = 2.0
    bridge_min_frac: float = 0.25
    bridge_edge_px: float = 3.0
    bridge_front_px: float = 4.0
    centroid_blend_px: float = 1.0
    align_blend_px: float = 1.0


def _line_profile(
    soft: npt.NDArray[np.float32],
    origin: FloatArray,
    base: FloatArray,
    e: FloatArray,
    s: FloatArray,
) -> npt.NDArray[np.float32]:
    """A soft mask sampled (T, S) on the lines base[t] + s e (bilinear, zero outside)."""
    b = (base - origin).astype(np.float32)
    s32, e32 = s.astype(np.float32), e.astype(np.float32)
    return np.asarray(
        cv2.remap(
            soft,
            b[:, 0:1] + s32[None] * e32[0],
            b[:, 1:2] + s32[None] * e32[1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        ),
        dtype=np.float32,
    )


def _profile_ends(prof: npt.NDArray[np.float32], s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """First and last 0.5-crossings (T,), (T,) along the rows of profiles (T, S) sampled at s
    (NaN where a row has none inside the sampled span)."""
    above = prof >= 0.5
    T, S = prof.shape
    has = above.any(axis=1)
    first = np.argmax(above, axis=1)
    last = S - 1 - np.argmax(above[:, ::-1], axis=1)
    rows = np.arange(T)
    lo = np.full(T, np.nan)
    hi = np.full(T, np.nan)
    ok = has & (first > 0)
    i = first[ok]
    a, b = prof[rows[ok], i - 1], prof[rows[ok], i]
    lo[ok] = s[i - 1] + (0.5 - a) / np.maximum(b - a, 1e-6) * (s[i] - s[i - 1])
    ok = has & (last < S - 1)
    j = last[ok]
    a, b = prof[rows[ok], j], prof[rows[ok], j + 1]
    hi[ok] = s[j] + (a - 0.5) / np.maximum(a - b, 1e-6) * (s[j + 1] - s[j])
    return lo, hi


def _median(x: FloatArray) -> float:
    """np.median of a non-empty 1-D array without NaN (the same value, less overhead)."""
    v = np.sort(x)
    k = len(v) // 2
    return float(v[k]) if len(v) % 2 else float((v[k - 1] + v[k]) / 2.0)


def edge_pixel(
    cam_a: Camera,
    cam_b: Camera,
    ra: Region,
    rb: Region,
    p: EdgeParams | None = None,
    side: int | None = None,
    views: tuple[U8Array, U8Array] | None = None,
) -> FloatArray | None:
    """The pixel of b that corresponds to a's centroid, from the silhouette ends line by line
    (`silhouette_ends`' pixel)."""
    return silhouette_ends(cam_a, cam_b, ra, rb, p, side, views).pixel


@dataclass(frozen=True)
class Ends:
    """What the silhouette ends of a matched pair say (`silhouette_ends`).

    Attributes:
        pixel: The pixel of b that corresponds to a's centroid; None when too few usable ends.
        one_side: Whether one side's ends alone gave it (the sides disagreed by more than
            `side_gap_px`, and, with the images, the texture beyond the nearer side moved
            with it when they disagreed by at most `own_gap_px`).
        step: Where the disparity of both sides' ends steps by at least `step_gap_px` between
            the lines on one side and those on the other, the nearer lines' ends being the
            region's own outline (the texture beyond them does not move with them): two
            blooms at different depths, one above the other across the lines, merged in both
            views. The offset of the cut from a's centroid across the lines (along (-e_y, e_x),
            e the lines' direction) [px]; None when there is no such step (or no images).
    """

    pixel: FloatArray | None
    one_side: bool = False
    step: float | None = None


def silhouette_ends(
    cam_a: Camera,
    cam_b: Camera,
    ra: Region,
    rb: Region,
    p: EdgeParams | None = None,
    side: int | None = None,
    views: tuple[U8Array, U8Array] | None = None,
) -> Ends:
    """The pixel of b that corresponds to a's centroid, from the silhouette ends line by line,
    and what else the ends show (`Ends`).

    Lines run along b's epipolar direction through a's centroid; the same direction is used in
    both images (cameras of a rig are near-parallel). `side` 0 / 1 uses only the ends nearer /
    farther along that direction (the other side is not the bloom's outline, e.g. where a
    merged region was split). `views` (a's and b's images) let the texture beyond an end tell
    an occluder's end from the bloom's own.
    """
    p = p or EdgeParams()
    e, n, q0 = line_frame(cam_a, cam_b, ra, rb)
    # the lines and their sampling cover both regions' boxes (in line coordinates)
    (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = ra.bbox, rb.bbox
    corners = np.array(
        [[ax0, ay0], [ax1, ay0], [ax0, ay1], [ax1, ay1],
         [bx0, by0], [bx1, by0], [bx0, by1], [bx1, by1]], float,
    ) - 0.5  # fmt: skip
    corners[:4] -= ra.centroid
    corners[4:] -= q0
    cs, ct = corners @ e, corners @ n
    s_lo, s_hi = float(cs.min()), float(cs.max())
    t_lo, t_hi = float(ct.min()), float(ct.max())
    s = np.arange(np.floor(s_lo) - 3.0, np.ceil(s_hi) + 3.0 + 1e-9, p.step_px)
    t = np.arange(np.ceil(t_lo), np.floor(t_hi) + 1.0)
    if len(t) == 0:
        return Ends(None)
    pad = int(np.ceil(3 * p.blur_px)) + 1
    T = len(t)
    bases = np.stack((ra.centroid[None] + t[:, None] * n[None], q0[None] + t[:, None] * n[None]))
    # both regions' profiles in one (2T, S) array: one pass of the end and slope tests
    prof = np.concatenate(
        [
            _line_profile(
                _soft_mask(r, pad, p.blur_px, p.outline_min_frac),
                np.array(r.bbox[:2], float) - pad,
                base,
                e,
                s,
            )
            for r, base in ((ra, bases[0]), (rb, bases[1]))
        ]
    )
    lo, hi = _profile_ends(prof, s)
    x = np.stack((lo.reshape(2, T), hi.reshape(2, T)), axis=1)  # (region, near/far side, T)
    fin = np.isfinite(x)
    xf = np.where(fin, x, 1e6)
    pts = bases[:, None] + np.where(fin, x, 0.0)[..., None] * e  # (2, 2, T, 2)
    wh = np.array([[cam_a.width, cam_a.height], [cam_b.width, cam_b.height]], float)
    lim = (wh - 1 - p.border_px)[:, None, None, :]
    inside = np.all((pts >= p.border_px) & (pts <= lim), axis=-1)
    # change to the neighbouring lines (both sides): small where the end is steep
    if T > 1:
        d = np.abs(np.diff(xf, axis=2))
        slope = np.maximum(np.concatenate((d, d[..., -1:]), 2), np.concatenate((d[..., :1], d), 2))
    else:
        slope = xf
    good = fin & inside & (slope < p.max_slope)
    ok = good[0] & good[1]  # (side, T): usable in both views
    shifts = x[1] - x[0]
    out = [shifts[0][ok[0]], shifts[1][ok[1]]]
    near_side, far_side = out
    if side is not None:  # one end only (the other is not the bloom's outline)
        if len(out[side]) < p.min_samples:
            return Ends(None)
        return Ends(np.asarray(q0 + _median(out[side]) * e, dtype=np.float64))
    if len(near_side) + len(far_side) < 2 * p.min_samples:
        return Ends(None)

    def own_outline(
        k: int, rows: npt.NDArray[np.bool_], span: tuple[float, float], above: float
    ) -> bool:
        """Whether side k's ends on `rows` are the region's own outline, not an occluder's:
        the texture beyond them (followed over the shifts `span`, `outside_shift`) moves with
        something farther than `above`."""
        assert views is not None
        beyond = outside_shift(
            views, (bases[0][rows], bases[1][rows]), e, x[0, k][rows],
            -1.0 if k == 0 else 1.0, span, p,
        )  # fmt: skip
        if beyond.shift is None:  # nothing to follow: a smooth leaf may still be one
            return beyond.foliage < p.outside_max_foliage
        return beyond.shift > above

    step = None
    if views is not None and p.step_gap_px > 0:
        cut = _depth_step(shifts, ok[0] & ok[1], p)
        if cut is not None:
            near_rows, between, m_near, m_far = cut
            if all(
                own_outline(
                    k,
                    near_rows,
                    (float(m_near[k]) - 4.0, float(m_far[k]) + 8.0),
                    float(m_near[k]) + p.own_margin_px,
                )
                for k in (0, 1)
            ):
                step = float(t[0] + between)  # the lines lie 1 px apart
    shift = _median(np.concatenate(out))
    one_side = False
    if len(near_side) >= p.min_samples and len(far_side) >= p.min_samples:
        m_lo, m_hi = _median(near_side), _median(far_side)
        gap = abs(m_lo - m_hi)
        # not across both the rows and the head's long axis (its top and bottom: side_min_cos)
        c = p.side_min_cos
        along = abs(float(e[0])) >= c or abs(float(long_axis(ra) @ e)) >= c
        if gap > p.side_gap_px and along:
            nearer = 0 if m_lo < m_hi else 1  # an occluder's end is nearer: smaller shift
            own = False
            if views is not None and gap <= p.own_gap_px:
                own = own_outline(
                    nearer,
                    ok[nearer],
                    (min(m_lo, m_hi) - 4.0, max(m_lo, m_hi) + 8.0),
                    max(m_lo, m_hi) - p.own_margin_px,
                )
            if not own:
                shift = max(m_lo, m_hi)
                one_side = True
                far, near_shift = 1 - nearer, min(m_lo, m_hi)
                if views is not None and p.bridge_min_frac > 0:
                    inner = _bridged(views, bases, e, s, prof.reshape(2, T, -1), x, far, p)
                    if _beyond_cane(inner, x, ok, far, near_shift, p):
                        shift = near_shift
    if not one_side and abs(shift) < p.centroid_blend_px:
        # two estimates of one disparity that agree: their mean (b's centroid is at shift 0)
        shift *= 0.5
    return Ends(np.asarray(q0 + shift * e, dtype=np.float64), one_side, step)


def _beyond_cane(
    inner: FloatArray,
    x: FloatArray,
    ok: npt.NDArray[np.bool_],
    far: int,
    near_shift: float,
    p: EdgeParams,
) -> bool:
    """Whether the farther side's ends lie beyond a cane in one view only (`_bridged`): that
    view's end is the bloom's own, the other's the cane's edge, so that side's shift is
    neither the bloom's nor the cane's. Its lines must be at least `bridge_min_frac` of the
    side's usable lines, and the other view beyond a cane on at most that fraction as many.
    Where the bloom resumes inside the cane, both views' ends move with the cane, and a cane
    in front of the bloom moves at least `bridge_front_px` less far than the near side."""
    fin = np.isfinite(inner) & ok[far]
    n = fin.sum(axis=1)
    one = fin[0] ^ fin[1]
    if one.sum() < max(2, p.bridge_min_frac * ok[far].sum()):
        return False
    if n.min() > p.bridge_min_frac * n.max():
        return False
    xs = np.where(np.isfinite(inner), inner, x[:, far])
    return _median((xs[1] - xs[0])[one]) < near_shift - p.bridge_front_px


def _bridged(
    views: tuple[U8Array, U8Array],
    bases: FloatArray,
    e: FloatArray,
    s: FloatArray,
    prof: npt.NDArray[np.float32],
    x: FloatArray,
    k: int,
    p: EdgeParams,
) -> FloatArray:
    """Per view and line (2, T), where the bloom resumes inside side k's end (0: the lines'
    near end, 1: the far end) when that end lies beyond foliage its closed mask covers (at
    least `bridge_min_px` of it, with the bloom on both sides along the line, within
    `bridge_span_px` of the end) and the other view's end has foliage just outside it (within
    `bridge_edge_px`: the cane's edge); NaN elsewhere. There the closing joined a sliver of the
    bloom beyond a cane or leaf to the rest of it."""
    T = prof.shape[1]
    inner = np.full((2, T), np.nan)
    ends = x[:, k]
    if not np.isfinite(ends).any():
        return inner
    # the samples within reach of the ends only
    sign = 1.0 if k == 0 else -1.0
    reach = sorted((-sign * (p.bridge_edge_px + 1.0), sign * (p.bridge_span_px + 1.0)))
    cols = np.flatnonzero(
        (s >= np.nanmin(ends) + reach[0]) & (s <= np.nanmax(ends) + reach[1])
    )  # fmt: skip
    sw = s[cols]
    grid = np.broadcast_to(sw[None], (T, len(sw)))
    edge = np.zeros((2, T), bool)  # foliage just outside the end
    for v in (0, 1):
        _, green = _band(views[v], bases[v], e, grid)
        inside = prof[v][:, cols] >= 0.5
        d = sign * (sw[None] - ends[v][:, None])  # inward from the end
        edge[v] = (green & ~inside & (d < 0) & (d >= -p.bridge_edge_px)).any(axis=1)
        near = (d > 0) & (d <= p.bridge_span_px)
        gap, body, s_in = near & inside & green, near & inside & ~green, sw
        if k == 1:  # inward is towards smaller s
            gap, body, s_in = gap[:, ::-1], body[:, ::-1], sw[::-1]
        before = np.maximum.accumulate(body, axis=1)
        after = np.maximum.accumulate(body[:, ::-1], axis=1)[:, ::-1]
        sandwiched = gap & before & after
        rows = sandwiched.sum(axis=1) * p.step_px >= p.bridge_min_px
        if not rows.any():
            continue
        last = sandwiched.shape[1] - 1 - np.argmax(sandwiched[:, ::-1], axis=1)
        resume = np.argmax(body & (np.arange(body.shape[1])[None] > last[:, None]), axis=1)
        inner[v, rows] = s_in[resume[rows]]
    inner[0, ~edge[1]] = np.nan
    inner[1, ~edge[0]] = np.nan
    return inner


def _depth_step(
    shifts: FloatArray, rows: npt.NDArray[np.bool_], p: EdgeParams
) -> tuple[npt.NDArray[np.bool_], float, FloatArray, FloatArray] | None:
    """A step of the ends' disparity between the first lines and the last: both sides' shifts
    (2, T) on `rows` (T,) split at the line of least squared deviation of the two sides' mean
    from each part's mean; each side's medians on the two parts at least `step_gap_px` apart,
    the same way. Returns the nearer (smaller-shift) part's lines (T,), the cut's line index
    (fractional, between the parts), and each side's median on the nearer and on the farther
    part (2,), (2,); or None."""
    idx = np.flatnonzero(rows)
    m = p.step_min_lines
    if len(idx) < 2 * m:
        return None
    v = shifts[:, idx]
    if float(np.ptp(v[0])) < p.step_gap_px or float(np.ptp(v[1])) < p.step_gap_px:
        return None
    mean = v.mean(axis=0)
    # squared deviation of the first c lines from their mean plus the rest's, for every c
    c1, c2 = np.cumsum(mean), np.cumsum(mean * mean)
    c = np.arange(1, len(mean))
    left = c2[:-1] - c1[:-1] ** 2 / c
    cost = left + (c2[-1] - c2[:-1]) - (c1[-1] - c1[:-1]) ** 2 / (len(mean) - c)
    k = int(np.argmin(cost[m - 1 : len(mean) - m])) + m  # parts: lines idx[:k] and idx[k:]
    first = np.array([_median(v[j, :k]) for j in (0, 1)])
    last = np.array([_median(v[j, k:]) for j in (0, 1)])
    gap = last - first
    if gap[0] * gap[1] <= 0 or float(np.abs(gap).min()) < p.step_gap_px:
        return None
    near_first = bool(gap[0] > 0)
    near_rows = np.zeros(len(rows), bool)
    near_rows[idx[:k] if near_first else idx[k:]] = True
    near, far = (first, last) if near_first else (last, first)
    return near_rows, 0.5 * float(idx[k - 1] + idx[k]), near, far


@dataclass(frozen=True)
class OutsideTexture:
    """What lies just beyond one side of a silhouette (`outside_shift`).

    Attributes:
        shift: The shift along the lines that best maps it from a into b [px]; None when it
            has no texture to follow (flat, or no correlation above `outside_min_ncc`).
        foliage: The fraction of its pixels in a that are green (a leaf's or a cane's).
    """

    shift: float | None
    foliage: float


def outside_shift(
    views: tuple[U8Array, U8Array],
    bases: tuple[FloatArray, FloatArray],
    e: FloatArray,
    ends_a: FloatArray,
    outward: float,
    shifts: tuple[float, float],
    p: EdgeParams,
) -> OutsideTexture:
    """The texture of a's band just outside a side's ends, followed into b along the lines.

    The lines start at `bases` (R, 2) in a and b, with direction e; `ends_a` (R,) are a's ends
    on them and `outward` (+1 / -1) the direction along e away from the region; the shifts
    tried span `shifts` in steps of 0.25 px. An end that an occluder forms moves with the
    occluder's surface beyond it; the bloom's own outline does not move with what lies beyond
    it (farther, or sky).
    """
    if len(ends_a) < 4:
        return OutsideTexture(None, 0.0)
    step = 0.25
    # the band in increasing line coordinates u beyond the ends, sampled every `step`
    j0, j1 = p.outside_px
    u0 = j0 if outward > 0 else -j1
    u = u0 + step * np.arange(round((j1 - j0) / step) + 1)
    band_a, green = _band(views[0], bases[0], e, ends_a[:, None] + u[None])  # (R, U)
    fin_a = np.isfinite(band_a)
    if not fin_a.any():
        return OutsideTexture(None, 0.0)
    foliage = float(green[fin_a].mean())
    if float(np.std(band_a[fin_a])) < p.outside_min_std:
        return OutsideTexture(None, foliage)
    d = shifts[0] + step * np.arange(round((shifts[1] - shifts[0]) / step) + 1)
    ub = u0 + d[0] + step * np.arange(len(u) + len(d) - 1)
    band_b = _band(views[1], bases[1], e, ends_a[:, None] + ub[None])[0]  # (R, U + D - 1)
    fill = float(np.nanmean(band_b)) if np.isfinite(band_b).any() else 0.0
    ncc = _masked_ncc(
        np.nan_to_num(band_b, nan=fill).astype(np.float32),
        np.where(fin_a, band_a, 0.0).astype(np.float32),
        fin_a.astype(np.uint8),
    )[0]  # (D,): one score per shift
    k = int(np.argmax(ncc))
    return OutsideTexture(float(d[k]) if ncc[k] >= p.outside_min_ncc else None, foliage)


# a pixel is green (foliage) when G exceeds both R and B by this many grey levels
_GREEN_EXCESS = 5.0


def _band(
    img: U8Array, bases: FloatArray, e: FloatArray, s: FloatArray
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """img's grey level (bilinear; NaN outside the image) at bases[r] + s[r, k] e, (R, K), and
    whether each sample is green (False for a grey image)."""
    px = (bases[:, 0:1] + s * e[0]).astype(np.float32)
    py = (bases[:, 1:2] + s * e[1]).astype(np.float32)
    h, w = img.shape[:2]
    inside = (px >= 0) & (py >= 0) & (px <= w - 1) & (py <= h - 1)
    v = cv2.remap(img, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    if v.ndim == 2:
        return np.where(inside, v, np.nan), np.zeros(v.shape, bool)
    grey = cv2.cvtColor(v, cv2.COLOR_BGR2GRAY)
    b, g, r = v[..., 0], v[..., 1], v[..., 2]
    return np.where(inside, grey, np.nan), inside & (g - np.maximum(b, r) > _GREEN_EXCESS)
