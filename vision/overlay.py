"""Drawing regions, centroids, matches and epipolar lines onto images (for --overlay)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from vision.camera import Camera, FloatArray
from vision.epipolar import epipolar_lines, fundamental, line_segment_in_image
from vision.segment import Segmentation, U8Array

REGION_BGR = (255, 255, 0)
CENTROID_BGR = (0, 255, 255)
MATCH_BGR = (0, 255, 0)
EPI_BGR = (255, 0, 255)


def _pt(uv: FloatArray) -> tuple[int, int]:
    return round(float(uv[0])), round(float(uv[1]))


def draw_segmentation(image: U8Array, seg: Segmentation) -> U8Array:
    """A copy of the image with region outlines, boxes, centroids and circles drawn."""
    out = image.copy()
    thick = max(1, round(min(image.shape[:2]) / 400))
    for r in seg.regions:
        x0, y0 = r.bbox[:2]
        m = r.mask.astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, REGION_BGR, thick, offset=(x0, y0))
        c = _pt(r.centroid)
        if r.circle:
            cv2.circle(out, c, round(r.radius), (0, 128, 255), thick)
        cv2.drawMarker(out, c, CENTROID_BGR, cv2.MARKER_CROSS, 6 * thick + 4, thick)
    return out


def draw_localization(
    images: Sequence[U8Array],
    cameras: Sequence[Camera],
    segs: Sequence[Segmentation],
    pixels: Sequence[Sequence[tuple[int, FloatArray]]],
) -> list[U8Array]:
    """Each image with its regions, matched pixels (numbered) and epipolar lines drawn.

    Args:
        images: One BGR image per camera.
        cameras: The cameras.
        segs: One segmentation per camera.
        pixels: Per target, (camera index, pixel) pairs of its matched observations.
    """
    outs = [draw_segmentation(im, s) for im, s in zip(images, segs, strict=True)]
    for n, obs in enumerate(pixels):
        ref_cam, ref_uv = obs[0]
        for ci, uv in obs:
            cv2.circle(outs[ci], _pt(uv), 4, MATCH_BGR, 2)
            cv2.putText(outs[ci], str(n), _pt(uv + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, MATCH_BGR, 1)
            if ci == ref_cam:
                continue
            a, b = cameras[ref_cam], cameras[ci]
            line = epipolar_lines(fundamental(a, b), a.undistort_pixels(ref_uv[None]))[0]
            seg_pts = line_segment_in_image(line, b.width, b.height)
            if seg_pts:
                cv2.line(outs[ci], _pt(seg_pts[0]), _pt(seg_pts[1]), EPI_BGR, 1)
    return outs
