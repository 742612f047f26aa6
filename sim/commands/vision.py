"""`harvest localize`, `harvest segment`, `harvest calibrate`.

localize and segment run the vision package on any images (rendered or real); calibrate renders
a checkerboard for a scenario's rig in MuJoCo and runs Zhang calibration on the views.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from sim.commands.scene import add_scenario_arguments, scenario_from_args

# vision.pipeline.METHODS, spelled out: the parser is built without importing OpenCV
METHODS = ("epipolar", "ncc", "multi", "fused")

CROPS = ("rose", "litchi")


def register(subparsers: Any) -> None:
    """Register the vision subcommands."""
    p = subparsers.add_parser(
        "localize",
        help="localise blooms / fruit in 3D from one image per rig camera",
        description="Segment, match and triangulate; write the localisation answer (JSON).",
    )
    p.add_argument("--rig", type=Path, required=True, help="rig.json")
    p.add_argument("--images", type=Path, nargs="+", required=True, help="one image per camera")
    p.add_argument("--crop", choices=CROPS, required=True)
    p.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help="matching method (default per crop and camera count; fused needs 3+ cameras)",
    )
    p.add_argument(
        "--unit-radius-mm",
        type=float,
        default=None,
        help="radius of a bloom / fruit of the variety in the images [mm] (default: the crop's,"
        " rose 31, litchi 16); the size checks scale with it",
    )
    p.add_argument("--json", type=Path, required=True, help="output JSON")
    p.add_argument("--overlay", type=Path, default=None, help="write annotated images here")
    p.set_defaults(run=run_localize)

    s = subparsers.add_parser(
        "segment",
        help="segment blooms / fruit in any photos",
        description="Run the crop's segmentation alone and write regions (JSON).",
    )
    s.add_argument("--crop", choices=CROPS, required=True)
    s.add_argument(
        "--method", choices=CROPS, default=None, help="segmentation method (default: the crop's)"
    )
    s.add_argument("--json", type=Path, required=True, help="output JSON")
    s.add_argument("--overlay", type=Path, default=None, help="write annotated images here")
    s.add_argument("images", type=Path, nargs="+", metavar="IMAGE")
    s.set_defaults(run=run_segment)

    c = subparsers.add_parser(
        "calibrate",
        help="render a checkerboard for a scenario's rig and calibrate it",
        description="Render a checkerboard in many poses with the scenario's rig cameras, run "
        "Zhang calibration (cv2.calibrateCamera, stereoCalibrate), write rig.json and report "
        "reprojection RMS and the difference to the true rig.",
    )
    add_scenario_arguments(c)
    c.add_argument("--poses", type=int, default=24, help="board poses to render (>= 15)")
    c.add_argument("--out", type=Path, required=True, help="rig.json to write")
    c.set_defaults(run=run_calibrate)


def _read_image(path: Path) -> Any:
    import cv2

    from vision.errors import VisionError

    if not path.is_file():
        raise VisionError(f"no such image file: {str(path)!r}")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise VisionError(f"cannot read image {str(path)!r} (not an image OpenCV can decode)")
    return img


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    from vision.errors import VisionError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
    except OSError as exc:
        raise VisionError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


def _overlay_dir(path: Path) -> Path:
    from vision.errors import VisionError

    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise VisionError(f"cannot create overlay directory {str(path)!r}: {exc}") from None
    return path


def run_localize(args: argparse.Namespace) -> int:
    """Localise and write the answer (and overlays)."""
    import cv2

    from vision.camera import Rig
    from vision.errors import VisionError
    from vision.overlay import draw_localization
    from vision.pipeline import PipelineParams, answer, run_pipeline

    radius = None if args.unit_radius_mm is None else args.unit_radius_mm / 1000.0
    if radius is not None and not (radius > 0 and math.isfinite(radius)):
        raise VisionError(f"--unit-radius-mm must be a positive length, got {args.unit_radius_mm}")
    rig = Rig.load(args.rig)
    images = [_read_image(p) for p in args.images]
    params = PipelineParams(unit_radius_m=radius)
    loc = run_pipeline(images, rig, args.crop, args.method, params)  # checks count and sizes
    _write_json(args.json, answer(loc))
    if args.overlay is not None:
        out = _overlay_dir(args.overlay)
        obs = [list(zip(t.cameras, t.pixels, strict=True)) for t in loc.targets]
        drawn = draw_localization(images, list(rig.cameras), list(loc.segmentations), obs)
        for p, img in zip(args.images, drawn, strict=True):
            cv2.imwrite(str(out / f"{p.stem}_overlay.png"), img)
    print(
        f"{len(loc.targets)} target(s) ({loc.method}), "
        f"{loc.timing_ms['total']:.1f} ms; wrote {args.json}"
    )
    return 0


def run_segment(args: argparse.Namespace) -> int:
    """Segment every image and write the regions (and overlays)."""
    import cv2

    from vision.overlay import draw_segmentation
    from vision.segment import segment

    method = args.method or args.crop
    docs = []
    out = _overlay_dir(args.overlay) if args.overlay is not None else None
    for p in args.images:
        img = _read_image(p)
        seg = segment(img, method)
        docs.append({"path": str(p), "regions": [r.to_dict() for r in seg.regions]})
        if out is not None:
            cv2.imwrite(str(out / f"{p.stem}_overlay.png"), draw_segmentation(img, seg))
    _write_json(args.json, {"images": docs})
    n = sum(len(d["regions"]) for d in docs)
    print(f"{n} region(s) in {len(docs)} image(s); wrote {args.json}")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    """Render the board, calibrate, compare with the true rig, write rig.json."""
    from sim.calibration_scene import render_board_views
    from sim.errors import ScenarioError
    from vision.calibration import calibrate_rig, compare_rigs

    scenario = scenario_from_args(args)
    if args.poses < 15:
        raise ScenarioError(f"--poses must be >= 15, got {args.poses}")
    views = render_board_views(scenario, args.seed, args.poses)
    # The mast pose of camera 0 is taken as known; intrinsics and relative poses are calibrated.
    res = calibrate_rig(views.views, views.board, views.rig.names, anchor=views.rig[0])
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        res.rig.save(args.out)
    except OSError as exc:
        raise ScenarioError(f"cannot write {str(args.out)!r}: {exc.strerror or exc}") from None
    print(f"{scenario.name}: {args.poses} board poses, {len(res.rig)} camera(s)")
    for k, d in enumerate(compare_rigs(res.rig, views.rig)):
        stereo = f", stereo RMS {res.stereo_rms_px[k - 1]:.3f} px" if k else ""
        print(
            f"  {d.name}: {res.views_used[k]} views, RMS {res.rms_px[k]:.3f} px{stereo}; "
            f"focal diff {d.focal_px:.2f} px ({d.focal_rel:.3%}), principal point "
            f"{d.principal_px:.2f} px, baseline diff {d.baseline_mm:+.3f} mm, position "
            f"{d.position_mm:.3f} mm, rotation {d.rotation_deg:.4f} deg"
        )
    print(f"  wrote {args.out}")
    return 0
