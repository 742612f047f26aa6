"""Segmentation of blooms and fruit into regions with centroids.

Two methods, after the papers (see ../shared/papers/README.md):

- `segment_rose` (Rosa damascena paper): HSI hue threshold, one opening, then repeated erosion
  and dilation that splits touching blooms: a region is replaced by its parts whenever eroding it
  further separates it into parts that each survive more erosions (computed exactly with a
  Euclidean distance transform: eroding k times by a disk keeps the pixels farther than k from
  the background), region centroids.
- `segment_litchi` (litchi paper): wavelet illumination normalisation, K-means colour clustering
  into fruit / leaf / branch / background clusters, the same split of touching fruit, and Hough
  circles that recover the centre of partly occluded fruit.

Images are BGR uint8 (H, W, 3) as cv2 reads them. Pixel (0, 0) is the centre of the top-left
pixel. Thresholds are parameters (frozen dataclasses with defaults).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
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
    """

    centroid: FloatArray
    bbox: tuple[int, int, int, int]
    area: int
    mask: BoolArray = field(repr=False)
    radius: float
    circle: bool = False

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
        wavelet_level: Decomposition level (the approximation at this level is the illumination).
        k: K-means clusters (fruit, leaf, branch, background and spares).
        kmeans_stride: Pixel subsampling stride for fitting the clusters.
        kmeans_iterations: Lloyd iterations.
        fruit_hue_lo_deg: Lab hue angle atan2(b*, a*) window of a fruit cluster [deg]...
        fruit_hue_hi_deg: ... (red ~ 20-40, orange ~ 50-60, magenta < 0).
        fruit_chroma_min: Minimum Lab chroma of a fruit cluster centre and of fruit pixels.
        open_px: Opening kernel size [px].
        close_frac: Closing disk diameter as a fraction of min(H, W): bridges the gaps that a
            calyx or a thin stem cuts through one fruit (the split step re-separates fruit).
        circle_min_cover: Fraction of a Hough circle that must be fruit to accept it.
        circle_min_support: Fraction of a region's pixels a circle must explain to replace the
            region centroid by the circle centre.
        split: Splitting of touching fruit.
    """

    wavelet: str = "haar"
    wavelet_level: int = 4
    k: int = 6
    kmeans_stride: int = 8
    kmeans_iterations: int = 12
    fruit_hue_lo_deg: float = 5.0
    fruit_hue_hi_deg: float = 62.0
    fruit_chroma_min: float = 28.0
    open_px: int = 5
    close_frac: float = 0.0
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


def _peaks(dist: npt.NDArray[np.float32], m: BoolArray, above: float) -> int:
    """Connected groups of 3x3 local maxima of dist inside m higher than `above`.

    Every component of {dist > k} inside m holds one such group at least (its highest pixel):
    fewer than two groups above k + min_depth, and no erosion level splits m.
    """
    d = np.where(m, dist, 0.0).astype(np.float32)
    loc = ((d >= cv2.dilate(d, np.ones((3, 3), np.uint8))) & (d >= above)).astype(np.uint8)
    return int(cv2.connectedComponentsWithAlgorithm(loc, 8, cv2.CV_32S, _CCL)[0]) - 1


def _split_markers(mask: U8Array, dist: npt.NDArray[np.float32], p: SplitParams) -> list[BoolArray]:
    """Parts of one connected mask that survive repeated erosion as separate blobs."""
    out: list[BoolArray] = []
    stack: list[tuple[BoolArray, float]] = [(mask > 0, 0.0)]
    while stack:
        m, level = stack.pop()
        dmax = float(dist[m].max()) if m.any() else 0.0
        found = False
        k = level + 1.0
        n_levels = 0
        if _peaks(dist, m, k + p.min_depth_px) < 2:
            k = np.inf  # a single peak: no level splits m
        while k < dmax - p.min_depth_px and n_levels < p.max_levels:
            n_levels += 1
            sub = ((dist > k) & m).astype(np.uint8)
            n, lab = cv2.connectedComponentsWithAlgorithm(sub, 8, cv2.CV_32S, _CCL)
            if n > 2:
                parts = []
                for j in range(1, n):
                    pm = lab == j
                    peak = float(dist[pm].max())
                    depth = peak - k
                    if depth >= max(p.min_depth_px, p.min_depth_ratio * peak):
                        parts.append(pm)
                if len(parts) >= 2:
                    stack.extend((pm, k) for pm in parts)
                    found = True
                    break
            k += 1.0
        if not found:
            out.append(m)
    return out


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


def regions_from_mask(
    mask: U8Array, split: SplitParams, refine: Callable[[Region], Region] | None = None
) -> tuple[Region, ...]:
    """Connected components of a binary mask, split into touching blobs, as regions."""
    n, lab, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, _CCL)
    min_area = max(split.min_area_px, int(split.min_area_frac * mask.shape[0] * mask.shape[1]))
    regions: list[Region] = []
    for j in range(1, n):
        x, y, w, h, area = (int(s) for s in stats[j])
        if area < min_area:
            continue
        crop = (lab[y : y + h, x : x + w] == j).astype(np.uint8)
        parts = _split_component(crop, split) if area >= 2 * min_area else [crop > 0]
        for pm in parts:
            a = int(pm.sum())
            if a < min_area:
                continue
            ys, xs = np.nonzero(pm)
            x0, y0 = int(xs.min()), int(ys.min())
            x1, y1 = int(xs.max()) + 1, int(ys.max()) + 1
            r = Region(
                centroid=np.array([xs.mean() + x, ys.mean() + y]),
                bbox=(x + x0, y + y0, x + x1, y + y1),
                area=a,
                mask=pm[y0:y1, x0:x1].copy(),
                radius=float(np.sqrt(a / np.pi)),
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
    return _closing(_opening(np.asarray(ok, np.uint8), p.open_px), p.close_px)


def segment_rose(image: U8Array, params: RoseParams | None = None) -> Segmentation:
    """Rose method: hue threshold, opening, erosion/dilation splitting, centroids.

    Args:
        image: BGR uint8 image (H, W, 3).
        params: Thresholds; defaults suit pink-to-red blooms under daylight and low light.
    """
    p = params or RoseParams()
    mask = rose_mask(image, p)
    return Segmentation(regions_from_mask(mask, p.split), mask)


# ---- litchi -------------------------------------------------------------------------------
def normalize_illumination(image: U8Array, wavelet: str = "haar", level: int = 4) -> U8Array:
    """Wavelet illumination normalisation: divide by the low-frequency luminance.

    The approximation coefficients at `level` of the log-luminance are the (smooth) illumination;
    dividing it out leaves reflectance, so shadowed and sunlit fruit get similar brightness. For
    speed the first two levels are an area downscale by 4 (the Haar approximation is a block
    mean), the rest a PyWavelets decomposition; the approximation is upsampled bilinearly.
    """
    img = _check_image(image)
    H, W = img.shape[:2]
    lum = cv2.max(cv2.max(img[:, :, 0], img[:, :, 1]), img[:, :, 2])
    pre = 4 if min(H, W) >= 64 else 1
    small = cv2.resize(lum, (max(1, W // pre), max(1, H // pre)), interpolation=cv2.INTER_AREA)
    log = np.log1p(small.astype(np.float32))
    rest = max(0, level - int(np.log2(pre)))
    max_level = pywt.dwt_max_level(min(log.shape), pywt.Wavelet(wavelet).dec_len)
    lev = max(0, min(rest, max_level))
    # orthonormal 2D approximation coefficients carry a gain of 2 per level
    approx = pywt.wavedec2(log, wavelet, level=lev)[0] / (2.0**lev) if lev > 0 else log
    illum = cv2.resize(approx.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
    gain = np.exp(np.float32(np.log1p(160.0)) - illum)  # local illumination -> ~160 grey levels
    gain = np.clip(gain, 0.5, 6.0)
    out = img.astype(np.float32) * gain[:, :, None]
    return np.asarray(np.clip(out, 0, 255), dtype=np.uint8)


def _kmeans(X: FloatArray, k: int, iterations: int, seeds: FloatArray | None = None) -> FloatArray:
    """Deterministic Lloyd K-means (given seeds, then robust farthest points). (k, d) centres."""
    n = X.shape[0]
    k = min(k, n)
    centres = [X[int(np.argmin(np.linalg.norm(X - X.mean(0), axis=1)))]]
    if seeds is not None:
        centres.extend(np.atleast_2d(seeds)[: max(0, k - 1)])
    d2 = np.min([np.sum((X - c) ** 2, axis=1) for c in centres], axis=0)
    for _ in range(len(centres), k):
        # the farthest points are outliers (glare, noise): take the 98th percentile of distance
        idx = int(np.argsort(d2)[int(0.98 * (n - 1))])
        centres.append(X[idx])
        d2 = np.minimum(d2, np.sum((X - X[idx]) ** 2, axis=1))
    C = np.array(centres)
    for _ in range(iterations):
        lab = _nearest(X, C)
        for j in range(k):
            sel = lab == j
            if sel.any():
                C[j] = X[sel].mean(0)
    return C


def _nearest(X: npt.NDArray[np.floating], C: npt.NDArray[np.floating]) -> npt.NDArray[np.intp]:
    """Index of the nearest centre for each row: argmin |x - c|^2 = argmin (|c|^2 - 2 x.c)."""
    Cf = C.astype(X.dtype)
    cols = [np.ascontiguousarray(X[:, i]) for i in range(X.shape[1])]
    score = np.empty((Cf.shape[0], X.shape[0]), X.dtype)
    for j, c in enumerate(Cf):
        acc = np.full(X.shape[0], (c * c).sum(), X.dtype)
        for i, col in enumerate(cols):
            acc -= (2.0 * c[i]) * col
        score[j] = acc
    return np.asarray(np.argmin(score, axis=0))


def _nearest_is(
    X: npt.NDArray[np.float32], C: FloatArray, member: npt.NDArray[np.bool_]
) -> npt.NDArray[np.bool_]:
    """Whether each row's nearest centre is a member (running minima: fast on full images)."""
    cols = [np.ascontiguousarray(X[:, i]) for i in range(X.shape[1])]
    best = {
        True: np.full(X.shape[0], np.inf, np.float32),
        False: np.full(X.shape[0], np.inf, np.float32),
    }
    for c, is_member in zip(C.astype(np.float32), member, strict=True):
        acc = np.full(X.shape[0], (c * c).sum(), np.float32)
        for i, col in enumerate(cols):
            acc -= (2.0 * c[i]) * col
        np.minimum(best[bool(is_member)], acc, out=best[bool(is_member)])
    return np.asarray(best[True] < best[False])


def _fruit_clusters(C: FloatArray, p: LitchiParams) -> npt.NDArray[np.bool_]:
    """Which K-means centres (L', a*, b*) are fruit: Lab hue in the window, chroma high enough."""
    hue = np.degrees(np.arctan2(C[:, 2], C[:, 1]))
    chroma = np.hypot(C[:, 1], C[:, 2])
    return np.asarray(
        (hue >= p.fruit_hue_lo_deg) & (hue <= p.fruit_hue_hi_deg) & (chroma >= p.fruit_chroma_min)
    )


def litchi_mask(image: U8Array, params: LitchiParams | None = None) -> U8Array:
    """Binary mask (uint8 0/255) of red-fruit pixels: wavelet normalisation + K-means clusters."""
    p = params or LitchiParams()
    norm = normalize_illumination(image, p.wavelet, p.wavelet_level)
    lab = cv2.cvtColor(norm, cv2.COLOR_BGR2Lab)
    L, A, B = cv2.split(lab)
    a = A.astype(np.float32) - 128.0  # 8-bit Lab has a*, b* offset by 128
    b = B.astype(np.float32) - 128.0
    # features: L (down-weighted), a*, b*
    feat = np.stack([0.35 * L.astype(np.float32), a, b], axis=2).reshape(-1, 3)
    s = max(1, p.kmeans_stride)
    sample = np.stack(
        [0.35 * L[::s, ::s].astype(np.float64), a[::s, ::s], b[::s, ::s]], axis=2
    ).reshape(-1, 3)
    C = _kmeans(sample, p.k, p.kmeans_iterations)
    fruit = _fruit_clusters(C, p)
    if not fruit.any():
        # A few fruit among many leaves can be absorbed by a larger cluster: seed one centre
        # with the reddest samples (99.5th percentile of chroma in the fruit hue window).
        sh = np.degrees(np.arctan2(sample[:, 2], sample[:, 1]))
        ok = (sh >= p.fruit_hue_lo_deg) & (sh <= p.fruit_hue_hi_deg)
        red = np.where(ok, np.hypot(sample[:, 1], sample[:, 2]), 0.0)
        if np.count_nonzero(red >= p.fruit_chroma_min) >= 4:
            cut = max(p.fruit_chroma_min, float(np.percentile(red[red > 0], 99.5)))
            seed = sample[red >= min(cut, float(red.max()))].mean(axis=0, keepdims=True)
            C = _kmeans(sample, p.k, p.kmeans_iterations, seed)
            fruit = _fruit_clusters(C, p)
    if not fruit.any():
        return np.zeros(image.shape[:2], np.uint8)
    mask = _nearest_is(feat, C, fruit).reshape(image.shape[:2])
    # pixel-level check as well: a pixel of a fruit cluster must itself be red enough
    mag, ang = cv2.cartToPolar(a, b, angleInDegrees=True)  # angle of (a*, b*) in 0..360
    ang = np.where(ang > 180.0, ang - 360.0, ang)
    mask &= (ang >= p.fruit_hue_lo_deg - 10) & (ang <= p.fruit_hue_hi_deg + 10)
    mask &= mag >= 0.7 * p.fruit_chroma_min
    out = _opening(mask.astype(np.uint8) * 255, p.open_px)
    close = round(p.close_frac * min(out.shape)) | 1
    return _closing(out, close) if close >= 3 else out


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
    """Litchi method: wavelet normalisation, K-means fruit cluster, split, Hough circle centres.

    Args:
        image: BGR uint8 image (H, W, 3).
        params: Parameters; defaults suit red fruit under daylight, low and coloured LED light.
    """
    p = params or LitchiParams()
    mask = litchi_mask(image, p)
    return Segmentation(regions_from_mask(mask, p.split, _hough_refine(p)), mask)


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
