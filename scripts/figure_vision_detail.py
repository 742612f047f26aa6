"""Figure: the rig's views around one bloom, with the regions, the true centres and the targets.

    python scripts/figure_vision_detail.py DIR BLOOM_ID [--half 55] [--zoom 4] [--down 20] \
        [--param FIELD=VALUE ...] [--compare FIELD=VALUE ...] \
        [--out docs/img/vision_merged_split.png]

DIR is a scene written by `harvest scene` (rig.json, one PNG per camera, truth.json). Cyan:
the segmented regions' outlines (yellow: their centroids); green circles: the true bloom
centres (truth.json, for the reader only); white crosses: the targets of `run_pipeline` with
the crop's default method and parameters, projected into each view. The 3D distance of each
bloom near the crop to its nearest target is printed. `--param` sets PipelineParams fields
(as `bench_vision.py scenes --param`, e.g. ends.bridge_min_frac=0); with `--compare`, a row
localised with those fields changed stands above the row of the `--param` settings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_vision import _params, load_scene

from vision.camera import Camera
from vision.overlay import draw_segmentation
from vision.pipeline import PipelineParams, run_pipeline


def _row(
    a: argparse.Namespace,
    cameras: tuple[Camera, ...],
    images: list[np.ndarray],
    segs: tuple[object, ...],
    centres: np.ndarray,
    centre: np.ndarray,
    targets: np.ndarray,
) -> np.ndarray:
    """The rig's views around `centre`, side by side, with the regions, centres and targets."""
    c, z = a.half, a.zoom
    tiles = []
    for cam, img, seg in zip(cameras, images, segs, strict=True):
        vis = draw_segmentation(img, seg)  # outlines and centroids, as `--overlay` draws them
        u, v = cam.project(centre[None])[0]
        x, y = int(u), int(v) + a.down
        vis = cv2.copyMakeBorder(vis, c, c, c, c, cv2.BORDER_CONSTANT)  # crops near the border
        tile = cv2.resize(vis[y : y + 2 * c, x : x + 2 * c], None, fx=z, fy=z,
                          interpolation=cv2.INTER_NEAREST)  # fmt: skip

        def px(p: np.ndarray, x: int = x, y: int = y, cam: Camera = cam) -> tuple[int, int]:
            q = cam.project(p[None])[0]
            return int((q[0] - x + c) * z), int((q[1] - y + c) * z)

        for p in centres:
            cv2.circle(tile, px(p), 7, (0, 220, 0), 2)
        for p in targets:
            cv2.drawMarker(tile, px(p), (255, 255, 255), cv2.MARKER_CROSS, 22, 3)
        cv2.putText(tile, cam.name, (8, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        tiles.append(tile)
    return np.hstack(tiles)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("bloom")
    ap.add_argument("--half", type=int, default=55, help="half the crop's side [px]")
    ap.add_argument("--zoom", type=int, default=4)
    ap.add_argument("--down", type=int, default=20, help="crop centre below the bloom [px]")
    ap.add_argument("--out", type=Path, default=Path("docs/img/vision_merged_split.png"))
    ap.add_argument("--param", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--compare", action="append", default=[], metavar="FIELD=VALUE")
    a = ap.parse_args(argv)
    rig, images, truth, crop = load_scene(a.dir)
    ids = [b["id"] for b in truth]
    if a.bloom not in ids:
        print(f"no bloom {a.bloom!r} in {a.dir / 'truth.json'} (has {', '.join(ids)})")
        return 2
    centres = np.array([b["position"] for b in truth])
    centre = centres[ids.index(a.bloom)]
    base = _params(a.param)
    runs = [("", base)]  # (label, PipelineParams fields), one row each
    if a.compare:
        runs.insert(0, (" ".join(a.compare), {**base, **_params(a.compare)}))
    rows = []
    for label, fields in runs:
        params = PipelineParams(**fields)  # type: ignore[arg-type]
        loc = run_pipeline(images, rig, crop, params=params)
        targets = np.array([t.position for t in loc.targets]).reshape(-1, 3)
        rows.append(_row(a, rig.cameras, images, loc.segmentations, centres, centre, targets))
        if label:
            cv2.putText(rows[-1], label, (8, 60), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                        (255, 255, 255), 2)  # fmt: skip
        for b, p in zip(ids, centres, strict=True):
            if np.linalg.norm(p - centre) < 0.15 and len(targets):
                d = np.linalg.norm(targets - p, axis=1).min() * 1e3
                print(f"{label or 'settings'} {b}: nearest target {d:.1f} mm")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.out), np.vstack(rows))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
