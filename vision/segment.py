"""Segmentation of blooms and fruit into regions with centroids.

Two methods, after the papers (see ../shared/papers/README.md):

- `segment_rose` (Rosa damascena paper): HSI hue threshold, one opening, then repeated erosion
  and dilation that splits touching blooms: a region is replaced by its parts whenever eroding it
  further separates it into parts that each survive more erosions (computed exactly with a
  Euclidean distance transform: eroding k times by a disk keeps the pixels farther than k from
  the background), region centroids.
- `segment_litchi` (litchi paper): wavelet illumination normalisation, K-means colour clustering
  into fruit / leaf / branch / background clusters (at half resolution, one colour model for
  all the views of a rig: `segment_litchi_views`), a split of touching fruit by a greedy cover
  with inscribed discs at full resolution, and optionally Hough circles that recover the centre
  of partly occluded fruit.

Images are BGR uint8 (H, W, 3) as cv2 reads them. Pixel (0, 0) is the centre of the top-left
pixel. Thresholds are parameters (frozen dataclasses with defaults).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pywt

from vision.camera import FloatArray
from vision.errors import VisionError

U8Array = npt.NDArray[np.uint8]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Region:
    """One segmented bloom or fruit.

    Attributes:
        centroid: (2,) centre estimate (u, v) [px] (area centroid, or a fitted circle centre).
        bbox: (x0, y0, x1, y1) [px], x1 and y1 exclusive.
        area: Pixel count.
        mask: (y1 - y0, x1 - x0) bool mask of the region inside its bbox.
        radius: Radius estimate [px] (fitted circle, or sqrt(area / pi)).
        circle: Whether the centre came from a fitted (Hough) circle.
        outline: The mask's pixels that the colour threshold itself passed, before the closing
            that joins a bloom's petals into one region (same shape as `mask`), or None; the
            silhouette ends are measured on it (`vision.match.EdgeParams.outline_min_frac`).
    """

    centroid: FloatArray
    bbox: tuple[int, int, int, int]
    area: int
    mask: BoolArray = field(repr=False)
    radius: float
    circle: bool = False
    outline: BoolArray | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The segmentation-answer record: centroid, bbox, area."""
        return {
            "centroid": [round(float(self.centroid[0]), 3), round(float(self.centroid[1]), 3)],
            "bbox": [int(b) for b in self.bbox],
            "area": int(self.area),
        }


@dataclass(frozen=True)
class Segmentation:
    """The regions of one image and its foreground mask (H, W) uint8 (255 = bloom/fruit)."""

    regions: tuple[Region, ...]
    foreground: U8Array = field(repr=False)

    @property
    def centroids(self) -> FloatArray:
        """(N, 2) region centroids [px]."""
        if not self.regions:
            return np.zeros((0, 2))
        return np.array([r.centroid for r in self.regions])


@dataclass(frozen=True)
class SplitParams:
    """Splitting touching blobs by repeated erosion (distance levels).

    Attributes:
        min_area_px: Regions smaller than this are dropped [px]...
        min_area_frac: ... or smaller than this fraction of the image area.
        min_depth_px: A part must survive this many more erosions after the split [px].
        min_depth_ratio: ... and at least this fraction of its own inscribed radius.
        max_levels: Cap on erosion levels examined per region.
    """

    min_area_px: int = 30
    min_area_frac: float = 0.0
    min_depth_px: float = 2.0
    min_depth_ratio: float = 0.3
    max_levels: int = 200


@dataclass(frozen=True)
class RoseParams:
    """HSI thresholds for pink-to-red blooms (hue wraps through 0).

    Attributes:
        hue_lo_deg: Lower hue bound [deg] (magenta side, e.g. 290).
        hue_hi_deg: Upper hue bound [deg] (red/orange side, e.g. 20).
        sat_min: Minimum saturation (0..1); leaves and soil are far less saturated in pink.
        int_min: Minimum intensity (0..1), so that dark noise does not produce hue.
        open_px: Opening kernel size [px] (odd; 0 disables).
        close_px: Closing disk diameter [px] (0 disables): bridges the gaps that stems and
            twigs in front of a bloom cut through it (the split step re-separates blooms).
        split: Splitting of touching blooms.
    """

    hue_lo_deg: float = 285.0
    hue_hi_deg: float = 12.0
    sat_min: float = 0.25
    int_min: float = 0.08
    open_px: int = 3
    close_px: int = 11
    split: SplitParams = field(default_factory=SplitParams)


@dataclass(frozen=True)
class LitchiParams:
    """Wavelet + K-means + Hough parameters for red fruit.

    Attributes:
        wavelet: PyWavelets wavelet name for the illumination estimate.
        wavelet_level: Decomposition level at the image's resolution (the approximation at this
            level is the illumination; one level less per halving of the working resolution).
        work_min_px: The image is area-downscaled by the largest integer factor (at most
            `work_max_factor`) that keeps its shorter side >= this, for colour clustering and
            morphology (0: full resolution); splitting and centres use the full resolution.
        work_max_factor: At most this downscale (real photos: 1/2 kept 87 % of the regions
            inside a fruit box, 1/4 only 84.5 %: calyx gaps and specks blur together).
        k: K-means clusters (fruit, leaf, branch, background and spares).
        kmeans_samples: About this many pixels (a regular subsample) fit the clusters; every
            pixel is then classified through a look-up table over quantised Lab.
        kmeans_iterations: Lloyd iterations at most (stops when no centre moves by 1e-3): run
            to convergence; at 12 the real-photo precision swung by 2.4 points with the
            sample count (87.7..90.1 %), converged it stays within 90.7..91.9 %.
        seed_reddest: Always seed one centre with the reddest samples, so that fruit get a
            cluster of their own instead of sharing one with brown soil or bark (without it,
            one of 16 rendered litchi views lost its fruit cluster that way). Without it the
            reddest samples seed a centre only when no cluster qualifies as fruit.
        fruit_hue_lo_deg: Lab hue angle atan2(b*, a*) window of a fruit cluster [deg]...
        fruit_hue_hi_deg: ... (red ~ 20-40, orange ~ 50-60, magenta < 0).
        fruit_chroma_min: Minimum Lab chroma of a fruit cluster centre and of fruit pixels.
        open_px: Opening kernel size [px].
        close_frac: Closing disk diameter as a fraction of min(H, W): bridges the gaps that a
            calyx or a thin stem cuts through one fruit (the split step re-separates fruit).
        hole_max_frac: Fill the holes of a component no larger than this fraction of the area
            its outer contour encloses (0: none). A specular highlight or a calyx in the middle
            of a large fruit is such a hole; left open, the disc split cuts the fruit around it
            into wedges. Off: at 0.1 the real photos' fruit in pieces fell 182 -> 163, but the
            gaps between a rendered litchi cluster's fruit are holes too, and litchi_default
            0-23 lost 18 of 368 fruit (0.03: 14) and gained 3 false targets (docs/vision.md).
        split_by_discs: Split touching fruit by a greedy cover with inscribed discs
            (`_split_discs`) instead of by repeated erosion (`split`).
        disc_split_area: A component is split only when larger than this many times the area
            of its largest inscribed disc.
        disc_min_r: A disc centre's inscribed radius must be >= this fraction of the largest.
        disc_min_sep: Accepted disc centres lie at least this many (larger) radii apart.
        disc_min_new: A disc is accepted when this fraction of it is mask not yet covered.
        disc_max_parts: At most this many discs per component.
        disc_min_scale: Components thinner (inscribed radius) than this fraction of the
            image's thickest one are not split: a stem or a thin rim would become a chain of
            small discs.
        min_rel_brightness: Drop regions whose mean raw brightness max(B, G, R) is below this
            fraction of the median over the image's fruit pixels (0 keeps all; see
            `_litchi_regions`).
        hough: Move a region's centre to a Hough circle that explains it (the litchi paper's
            step for partly hidden fruit). Off: on litchi_default it found 2 more of 45
            clusters on seeds 0-7 and none more of 22 on 8-11, for ~3 ms more per stereo pair
            (docs/vision.md).
        circle_min_cover: Fraction of a Hough circle that must be fruit to accept it.
        circle_min_support: Fraction of a region's pixels a circle must explain to replace the
            region centroid by the circle centre.
        split: Splitting of touching fruit.
    """

    wavelet: str = "haar"
    wavelet_level: int = 4
    work_min_px: int = 240
    work_max_factor: int = 2
    k: int = 6
    kmeans_samples: int = 2048
    kmeans_iterations: int = 40
    seed_reddest: bool = True
    fruit_hue_lo_deg: float = 5.0
    fruit_hue_hi_deg: float = 62.0
    fruit_chroma_min: float = 28.0
    open_px: int = 5
    close_frac: float = 0.0
    hole_max_frac: float = 0.0
    split_by_discs: bool = True
    disc_split_area: float = 1.3
    disc_min_r: float = 0.5
    disc_min_sep: float = 0.6
    disc_min_new: float = 0.5
    disc_max_parts: int = 12
    disc_min_scale: float = 0.25
    min_rel_brightness: float = 0.4
    hough: bool = False
    circle_min_cover: float = 0.8
    circle_min_support: float = 0.5
    split: SplitParams = field(
        default_factory=lambda: SplitParams(min_area_px=40, min_area_frac=1e-4)
    )


def _check_image(image: npt.NDArray[Any]) -> U8Array:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise VisionError(f"expected a BGR image (H, W, 3), got shape {shape}")
    if image.dtype != np.uint8:
        raise VisionError(f"expected a uint8 image, got {image.dtype}")
    return image


# ---- splitting ----------------------------------------------------------------------------
# Block-based labelling (Grana): the same components as the default, 2-3x faster here.
_CCL = cv2.CCL_GRANA


def _peaks(d: npt.NDArray[np.float32], above: float) -> int:
    """Connected groups of 3x3 local maxima higher than `above` of a distance map d (float32)
    zeroed outside a mask m.

    Every component of {dist > k} inside m holds one such group at least (its highest pixel):
    fewer than two groups above k + min_depth, and no erosion level splits m.
    """
    loc = (d >= cv2.dilate(d, _K3)) & (d >= above)
    return int(cv2.connectedComponentsWithAlgorithm(loc.view(np.uint8), 8, cv2.CV_32S, _CCL)[0]) - 1


_K3 = np.ones((3, 3), np.uint8)


def _split_markers(mask: U8Array, dist: npt.NDArray[np.float32], p: SplitParams) -> list[BoolArray]:
    """Parts of one connected mask that survive repeated erosion as separate blobs."""
    out: list[BoolArray] = []
    stack: list[tuple[BoolArray, float]] = [(mask > 0, 0.0)]
    zero = np.float32(0.0)
    while stack:
        m, level = stack.pop()
        # dist inside m, 0 outside (dist >= 0; the levels k >= 1 so dm > k is dist > k inside m)
        dm = np.where(m, dist, zero)
        dmax = float(dm.max())
        k = level + 1.0
        # a part's peak P holds P - k >= max(min_depth, ratio P) at its level k: so P is at
        # least max(k + min_depth, k / (1 - ratio)), and no level above (1 - ratio) dmax splits
        keep = 1.0 - p.min_depth_ratio
        top = min(dmax - p.min_depth_px, keep * dmax + 1e-6)
        low = max(k + p.min_depth_px, k / keep - 1e-6) if keep > 0 else np.inf
        levels: list[float] = []
        if _peaks(dm, low) >= 2:  # else a single peak: no level splits m
            while k < top and len(levels) < p.max_levels:
                levels.append(k)
                k += 1.0
        parts = _first_split(dm, dist, levels, p)
        if parts is None:
            out.append(m)
        else:
            stack.extend(parts)
    return out


def _level_components(
    dm: npt.NDArray[np.float32], levels: list[float]
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
    """The components of {dm > k} at every level k, labelled in one call: the levels' masks
    stacked as tiles of an even row pitch (so that each tile is labelled as alone, the labels
    of a tile following those of the tiles above it): each tile's labels, and its highest."""
    h, w = dm.shape
    pitch = h + 1 + (h + 1) % 2  # a zero row (or two) between the tiles
    tiles = np.zeros((len(levels), pitch, w), np.uint8)
    np.greater(dm[None], np.asarray(levels, np.float32)[:, None, None], out=tiles[:, :h].view(bool))
    _, lab = cv2.connectedComponentsWithAlgorithm(tiles.reshape(-1, w), 8, cv2.CV_32S, _CCL)
    lab = np.asarray(lab, np.int32).reshape(len(levels), pitch, w)[:, :h]
    return lab, lab.reshape(len(levels), -1).max(axis=1)


def _first_split(
    dm: npt.NDArray[np.float32],
    dist: npt.NDArray[np.float32],
    levels: list[float],
    p: SplitParams,
) -> list[tuple[BoolArray, float]] | None:
    """The parts of the lowest of `levels` at which {dm > k} holds two or more components of
    enough depth (`SplitParams`), each with that level; None when no level splits."""
    if not levels:
        return None
    lab, tops = _level_components(dm, levels)
    ends = np.maximum.accumulate(tops)  # tile i holds the labels starts[i] .. ends[i]
    starts = np.concatenate(([0], ends[:-1])) + 1
    for i, k in enumerate(levels):
        if ends[i] - starts[i] < 1:  # one component at most
            continue
        parts = []
        for j in range(int(starts[i]), int(ends[i]) + 1):
            pm = lab[i] == j
            peak = float(dist[pm].max())
            if peak - k >= max(p.min_depth_px, p.min_depth_ratio * peak):
                parts.append(pm)
        if len(parts) >= 2:
            return [(pm, k) for pm in parts]
    return None


def _split_component(mask: U8Array, p: SplitParams) -> list[BoolArray]:
    """Split one component mask (a bbox crop) into touching-blob parts (bool masks)."""
    padded = np.asarray(
        cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0), dtype=np.uint8
    )
    dist = np.asarray(cv2.distanceTransform(padded, cv2.DIST_L2, 5), dtype=np.float32)
    markers = _split_markers(padded, dist, p)
    if len(markers) <= 1:
        return [mask > 0]
    # dilation back to the original shape: every mask pixel joins the nearest surviving core,
    # i.e. the cores are dilated as many times as they were eroded (rose paper), in one pass
    cores = np.zeros(padded.shape, np.uint8)
    for m in markers:
        cores[m] = 1
    _, nearest = cv2.distanceTransformWithLabels(
        np.where(cores > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, 5,
        labelType=cv2.DIST_LABEL_CCOMP,
    )  # fmt: skip
    labels = [int(nearest[m].flat[0]) for m in markers]  # a core is one zero component
    nearest = nearest[1:-1, 1:-1]
    inside = mask > 0
    parts = []
    for label in labels:
        pm = (nearest == label) & inside
        if pm.any():
            parts.append(pm)
    return parts


def _components(mask: U8Array) -> list[tuple[int, int, U8Array]]:
    """8-connected components of a binary mask: per component, the top-left corner (x, y) of
    its bounding box and its mask there (uint8 0 / 1), in raster order of their first pixels.

    Each component is found from its outer contour (one per component, the top level of
    RETR_CCOMP) and labelled within that contour's bounding box alone: labelling the whole
    image cost twice as much on a rose mask, and labelling with statistics three times more.
    """
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    found: list[tuple[tuple[int, int], int, int, U8Array]] = []
    for c, h in zip(contours, hierarchy[0] if contours else (), strict=True):
        if h[3] >= 0:
            continue  # a hole's boundary
        x, y, w, hh = cv2.boundingRect(c)
        _, lab = cv2.connectedComponentsWithAlgorithm(
            mask[y : y + hh, x : x + w], 8, cv2.CV_32S, _CCL
        )
        px, py = int(c[0, 0, 0]), int(c[0, 0, 1])  # the contour starts at its first pixel
        found.append(((py, px), x, y, (lab == lab[py - y, px - x]).view(np.uint8)))
    found.sort(key=lambda f: f[0])
    return [(x, y, crop) for _, x, y, crop in found]


def regions_from_mask(
    mask: U8Array,
    split: SplitParams,
    refine: Callable[[Region], Region] | None = None,
    outline: U8Array | None = None,
) -> tuple[Region, ...]:
    """Connected components of a binary mask, split into touching blobs, as regions; with
    `outline` (the mask before its closing, same shape), each region's `outline` from it."""
    min_area = max(split.min_area_px, int(split.min_area_frac * mask.shape[0] * mask.shape[1]))
    regions: list[Region] = []
    for x, y, crop in _components(mask):
        area = cv2.countNonZero(crop)
        if area < min_area:
            continue
        parts = _split_component(crop, split) if area >= 2 * min_area else [crop > 0]
        for pm in parts:
            u8 = np.ascontiguousarray(pm).view(np.uint8)
            # pixel count and coordinate sums (exact integers in double): the mean of the
            # pixel coordinates, as np.nonzero + mean gave, in one pass
            mo = cv2.moments(u8, binaryImage=True)
            a = int(mo["m00"])
            if a < min_area:
                continue
            x0, y0, bw, bh = cv2.boundingRect(u8)
            x1, y1 = x0 + bw, y0 + bh
            own = pm[y0:y1, x0:x1].copy()
            r = Region(
                centroid=np.array([mo["m10"] / mo["m00"] + x, mo["m01"] / mo["m00"] + y]),
                bbox=(x + x0, y + y0, x + x1, y + y1),
                area=a,
                mask=own,
                radius=float(np.sqrt(a / np.pi)),
                outline=None
                if outline is None
                else own & (outline[y + y0 : y + y1, x + x0 : x + x1] > 0),
            )
            regions.append(refine(r) if refine is not None else r)
    regions.sort(key=lambda r: (float(r.centroid[1]), float(r.centroid[0])))
    return tuple(regions)


def _opening(mask: U8Array, size: int) -> U8Array:
    if size <= 1:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    return np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, k), dtype=np.uint8)


def _closing(mask: U8Array, size: int) -> U8Array:
    if size <= 1:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    return np.asarray(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k), dtype=np.uint8)


# ---- rose ---------------------------------------------------------------------------------
def rose_mask(image: U8Array, params: RoseParams | None = None) -> U8Array:
    """Binary mask (uint8 0/255) of pink-to-red pixels by HSI hue, saturation, intensity."""
    return rose_masks(image, params)[1]


def rose_masks(image: U8Array, params: RoseParams | None = None) -> tuple[U8Array, U8Array]:
    """`rose_mask` before and after its closing (uint8 0/255 each): the first is the colour
    threshold's own outline, opened (no speckles); the second joins a bloom's petals."""
    p = params or RoseParams()
    img = _check_image(image)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV_FULL)  # hue 0..255 for 0..360 deg
    lo = round(p.hue_lo_deg / 360.0 * 256) % 256
    hi = round(p.hue_hi_deg / 360.0 * 256) % 256
    smin, vmin = int(p.sat_min * 255), int(p.int_min * 255)
    if lo > hi:  # the hue window wraps through 0 (magenta .. red)
        ok = cv2.bitwise_or(
            cv2.inRange(hsv, (lo, smin, vmin), (255, 255, 255)),
            cv2.inRange(hsv, (0, smin, vmin), (hi, 255, 255)),
        )
    else:
        ok = cv2.inRange(hsv, (lo, smin, vmin), (hi, 255, 255))
    opened = _opening(np.asarray(ok, np.uint8), p.open_px)
    return opened, _closing(opened, p.close_px)


def segment_rose(image: U8Array, params: RoseParams | None = None) -> Segmentation:
    """Rose method: hue threshold, opening, erosion/dilation splitting, centroids.

    Args:
        image: BGR uint8 image (H, W, 3).
        params: Thresholds; defaults suit pink-to-red blooms under daylight and low light.
    """
    p = params or RoseParams()
    opened, mask = rose_masks(image, p)
    return Segmentation(regions_from_mask(mask, p.split, outline=opened), mask)


# ---- litchi -------------------------------------------------------------------------------
def _illumination_gain(image: U8Array, wavelet: str, level: int) -> npt.NDArray[np.float32]:
    """Per-pixel gain (H, W) that brings the low-frequency luminance to ~160 grey levels."""
    H, W = image.shape[:2]
    lum = cv2.max(cv2.max(image[:, :, 0], image[:, :, 1]), image[:, :, 2])
    pre = 4 if min(H, W) >= 64 else 1
    small = cv2.resize(lum, (max(1, W // pre), max(1, H // pre)), interpolation=cv2.INTER_AREA)
    log = np.log1p(small.astype(np.float32))
    rest = max(0, level - int(np.log2(pre)))
    max_level = pywt.dwt_max_level(min(log.shape), pywt.Wavelet(wavelet).dec_len)
    lev = max(0, min(rest, max_level))
    # orthonormal 2D approximation coefficients carry a gain of 2 per level
    approx = pywt.wavedec2(log, wavelet, level=lev)[0] / (2.0**lev) if lev > 0 else log
    gain = np.exp(np.float32(np.log1p(160.0)) - approx.astype(np.float32))
    gain = np.clip(gain, 0.5, 6.0).astype(np.float32)
    return np.asarray(cv2.resize(gain, (W, H), interpolation=cv2.INTER_LINEAR), np.float32)


def normalize_illumination(image: U8Array, wavelet: str = "haar", level: int = 4) -> U8Array:
    """Wavelet illumination normalisation: divide by the low-frequency luminance.

    The approximation coefficients at `level` of the log-luminance are the (smooth) illumination;
    dividing it out leaves reflectance, so shadowed and sunlit fruit get similar brightness. For
    speed the first two levels are an area downscale by 4 (the Haar approximation is a block
    mean), the rest a PyWavelets decomposition; the gain is computed on that small grid (it is
    smooth) and upsampled bilinearly.
    """
    img = _check_image(image)
    gain = _illumination_gain(img, wavelet, level)
    out = cv2.multiply(img, cv2.merge([gain, gain, gain]), dtype=cv2.CV_8U)  # saturates
    return np.asarray(out, dtype=np.uint8)


def _kmeans(X: FloatArray, k: int, iterations: int, seeds: FloatArray | None = None) -> FloatArray:
    """Deterministic Lloyd K-means (given seeds, then robust farthest points). (k, d) centres.

    The seeding is ours; the Lloyd iterations are cv2.kmeans started from the seeds' labels
    (no random restarts, so the result is deterministic).
    """
    X32 = np.ascontiguousarray(X, dtype=np.float32)
    n = X32.shape[0]
    k = min(k, n)
    cols = [np.ascontiguousarray(X32[:, i]) for i in range(X32.shape[1])]

    def sq_dist(c: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        # sum over the columns left to right, as np.sum(..., axis=1) adds a row's few elements
        acc = (cols[0] - c[0]) ** 2
        for i in range(1, len(cols)):
            acc += (cols[i] - c[i]) ** 2
        return acc

    centres = [X32[int(np.argmin(sq_dist(X32.mean(0))))]]
    if seeds is not None:
        centres.extend(np.atleast_2d(seeds).astype(np.float32)[: max(0, k - 1)])
    d2 = sq_dist(centres[0])
    for c in centres[1:]:
        np.minimum(d2, sq_dist(c), out=d2)
    j98 = int(0.98 * (n - 1))
    for _ in range(len(centres), k):
        # the farthest points are outliers (glare, noise): take the 98th percentile of distance
        idx = int(np.argpartition(d2, j98)[j98])
        centres.append(X32[idx])
        d2 = np.minimum(d2, sq_dist(X32[idx]))
    C = np.array(centres, dtype=np.float32)
    if iterations <= 0:
        return C.astype(np.float64)
    init = _nearest(X32, C).astype(np.int32).reshape(-1, 1)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, iterations, 1e-3)
    _, labels, out = cv2.kmeans(X32, k, init, crit, 1, cv2.KMEANS_USE_INITIAL_LABELS)
    # a cluster that lost all its members keeps its seed
    counts = np.bincount(np.asarray(labels).ravel(), minlength=k)
    return np.where(counts[:, None] > 0, out, C).astype(np.float64)


def _nearest(X: npt.NDArray[np.floating], C: npt.NDArray[np.floating]) -> npt.NDArray[np.intp]:
    """Index of the nearest centre for each row: argmin |x - c|^2 = argmin (|c|^2 - 2 x.c)."""
    cols = [np.ascontiguousarray(X[:, i]) for i in range(X.shape[1])]
    score = np.empty((C.shape[0], X.shape[0]), X.dtype)
    for j, c in enumerate(C.astype(X.dtype)):
        acc = score[j]
        acc.fill((c * c).sum())
        for i, col in enumerate(cols):
            acc -= (2.0 * c[i]) * col
    return np.asarray(np.argmin(score, axis=0))


def _fruit_clusters(C: FloatArray, p: LitchiParams) -> npt.NDArray[np.bool_]:
    """Which K-means centres (L', a*, b*) are fruit: Lab hue in the window, chroma high enough."""
    hue = np.degrees(np.arctan2(C[:, 2], C[:, 1]))
    chroma = np.hypot(C[:, 1], C[:, 2])
    return np.asarray(
        (hue >= p.fruit_hue_lo_deg) & (hue <= p.fruit_hue_hi_deg) & (chroma >= p.fruit_chroma_min)
    )


# The per-pixel decision is a look-up table over quantised 8-bit Lab: L in 16 bins, a and b in
# 64 bins each (4 units of a*, b*: well below the chroma and hue margins of the decision).
_LUT_SHIFT = (4, 2, 2)
_L_WEIGHT = 0.35  # K-means features: (0.35 L, a*, b*) (lightness down-weighted)


def _lut_index(lab: U8Array) -> npt.NDArray[np.uint16]:
    q = [(lab[:, :, i] >> s).astype(np.uint16) for i, s in enumerate(_LUT_SHIFT)]
    return np.asarray((q[0] << 12) | (q[1] << 6) | q[2], np.uint16)


def _fruit_lut(C: FloatArray, fruit: npt.NDArray[np.bool_], p: LitchiParams) -> U8Array:
    """(65536,) uint8 0/255 over the quantised Lab bins (`_lut_index`).

    A bin is fruit when its nearest K-means centre is a fruit cluster and the bin itself is red
    enough (hue within 10 deg of the window, chroma >= 0.7 of the minimum). The squared distance
    to a centre is separable in (L, a, b), so the table is a broadcast sum per centre.
    """
    lc = _L_WEIGHT * (np.arange(16, dtype=np.float32) * 16 + 7.5)
    ac = np.arange(64, dtype=np.float32) * 4 + 1.5 - 128.0
    hue = np.degrees(np.arctan2(ac[None, :], ac[:, None]))  # [a, b]
    chroma = np.hypot(ac[:, None], ac[None, :])
    red = (hue >= p.fruit_hue_lo_deg - 10) & (hue <= p.fruit_hue_hi_deg + 10)
    red &= chroma >= 0.7 * p.fruit_chroma_min
    ia, ib = np.nonzero(red)  # only the red (a, b) bins can be fruit
    best = {b: np.full((16, ia.size), np.inf, np.float32) for b in (True, False)}
    for c, is_fruit in zip(C.astype(np.float32), fruit, strict=True):
        d2 = ((lc - c[0]) ** 2)[:, None] + ((ac[ia] - c[1]) ** 2 + (ac[ib] - c[2]) ** 2)[None, :]
        np.minimum(best[bool(is_fruit)], d2, out=best[bool(is_fruit)])
    lut = np.zeros((16, 64, 64), np.uint8)
    lut[:, ia, ib] = np.where(best[True] < best[False], 255, 0).astype(np.uint8)
    return lut.reshape(-1)


def _reddest(sample: FloatArray, p: LitchiParams) -> FloatArray | None:
    """(1, 3) mean of the reddest samples (99.5th percentile of chroma in the fruit hue window),
    or None when fewer than 4 samples are red enough."""
    sh = np.degrees(np.arctan2(sample[:, 2], sample[:, 1]))
    ok = (sh >= p.fruit_hue_lo_deg) & (sh <= p.fruit_hue_hi_deg)
    red = np.where(ok, np.hypot(sample[:, 1], sample[:, 2]), 0.0)
    if np.count_nonzero(red >= p.fruit_chroma_min) < 4:
        return None
    cut = max(p.fruit_chroma_min, float(np.percentile(red[red > 0], 99.5)))
    return np.asarray(sample[red >= min(cut, float(red.max()))].mean(axis=0, keepdims=True))


def _work_factor(shape: tuple[int, ...], p: LitchiParams) -> int:
    """Integer downscale factor of the working resolution (1 keeps the image as it is)."""
    if p.work_min_px <= 0:
        return 1
    return max(1, min(p.work_max_factor, min(shape[0], shape[1]) // p.work_min_px))


def _working_lab(image: U8Array, p: LitchiParams, f: int) -> tuple[U8Array, U8Array]:
    """8-bit Lab of the illumination-normalised image at 1/f of its resolution, and the raw
    (not normalised) brightness max(B, G, R) there."""
    H, W = image.shape[:2]
    small: U8Array = image
    if f > 1:
        small = np.asarray(cv2.resize(image, (W // f, H // f), interpolation=cv2.INTER_AREA))
    level = max(0, p.wavelet_level - round(np.log2(f)))
    norm = normalize_illumination(small, p.wavelet, level)
    value = cv2.max(cv2.max(small[:, :, 0], small[:, :, 1]), small[:, :, 2])
    return np.asarray(cv2.cvtColor(norm, cv2.COLOR_BGR2Lab), np.uint8), np.asarray(value)


def _fruit_table(labs: Sequence[U8Array], p: LitchiParams) -> U8Array | None:
    """The fruit look-up table (`_fruit_lut`) of K-means clusters fitted on samples pooled from
    all the views (about `kmeans_samples` in all); None when no cluster is fruit."""
    per_view = max(1, p.kmeans_samples // max(1, len(labs)))
    subs = []
    for lab in labs:
        h, w = lab.shape[:2]
        s = max(1, round(np.sqrt(h * w / per_view)))
        subs.append(lab[::s, ::s].reshape(-1, 3))
    sub = np.concatenate(subs).astype(np.float64)
    sample = np.stack([_L_WEIGHT * sub[:, 0], sub[:, 1] - 128.0, sub[:, 2] - 128.0], axis=1)
    seed = _reddest(sample, p) if p.seed_reddest else None
    C = _kmeans(sample, p.k, p.kmeans_iterations, seed)
    fruit = _fruit_clusters(C, p)
    if not fruit.any() and seed is None:
        # A few fruit among many leaves can be absorbed by a larger cluster: seed one centre
        # with the reddest samples.
        seed = _reddest(sample, p)
        if seed is not None:
            C = _kmeans(sample, p.k, p.kmeans_iterations, seed)
            fruit = _fruit_clusters(C, p)
    return _fruit_lut(C, fruit, p) if fruit.any() else None


def _fruit_mask_at(image: U8Array, p: LitchiParams, f: int) -> U8Array:
    """Fruit-pixel mask (uint8 0/255) at 1/f of the image's resolution (before morphology)."""
    lab = _working_lab(image, p, f)[0]
    lut = _fruit_table([lab], p)
    if lut is None:
        return np.zeros(lab.shape[:2], np.uint8)
    return np.asarray(np.take(lut, _lut_index(lab)), np.uint8)


def fill_holes(mask: U8Array, max_frac: float) -> U8Array:
    """The 0/255 mask with each hole filled whose area is at most `max_frac` of the area the
    enclosing component's outer contour holds (anything inside the hole joins it)."""
    if max_frac <= 0:
        return mask
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return mask
    h = hierarchy[0]
    holes = [
        c
        for c, (_, _, _, parent) in zip(contours, h, strict=True)
        if parent >= 0 and cv2.contourArea(c) <= max_frac * cv2.contourArea(contours[parent])
    ]
    if not holes:
        return mask
    out = mask.copy()
    cv2.drawContours(out, holes, -1, 255, thickness=cv2.FILLED)
    return out


def _morphology(mask: U8Array, p: LitchiParams, f: int) -> U8Array:
    open_px = max(3, round(p.open_px / f) | 1) if p.open_px >= 3 else 0
    out = _opening(mask, open_px) if open_px >= 3 else mask
    close = round(p.close_frac * min(out.shape)) | 1
    out = _closing(out, close) if close >= 3 else out
    return fill_holes(out, p.hole_max_frac)


def litchi_mask(image: U8Array, params: LitchiParams | None = None) -> U8Array:
    """Binary mask (uint8 0/255) of red-fruit pixels: wavelet normalisation + K-means clusters.

    Computed at the working resolution (`LitchiParams.work_min_px`) and upsampled to the image.
    """
    p = params or LitchiParams()
    img = _check_image(image)
    f = _work_factor(img.shape, p)
    mask = _morphology(_fruit_mask_at(img, p, f), p, f)
    if f == 1:
        return mask
    H, W = img.shape[:2]
    up = cv2.resize(mask, (mask.shape[1] * f, mask.shape[0] * f), interpolation=cv2.INTER_LINEAR)
    full = np.zeros((H, W), np.uint8)
    full[: up.shape[0], : up.shape[1]] = np.where(up >= 128, 255, 0).astype(np.uint8)
    return full


def _upscale_mask(
    mask: U8Array, x0: int, y0: int, f: int, shape: tuple[int, int]
) -> tuple[U8Array, int, int] | None:
    """A 0/255 crop found at 1/f resolution with its top-left at (x0, y0) there, upsampled
    bilinearly to full resolution: (0/1 crop cut to its bounding box, its x0, its y0)."""
    m = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    size = (m.shape[1] * f, m.shape[0] * f)
    big = cv2.resize(m, size, interpolation=cv2.INTER_LINEAR)  # of 0/255
    up: U8Array = np.asarray(cv2.threshold(big, 127, 1, cv2.THRESH_BINARY)[1], np.uint8)
    ox, oy = (x0 - 1) * f, (y0 - 1) * f  # full-res coordinate of up[0, 0]
    cx0, cy0 = max(0, -ox), max(0, -oy)
    cx1, cy1 = min(up.shape[1], shape[1] - ox), min(up.shape[0], shape[0] - oy)
    up = up[cy0:cy1, cx0:cx1]
    bx, by, bw, bh = cv2.boundingRect(up)
    if bw == 0 or bh == 0:
        return None
    return up[by : by + bh, bx : bx + bw], ox + cx0 + bx, oy + cy0 + by


def long_axis(r: Region) -> FloatArray:
    """The unit direction (2,) of a region's long axis in the image, from its mask's second
    moments (for a round region, whichever way they lean)."""
    mo = cv2.moments(r.mask.view(np.uint8), binaryImage=True)
    angle = 0.5 * math.atan2(2.0 * mo["mu11"], mo["mu20"] - mo["mu02"])
    return np.array([math.cos(angle), math.sin(angle)])


def _region(mask: BoolArray, x0: int, y0: int) -> Region | None:
    """The region of a bool crop whose top-left pixel is (x0, y0) (cut to its bounding box)."""
    m = mask.astype(np.uint8)
    bx, by, bw, bh = cv2.boundingRect(m)
    if bw == 0 or bh == 0:
        return None
    m = m[by : by + bh, bx : bx + bw]
    mo = cv2.moments(m, binaryImage=True)
    x0, y0 = x0 + bx, y0 + by
    return Region(
        centroid=np.array([mo["m10"] / mo["m00"] + x0, mo["m01"] / mo["m00"] + y0]),
        bbox=(x0, y0, x0 + bw, y0 + bh),
        area=int(mo["m00"]),
        mask=m > 0,
        radius=float(np.sqrt(mo["m00"] / np.pi)),
    )


def split_in_two(
    region: Region, iterations: int = 10, axis: FloatArray | None = None
) -> tuple[Region, Region] | None:
    """Two parts of a region by 2-means on its pixel coordinates (deterministic).

    For two blooms merged into one region with no neck the erosion split can cut (one in
    front of the other): the parts start as the two sides of the region's long axis. With
    `axis` (a unit vector (2,)), the 2-means runs on the coordinate along it alone, so the cut
    runs across `axis` whatever the region's shape (two blooms stacked across a stereo pair's
    epipolar lines are cut the same way in both views). None when a part would hold less than a
    quarter of the region.
    """
    ys, xs = np.nonzero(region.mask)
    P = np.stack([xs, ys], axis=1).astype(np.float32)
    centred = P - P.mean(axis=0)
    if axis is None:
        _, vecs = np.linalg.eigh(np.cov(centred.T))
        start = (centred @ vecs[:, -1] > 0).astype(np.int32)[:, None]
        feats = P
    else:
        feats = np.ascontiguousarray((centred @ np.asarray(axis, np.float32))[:, None])
        start = (feats > 0).astype(np.int32)
    crit = (cv2.TERM_CRITERIA_MAX_ITER + cv2.TERM_CRITERIA_EPS, iterations, 1e-3)
    _, labels, _ = cv2.kmeans(feats, 2, start, crit, 1, cv2.KMEANS_USE_INITIAL_LABELS)
    side = labels.ravel() == 1
    if min(int(side.sum()), int((~side).sum())) < 0.25 * len(P):
        return None
    return _two_parts(region, ys, xs, side)


def _two_parts(
    region: Region, ys: npt.NDArray[np.intp], xs: npt.NDArray[np.intp], side: BoolArray
) -> tuple[Region, Region] | None:
    """The region's pixels (ys, xs) (in its mask) where `side` is False, and where it is True;
    None when a part is empty."""
    parts = []
    for s in (False, True):
        m = np.zeros_like(region.mask)
        m[ys[side == s], xs[side == s]] = True
        r = _region(m, *region.bbox[:2])
        if r is None:
            return None
        if region.outline is not None:  # the part's pixels of the parent's outline mask
            x0, y0 = r.bbox[0] - region.bbox[0], r.bbox[1] - region.bbox[1]
            h, w = r.mask.shape
            r = replace(r, outline=r.mask & region.outline[y0 : y0 + h, x0 : x0 + w])
        parts.append(r)
    return parts[0], parts[1]


def cut_region(
    region: Region, point: FloatArray, normal: FloatArray
) -> tuple[Region, Region] | None:
    """The parts of a region on either side of the line through `point` (u, v) [px] across
    `normal` (2,): first the pixels with (x - point) . normal < 0. None when a part is empty."""
    ys, xs = np.nonzero(region.mask)
    x0, y0 = region.bbox[:2]
    side = (xs + x0 - point[0]) * normal[0] + (ys + y0 - point[1]) * normal[1] >= 0
    return _two_parts(region, ys, xs, side)


def _split_discs(mask: U8Array, p: LitchiParams) -> list[BoolArray]:
    """Split one component (0/1 crop) into round fruit by a greedy cover with inscribed discs.

    Touching fruit that overlap in view leave too shallow a neck for the erosion split (two
    discs of radius r whose centres are d apart only separate by erosion for d >~ 1.4 r), so
    the parts are found as discs instead: local maxima of the distance transform, largest
    first, are accepted as fruit centres when they lie at least `disc_min_sep` radii from the
    accepted ones and their inscribed disc adds at least `disc_min_new` of its area of mask
    pixels not yet covered. Each pixel then joins the disc of least power distance
    |x - c|^2 - r^2. A component no larger than `disc_split_area` single discs is kept whole.
    """
    padded = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = np.asarray(cv2.distanceTransform(padded, cv2.DIST_L2, 5), np.float32)
    r0 = float(cv2.minMaxLoc(dist)[1])
    area = cv2.countNonZero(mask)
    if r0 < 2.0 or area < p.disc_split_area * np.pi * r0 * r0:
        return [mask > 0]
    peak = (dist >= cv2.dilate(dist, np.ones((3, 3), np.uint8))) & (dist >= p.disc_min_r * r0)
    ys, xs = np.nonzero(peak)
    rs = dist[ys, xs]
    order = np.argsort(-rs, kind="stable")
    # few candidates (~5-15): plain Python floats for the bookkeeping
    cand = [(float(xs[i]), float(ys[i]), float(rs[i])) for i in order]
    ax = np.arange(padded.shape[1], dtype=np.float32)
    ay = np.arange(padded.shape[0], dtype=np.float32)
    free = padded > 0  # mask pixels no accepted disc covers yet
    centres: list[tuple[float, float, float]] = []
    H, W = padded.shape
    for cx, cy, cr in cand:
        # later candidates (smaller radii) too near an accepted centre cannot be accepted
        if any(
            math.hypot(cx - ax_, cy - ay_) < p.disc_min_sep * max(ar, cr)
            for ax_, ay_, ar in centres
        ):
            continue
        x0, x1 = max(0, int(cx - cr)), min(W, int(cx + cr) + 2)
        y0, y1 = max(0, int(cy - cr)), min(H, int(cy + cr) + 2)
        disc = ((ay[y0:y1, None] - cy) ** 2 + (ax[None, x0:x1] - cx) ** 2) <= cr * cr
        window = free[y0:y1, x0:x1]
        if np.count_nonzero(disc & window) < p.disc_min_new * np.count_nonzero(disc):
            continue
        centres.append((cx, cy, cr))
        window &= ~disc
        if len(centres) >= p.disc_max_parts:
            break
    if len(centres) <= 1:
        return [mask > 0]
    ax, ay = ax[1:-1], ay[1:-1]
    best = np.full(mask.shape, np.inf, np.float32)
    owner = np.zeros(mask.shape, np.uint8)
    for k, (cx, cy, cr) in enumerate(centres):
        power = (ay[:, None] - cy) ** 2 + (ax[None, :] - cx) ** 2 - cr * cr
        closer = power < best
        np.copyto(best, power, where=closer)
        np.copyto(owner, k, where=closer)
    owner[mask == 0] = 255
    parts = [owner == k for k in range(len(centres))]
    return [pm for pm in parts if pm.any()]


def _mean_at(value: U8Array, mask: BoolArray, x0: int, y0: int, f: int) -> float:
    """Mean of `value` (at 1/f resolution) over a full-resolution bool crop at (x0, y0)."""
    sx, sy = (-x0) % f, (-y0) % f  # first crop pixels on the 1/f grid
    sub = mask[sy::f, sx::f]
    vx, vy = (x0 + sx) // f, (y0 + sy) // f
    v = value[vy : vy + sub.shape[0], vx : vx + sub.shape[1]]
    sub = sub[: v.shape[0], : v.shape[1]]
    if not sub.any():
        return float("inf")
    return float(cv2.mean(v, sub.astype(np.uint8))[0])


def _median_u8(value: U8Array, mask: U8Array) -> float:
    """np.median of the uint8 values where mask != 0 (non-empty), from their histogram: the
    same value (the middle one, or the mean of the two middle ones), without sorting."""
    hist = cv2.calcHist([value], [0], mask, [256], [0, 256]).ravel()
    cum = np.cumsum(hist)
    n = int(cum[-1])
    lo = int(np.searchsorted(cum, (n - 1) // 2, side="right"))  # value of rank (n - 1) // 2
    hi = int(np.searchsorted(cum, n // 2, side="right"))  # value of rank n // 2
    return (lo + hi) / 2.0


def _litchi_regions(
    small: U8Array, value: U8Array, f: int, shape: tuple[int, int], p: LitchiParams
) -> list[Region]:
    """Regions of a mask found at 1/f resolution: its connected components, each upsampled to
    full resolution and split there into touching fruit (the split needs the fruit's full
    radius in pixels: at half resolution a litchi is ~8 px across its radius).

    A region whose mean raw brightness `value` (max(B, G, R) at 1/f) is below
    `min_rel_brightness` of the median over all fruit pixels is dropped: the illumination
    normalisation lifts dark areas up to 6x, and there noise and coloured stray light (purple
    LEDs on leaves and hairs) pass for red.
    """
    fg = small > 0
    dark = None
    if p.min_rel_brightness > 0 and fg.any():
        dark = p.min_rel_brightness * _median_u8(value, small)
    min_area = max(p.split.min_area_px, int(p.split.min_area_frac * shape[0] * shape[1]))
    # the inscribed radius of each component at 1/f, and the image's fruit scale (the largest)
    dist = np.asarray(cv2.distanceTransform(small, cv2.DIST_L2, 3), np.float32)
    comps = []
    for x, y, crop in _components(small):
        if cv2.countNonZero(crop) * f * f < min_area:
            continue
        h, w = crop.shape
        comps.append((x, y, crop, cv2.minMaxLoc(dist[y : y + h, x : x + w], crop)[1]))
    scale = max((c[3] for c in comps), default=0.0)
    out: list[Region] = []
    for x, y, crop, r_in in comps:
        up = (crop, x, y) if f == 1 else _upscale_mask(crop * np.uint8(255), x, y, f, shape)
        if up is None:
            continue
        m, ux, uy = up
        if int(m.sum()) < 2 * min_area:
            parts = [m > 0]
        elif p.split_by_discs and r_in < p.disc_min_scale * scale:
            parts = [m > 0]  # thin (a stem, a rim): not a chain of fruit
        elif p.split_by_discs:
            parts = _split_discs(m, p)
        else:
            parts = _split_component(m, p.split)
        for pm in parts:
            if dark is not None and _mean_at(value, pm, ux, uy, f) < dark:
                continue
            r = _region(pm, ux, uy)
            if r is not None and r.area >= min_area:
                out.append(r)
    return out


def _hough_refine(p: LitchiParams) -> Callable[[Region], Region]:
    """Replace a region's centroid by the centre of a Hough circle that explains it."""

    def refine(r: Region) -> Region:
        m = r.mask.astype(np.uint8) * 255
        pad = max(4, int(0.5 * r.radius))
        m = np.asarray(
            cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0), np.uint8
        )
        dist = cv2.distanceTransform(m, cv2.DIST_L2, 5)
        r_in = float(dist.max())
        if r_in < 4:
            return r
        blur = cv2.GaussianBlur(m, (0, 0), max(1.0, 0.08 * r_in))
        circles = cv2.HoughCircles(
            blur,
            cv2.HOUGH_GRADIENT,
            dp=1,
            minDist=max(2.0, r_in),
            param1=100,
            param2=max(8.0, 0.6 * r_in),
            minRadius=max(3, int(0.8 * r_in)),
            maxRadius=int(2.0 * r_in) + 2,
        )
        if circles is None:
            return r
        yy, xx = np.mgrid[0 : m.shape[0], 0 : m.shape[1]]
        inside_mask = m > 0
        for cx, cy, cr in circles[0][:3]:
            disk = (xx - cx) ** 2 + (yy - cy) ** 2 <= cr**2
            n_disk = int(disk.sum())
            if n_disk == 0:
                continue
            cover = float((disk & inside_mask).sum()) / n_disk
            support = float((disk & inside_mask).sum()) / max(1, r.area)
            if cover >= p.circle_min_cover and support >= p.circle_min_support:
                x0, y0 = r.bbox[0] - pad, r.bbox[1] - pad
                return Region(
                    np.array([float(cx) + x0, float(cy) + y0]),
                    r.bbox,
                    r.area,
                    r.mask,
                    float(cr),
                    circle=True,
                )
        return r

    return refine


def segment_litchi(image: U8Array, params: LitchiParams | None = None) -> Segmentation:
    """Litchi method: wavelet normalisation, K-means fruit cluster, disc split, centroids.

    Colour clustering and morphology run at the working resolution (an area downscale,
    `LitchiParams.work_min_px`); each connected component is then upsampled to the image and
    split into round fruit there (`_split_discs`); dim regions are dropped (`_litchi_regions`).

    Args:
        image: BGR uint8 image (H, W, 3).
        params: Parameters; defaults suit red fruit under daylight, low and coloured LED light.
    """
    return segment_litchi_views([image], params)[0]


def segment_litchi_views(
    images: Sequence[U8Array], params: LitchiParams | None = None
) -> tuple[Segmentation, ...]:
    """`segment_litchi` of several views of one scene (a rig's cameras) with one colour model.

    The K-means clusters are fitted once on samples pooled from all the views, so that every
    camera draws the same fruit / not-fruit boundary in colour (the matcher compares the
    silhouettes) and the clustering is paid once.
    """
    p = params or LitchiParams()
    imgs = [_check_image(im) for im in images]
    fs = [_work_factor(im.shape, p) for im in imgs]
    works = [_working_lab(im, p, f) for im, f in zip(imgs, fs, strict=True)]
    labs = [lab for lab, _ in works]
    lut = _fruit_table(labs, p) if labs else None
    refine = _hough_refine(p) if p.hough else None
    out = []
    for img, f, (lab, value) in zip(imgs, fs, works, strict=True):
        # np.take: the same look-up as lut[index], ~3x faster than fancy indexing here
        raw = np.zeros(lab.shape[:2], np.uint8) if lut is None else np.take(lut, _lut_index(lab))
        small = _morphology(np.asarray(raw, np.uint8), p, f)
        shape = (img.shape[0], img.shape[1])
        regions = _litchi_regions(small, value, f, shape, p)
        if refine is not None:
            regions = [refine(r) for r in regions]
        regions.sort(key=lambda r: (float(r.centroid[1]), float(r.centroid[0])))
        if f == 1:
            fg = small
        else:
            fg = np.zeros(img.shape[:2], np.uint8)
            for r in regions:
                x0, y0, x1, y1 = r.bbox
                fg[y0:y1, x0:x1][r.mask] = 255
        out.append(Segmentation(tuple(regions), fg))
    return tuple(out)


SEGMENTERS: Mapping[str, Callable[[U8Array], Segmentation]] = {
    "rose": segment_rose,
    "litchi": segment_litchi,
}


def segment(image: U8Array, crop: str) -> Segmentation:
    """Segment one image with the crop's method ("rose" or "litchi")."""
    try:
        fn = SEGMENTERS[crop]
    except KeyError:
        raise VisionError(f"unknown crop {crop!r} (choose from: {', '.join(SEGMENTERS)})") from None
    return fn(image)
