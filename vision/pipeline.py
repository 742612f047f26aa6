"""Localisation pipelines: images + rig -> 3D targets (segment, match, triangulate).

`localize(images, rig, crop="rose", method=None)` is the entry point the episode calls. A rose
target is one bloom; a litchi target is one fruit (the episode groups fruit into clusters).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vision.camera import FloatArray, Rig
from vision.errors import VisionError
from vision.match import Match, get_matcher, refine_match
from vision.segment import SEGMENTERS, Segmentation, U8Array, segment_litchi_views
from vision.triangulate import triangulate

# The default matching method per crop, for a stereo pair and for three or more cameras: the
# best as measured on rendered scenes (recall, precision, 3D error; docs/vision.md,
# scripts/bench_vision.py). With 4 cameras the multi-camera matcher found 78 % of the rose
# blooms against 53 % for the pairwise epipolar matcher; on pairs the epipolar matcher led.
DEFAULT_METHOD: Mapping[str, tuple[str, str]] = {
    "rose": ("epipolar", "multi"),
    "litchi": ("epipolar", "multi"),
}


@dataclass(frozen=True)
class Target:
    """One localised bloom (rose) or fruit (litchi).

    Attributes:
        position: (3,) position in the world frame [m].
        cameras: Indices (rig order) of the cameras that matched it.
        pixels: (n, 2) its pixel in each of those cameras [px].
        reprojection_error_px: RMS reprojection error over those cameras [px].
    """

    position: FloatArray
    cameras: tuple[int, ...]
    pixels: FloatArray
    reprojection_error_px: float

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=np.float64).reshape(3)
        pix = np.asarray(self.pixels, dtype=np.float64).reshape(-1, 2)
        if pix.shape[0] != len(self.cameras):
            raise VisionError(f"target: {pix.shape[0]} pixel(s) for {len(self.cameras)} camera(s)")
        pos.flags.writeable = False
        pix.flags.writeable = False
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "pixels", pix)
        object.__setattr__(self, "cameras", tuple(int(c) for c in self.cameras))

    def to_dict(self) -> dict[str, Any]:
        """The localisation-answer record (DESIGN.md)."""
        return {
            "position": [round(float(x), 6) for x in self.position],
            "cameras": list(self.cameras),
            "pixels": [[round(float(u), 3), round(float(v), 3)] for u, v in self.pixels],
            "reprojection_error_px": round(float(self.reprojection_error_px), 4),
        }


# Silhouette agreement needed to keep a match, per crop. Litchi clusters are alike discs on the
# same epipolar lines, and once touching fruit are split most false litchi targets are
# cross-matches 25-90 mm off in depth whose silhouettes agree less: on litchi_default seeds
# 0-7, 0.8 -> 0.9 took precision from 89 % to 98 % for 98 % -> 91 % of the clusters
# (docs/vision.md).
MIN_AGREEMENT: Mapping[str, float] = {"rose": 0.8, "litchi": 0.9}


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
    """

    max_reprojection_px: float = 4.0
    near_m: float = 0.2
    far_m: float = 2.0
    align: bool = True
    min_agreement: float | None = None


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
    get_matcher(m)  # raises with the valid names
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
        method: "epipolar", "ncc" or "multi"; None takes the crop's measured default.
        params: Post-triangulation checks.
    """
    p = params or PipelineParams()
    m = resolve_method(crop, method, len(rig))
    if len(rig) < 2:
        raise VisionError("localize needs a rig of at least two cameras")
    rig.check_images(images)
    t0 = time.perf_counter()
    if crop == "litchi":  # one colour model for all the views
        segs = segment_litchi_views(images)
    else:
        seg_fn = SEGMENTERS[crop]
        segs = tuple(seg_fn(img) for img in images)
    t1 = time.perf_counter()
    matches = tuple(get_matcher(m)(rig, segs, images))
    if p.align:
        matches = tuple(refine_match(rig, segs, mt) for mt in matches)
    t2 = time.perf_counter()
    min_agreement = MIN_AGREEMENT[crop] if p.min_agreement is None else p.min_agreement
    targets = []
    for mt in matches:
        if p.align and mt.agreement < min_agreement:
            continue
        cams = [rig[c] for c in mt.cameras]
        tri = triangulate(cams, mt.pixels)
        if not np.all(np.isfinite(tri.position)) or tri.rms_px > p.max_reprojection_px:
            continue
        depths = np.array([c.depth(tri.position[None])[0] for c in cams])
        if np.any(depths < p.near_m) or np.any(depths > p.far_m):
            continue
        targets.append(Target(tri.position, mt.cameras, mt.pixels, tri.rms_px))
    t3 = time.perf_counter()
    timing = {
        "segment": (t1 - t0) * 1e3,
        "match": (t2 - t1) * 1e3,
        "triangulate": (t3 - t2) * 1e3,
        "total": (t3 - t0) * 1e3,
    }
    return Localization(tuple(targets), segs, matches, timing, m)


def localize(
    images: Sequence[U8Array], rig: Rig, crop: str = "rose", method: str | None = None
) -> list[Target]:
    """3D targets (world frame) from one image per camera.

    Args:
        images: One BGR uint8 image (H, W, 3) per camera, in rig order.
        rig: The calibrated cameras (n >= 2).
        crop: "rose" (a target per bloom) or "litchi" (a target per fruit).
        method: "epipolar", "ncc" or "multi"; None takes the crop's measured default.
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
