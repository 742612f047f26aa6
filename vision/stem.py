"""A bloom's stem from the images: follow it down from the head, triangulate it as a 3D line.

The rose paper cuts the stem below the sepals, and a bloom's head tilts by up to ~30 degrees:
a cut point placed straight below the head's centre then lies centimetres beside the stem, most
of it in depth, where a stereo pair is weakest. The stem itself is a thin straight line under
the head in every camera that sees it. In each view it is followed row by row from below the
head's lowest pixels (a green run about a stem's width wide, stepping at most a few pixels per
row), and a line is fitted to the run centres; two views' lines span two planes through their
cameras whose intersection is the stem's axis in 3D (line triangulation: the horizontal
baseline of a rig is well conditioned for a near-vertical line, and the line fit over tens of
rows gives sub-pixel columns). Nothing here knows how the scene was made; the widths and
lengths are priors of the crop, in metres, scaled by the depth of the head.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision.camera import FloatArray, Rig
from vision.segment import Region, U8Array


@dataclass(frozen=True)
class StemParams:
    """Priors and thresholds of the stem follower.

    Attributes:
        hue: OpenCV hue range (0..180) of green plant parts.
        min_saturation: Minimum HSV saturation (0..255) of a green pixel (sky and soil are
            below, or outside the hue range).
        width_m: Stem widths accepted [m] (a rose peduncle is 3.6..6.4 mm thick), widened by
            `width_slack_px` for the blur of a pixel grid.
        width_slack_px: Pixels added to both ends of the width range [px].
        skip_m: Length below the head's lowest pixel skipped (receptacle and sepals) [m].
        length_m: Length of stem followed below that [m].
        start_m: Largest sideways distance of the stem's first run from the head's bottom
            centre [m] (a tilted head shows its receptacle off centre).
        step_px: Largest sideways step of the stem between neighbouring rows [px].
        max_gap_rows: Rows without a stem run (a leaf in front, a crossing cane) before
            giving up.
        min_rows: Fraction of the followed rows that must hold the stem.
        min_whole: Fraction of the followed rows where the stem must stand alone (its run
            touching nothing else green).
        max_tilt_deg: Largest angle of the stem from the image's vertical [deg].
        max_residual_px: Largest RMS distance of the run centres from the fitted line [px].
        max_offset_m: Largest distance of the 3D axis from the head's centre [m] (the stem
            continues the head's axis; farther, it is another stem).
        max_axis_tilt_deg: Largest angle of the 3D axis from the vertical [deg].
        min_angle_deg: Smallest angle between the two views' planes [deg] (nearly parallel
            planes leave the depth undetermined).
    """

    hue: tuple[int, int] = (25, 95)
    min_saturation: int = 50
    width_m: tuple[float, float] = (0.0025, 0.008)
    width_slack_px: float = 1.5
    skip_m: float = 0.012
    length_m: float = 0.03
    start_m: float = 0.015
    step_px: int = 2
    max_gap_rows: int = 10
    min_rows: float = 0.5
    min_whole: float = 0.3
    max_tilt_deg: float = 40.0
    max_residual_px: float = 1.0
    max_offset_m: float = 0.012
    max_axis_tilt_deg: float = 40.0
    min_angle_deg: float = 2.0


@dataclass(frozen=True)
class StemLine:
    """A stem in one image: u = u0 + slope * (v - v0) for v in [v0, v1].

    Attributes:
        u0: Column at the first followed row [px].
        v0: First followed row [px].
        v1: Last followed row [px].
        slope: du / dv.
        rows: Rows that held a stem run.
        residual_px: RMS distance of the run centres from the line [px].
    """

    u0: float
    v0: float
    v1: float
    slope: float
    rows: int
    residual_px: float

    def points(self) -> FloatArray:
        """The line's two ends (2, 2) [px]."""
        return np.array([[self.u0, self.v0], [self.u0 + self.slope * (self.v1 - self.v0), self.v1]])


@dataclass(frozen=True)
class StemAxis:
    """A stem's axis in the world frame.

    Attributes:
        point: (3,) the axis point nearest the head's centre [m].
        direction: (3,) unit direction, pointing up (+z).
        offset_m: Distance of the head's centre from the axis [m].
        cameras: The cameras whose lines made it.
    """

    point: FloatArray
    direction: FloatArray
    offset_m: float
    cameras: tuple[int, int]


def green_mask(image: U8Array, p: StemParams) -> npt.NDArray[np.bool_]:
    """Green plant pixels of a BGR image (or crop)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lo = np.array([p.hue[0], p.min_saturation, 0], dtype=np.uint8)
    hi = np.array([p.hue[1], 255, 255], dtype=np.uint8)
    return cv2.inRange(hsv, lo, hi) > 0


def _runs(row: npt.NDArray[np.bool_]) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Starts and (exclusive) ends of the True runs of a 1D mask."""
    d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def follow_stem(
    image: U8Array,
    head: Region,
    centre_px: Sequence[float],
    px_per_m: float,
    params: StemParams | None = None,
) -> StemLine | None:
    """Follow a bloom's stem down from its head in one BGR image; None when it is not seen.

    Args:
        image: The camera image (BGR).
        head: The head's region in this image (its mask gives the head's lowest pixels).
        centre_px: The head's centre in this image (u, v) [px].
        px_per_m: Pixels per metre at the head's depth (f / depth).
        params: Thresholds; the defaults are the rose's.
    """
    p = params or StemParams()
    x0, y0, x1, _ = head.bbox
    uc = float(centre_px[0])
    band = max(2, round(p.start_m * px_per_m))
    near = np.abs(np.arange(x0, x1) - uc) <= band
    # The head's lowest pixels under its centre: the bottom of the columns near the centre.
    rows_hit = np.flatnonzero(head.mask[:, near].any(axis=1))
    if not len(rows_hit):
        return None
    v_top = y0 + int(rows_hit[-1]) + 1 + round(p.skip_m * px_per_m)
    n_rows = max(4, round(p.length_m * px_per_m))
    h, w = image.shape[:2]
    v_end = min(h, v_top + n_rows)
    half = band + n_rows  # the stem may lean up to 45 degrees
    u_lo, u_hi = max(0, int(uc - half)), min(w, int(uc + half) + 1)
    if v_top >= v_end or u_lo >= u_hi:
        return None
    green = green_mask(image[v_top:v_end, u_lo:u_hi], p)
    w_lo = p.width_m[0] * px_per_m - p.width_slack_px
    w_hi = p.width_m[1] * px_per_m + p.width_slack_px
    us: list[float] = []
    vs: list[float] = []
    whole: list[bool] = []  # the row's run was the stem alone (not touching anything green)
    width = 0.0  # the stem's width as followed so far [px]
    gap = 0
    for k in range(green.shape[0]):
        starts, ends = _runs(green[k])
        lo = (u_lo + starts - 0.5).astype(np.float64)  # run edges [px]
        hi = (u_lo + ends - 0.5).astype(np.float64)
        if not us:
            if k > n_rows // 3:
                break  # no stem starts under the head
            # The first run: a stem's width, under the head's centre.
            off = np.abs(0.5 * (lo + hi) - uc)
            ok = (hi - lo >= w_lo) & (hi - lo <= w_hi) & (off <= band)
            if ok.any():
                j = int(np.argmin(np.where(ok, off, np.inf)))
                us.append(0.5 * float(lo[j] + hi[j]))
                vs.append(float(v_top + k))
                whole.append(True)
                width = float(hi[j] - lo[j])
            continue
        c = _predict(us, vs, whole, float(v_top + k))
        found = _stem_in_row(lo, hi, c, width, p)
        if found is None:
            gap += 1
            if gap > p.max_gap_rows:
                break
            continue
        gap = 0
        us.append(found[0])
        vs.append(float(v_top + k))
        whole.append(found[1])
        if found[1]:
            width = 0.8 * width + 0.2 * float(found[2])
    if sum(whole) < p.min_whole * n_rows:
        return None
    if len(us) < max(3, p.min_rows * n_rows):
        return None
    u, v = np.array(us), np.array(vs)
    b, a = np.polyfit(v - v[0], u, 1)
    res = float(np.sqrt(np.mean((a + b * (v - v[0]) - u) ** 2)))
    if res > p.max_residual_px or abs(np.degrees(np.arctan(b))) > p.max_tilt_deg:
        return None
    return StemLine(
        u0=float(a), v0=float(v[0]), v1=float(v[-1]), slope=float(b), rows=len(us), residual_px=res
    )


def _predict(us: list[float], vs: list[float], whole: list[bool], v: float) -> float:
    """The stem's column at row v from the rows where it stood alone (an edge shared with a
    crossing leaf follows the leaf): their line once there are enough, else their mean."""
    u = np.array(us)[whole]
    if len(u) < 6:
        return float(u.mean())
    b, a = np.polyfit(np.array(vs)[whole], u, 1)
    return float(a + b * v)


def _stem_in_row(
    lo: FloatArray, hi: FloatArray, c: float, width: float, p: StemParams
) -> tuple[float, bool, float] | None:
    """The stem's centre in one row's green runs (edges lo, hi), near column c.

    A run of the stem's width centred near c is the stem. A wider run that holds c is the stem
    touching something green (a leaf or cane behind or in front): one of its edges where the
    stem's edge should be places the stem. Returns (centre, whole run, run width) or None.
    """
    half = 0.5 * width
    tol = p.step_px
    for a, b in zip(lo, hi, strict=True):
        w = b - a
        if b < c - half - tol or a > c + half + tol:
            continue
        centre = 0.5 * (a + b)
        if abs(w - width) <= 2.0 and abs(centre - c) <= tol:
            return float(centre), True, float(w)
        if w > width + 2.0:
            left, right = abs(a - (c - half)) <= 1.0, abs(b - (c + half)) <= 1.0
            if left and not right:
                return float(a + half), False, w
            if right and not left:
                return float(b - half), False, w
    return None


def _plane(rig: Rig, cam: int, line: StemLine) -> FloatArray:
    """The plane (4,) through camera `cam`'s centre and its image line, world frame."""
    c = rig[cam]
    xn = c.normalize(line.points())  # undistorted: the line is straight in normalised coords
    a = np.append(xn[0], 1.0)
    b = np.append(xn[1], 1.0)
    n_cam = np.cross(a, b)
    n = c.R.T @ n_cam
    n /= np.linalg.norm(n)
    return np.append(n, -float(n @ c.centre))


def stem_axis(
    rig: Rig,
    lines: Sequence[tuple[int, StemLine]],
    head_centre: npt.ArrayLike,
    params: StemParams | None = None,
) -> StemAxis | None:
    """The stem's 3D axis from its lines in two or more cameras; None when ill-conditioned.

    The pair of views whose planes cross at the widest angle is used.
    """
    p = params or StemParams()
    centre = np.asarray(head_centre, dtype=float)
    best: tuple[float, int, int, FloatArray, FloatArray] | None = None
    planes = {cam: _plane(rig, cam, ln) for cam, ln in lines}
    cams = list(planes)
    for i, ci in enumerate(cams):
        for cj in cams[i + 1 :]:
            d = np.cross(planes[ci][:3], planes[cj][:3])
            s = float(np.linalg.norm(d))
            angle = float(np.degrees(np.arcsin(min(1.0, s))))
            if angle < p.min_angle_deg or (best is not None and angle <= best[0]):
                continue
            d /= s
            # The axis point nearest the head: minimise |x - centre| on both planes.
            A = np.vstack([planes[ci][:3], planes[cj][:3], d])
            rhs = np.array([-planes[ci][3], -planes[cj][3], float(d @ centre)])
            best = (angle, ci, cj, np.linalg.solve(A, rhs), d)
    if best is None:
        return None
    _, ci, cj, point, d = best
    if d[2] < 0:
        d = -d
    offset = float(np.linalg.norm(point - centre))
    tilt = float(np.degrees(np.arccos(np.clip(d[2], -1.0, 1.0))))
    if offset > p.max_offset_m or tilt > p.max_axis_tilt_deg:
        return None
    return StemAxis(point=point, direction=d, offset_m=offset, cameras=(ci, cj))
