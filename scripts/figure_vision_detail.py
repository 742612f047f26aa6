"""Figure: the rig's views around one bloom, with the regions, the true centres and the targets.

    python scripts/figure_vision_detail.py DIR BLOOM_ID [--half 55] [--zoom 4] [--down 20] \
        [--out docs/img/vision_merged_split.png]

DIR is a scene written by `harvest scene` (rig.json, one PNG per camera, truth.json). Cyan:
the segmented regions' outlines (yellow: their centroids); green circles: the true bloom
centres (truth.json, for the reader only); white crosses: the targets of `run_pipeline` with
the crop's default method and parameters, projected into each view. The 3D distance of each
bloom near the crop to its nearest target is printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_vision import load_scene

from vision.camera import Camera
from vision.overlay import draw_segmentation
from vision.pipeline import run_pipeline


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("bloom")
    ap.add_argument("--half", type=int, default=55, help="half the crop's side [px]")
    ap.add_argument("--zoom", type=int, default=4)
    ap.add_argument("--down", type=int, default=20, help="crop centre below the bloom [px]")
    ap.add_argument("--out", type=Path, default=Path("docs/img/vision_merged_split.png"))
    a = ap.parse_args(argv)
    rig, images, truth, crop = load_scene(a.dir)
    ids = [b["id"] for b in truth]
    if a.bloom not in ids:
        print(f"no bloom {a.bloom!r} in {a.dir / 'truth.json'} (has {', '.join(ids)})")
        return 2
    loc = run_pipeline(images, rig, crop)
    targets = np.array([t.position for t in loc.targets]).reshape(-1, 3)
    centres = np.array([b["position"] for b in truth])
    centre = centres[ids.index(a.bloom)]
    c, z = a.half, a.zoom
    tiles = []
    for cam, img, seg in zip(rig.cameras, images, loc.segmentations, strict=True):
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
    for b, p in zip(ids, centres, strict=True):
        if np.linalg.norm(p - centre) < 0.15 and len(targets):
            print(f"{b}: nearest target {np.linalg.norm(targets - p, axis=1).min() * 1e3:.1f} mm")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.out), np.hstack(tiles))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
