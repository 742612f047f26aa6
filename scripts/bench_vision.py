"""Measure the vision pipeline on rendered scenes and on the real photos.

Scenes: directories written by `harvest scene [SCENARIO] --seed N --out DIR` (rig.json, one PNG per
rig camera, truth.json). For every scene and matching method: recall of the units that at least
two cameras see at least half of, precision (a target counts when it lies within 25 mm of a unit
centre: a rose bloom, or a single litchi fruit), mean / max 3D error of the true positives [mm],
false targets, the median localize time, and the depth error along camera 0's axis (mean of
its absolute value, and its signed mean: the bias, + = targets too deep).

Usage:
    python scripts/bench_vision.py scenes DIR [DIR ...] [--methods epipolar,ncc,multi]
        [--param FIELD=VALUE ...] [--turn]
    python scripts/bench_vision.py realdata [--root tests/fixtures/tomato_plant_factory]
    python scripts/bench_vision.py timing DIR [DIR ...] [--repeat 30] [--methods epipolar]
    python scripts/bench_vision.py fruit2d DIR [DIR ...]
    python scripts/bench_vision.py stems DIR [DIR ...]
    python scripts/bench_vision.py cameras DIR [DIR ...] --subsets 0,1:0,1,3:... [--plot PNG]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from sim.vision_score import MATCH_RADIUS_M, score, units
from vision.camera import Rig
from vision.errors import VisionError
from vision.pipeline import PipelineParams, resolve_method, run_pipeline
from vision.segment import SEGMENTERS, rose_mask


def load_scene(d: Path) -> tuple[Rig, list[np.ndarray], list[dict], str]:
    """Rig, images (rig order), truth records and crop of a scene directory."""
    rig = Rig.load(d / "rig.json")
    images = []
    for c in rig.cameras:
        img = cv2.imread(str(d / f"{c.name}.png"), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"cannot read {d / (c.name + '.png')}")
        images.append(img)
    truth = json.loads((d / "truth.json").read_text())["blooms"]
    return rig, images, truth, _crop(truth)


def turned(rig: Rig, images: list[np.ndarray]) -> tuple[Rig, list[np.ndarray]]:
    """The same views from the cameras turned a quarter clockwise about their optical axes
    (`Camera.turned`): a rig on its side."""
    try:
        out = rig.turned()
    except VisionError as exc:
        raise SystemExit(f"--turn: {exc}") from None
    return out, [cv2.rotate(im, cv2.ROTATE_90_CLOCKWISE) for im in images]


def _crop(truth: list[dict]) -> str:
    """A scene's crop from its truth records (litchi units hold fruit)."""
    return "litchi" if any(b.get("fruit_positions") for b in truth) else "rose"


def bench_scenes(
    dirs: list[Path],
    methods: list[str],
    align: bool = True,
    params: PipelineParams | None = None,
    cameras: list[int] | None = None,
    level: str = "unit",
    turn: bool = False,
) -> dict[str, dict[str, float]]:
    """Aggregate figures per (scene group, method); `cameras` keeps a subset of the rig.

    `level="fruit"` scores litchi scenes per fruit instead of per cluster (see `units`);
    `turn` localises in the views of the rig turned on its side (`turned`).
    """
    rows: dict[str, dict[str, float]] = {}
    for d in dirs:
        rig, images, truth, crop = load_scene(d)
        if turn:
            rig, images = turned(rig, images)
        if cameras is not None:
            rig = rig.subset(cameras)
            images = [images[c] for c in cameras]
            # 'seen' is judged on the kept cameras only
            for b in truth:
                b["visible"] = [b["visible"][c] for c in cameras]
        pos, seen = units(truth, crop, level)
        group = d.parent.name
        for m in methods:
            pp = params or PipelineParams()
            loc = run_pipeline(images, rig, crop, m, dataclasses.replace(pp, align=align))
            tp = np.array([t.position for t in loc.targets]).reshape(-1, 3)
            s = score(tp, pos, seen)
            key = f"{group} [{len(rig)} cams] {m}{'' if align else ' (no align)'}"
            if turn:
                key += " turned"
            if level == "fruit" and crop == "litchi":
                key += " per fruit"
            # depth error along camera 0's axis of each found unit's nearest target [mm] (+: deep)
            for p in pos:
                if len(tp) == 0:
                    break
                k = int(np.argmin(np.linalg.norm(tp - p[0], axis=1)))
                if np.linalg.norm(tp[k] - p[0]) <= MATCH_RADIUS_M:
                    dz = float(rig[0].depth(tp[k : k + 1])[0] - rig[0].depth(p[:1])[0])
                    rows.setdefault(key, {"scenes": 0})
                    rows[key]["dz_sum_mm"] = rows[key].get("dz_sum_mm", 0.0) + abs(dz) * 1e3
                    rows[key]["dz_signed_mm"] = rows[key].get("dz_signed_mm", 0.0) + dz * 1e3
                    rows[key]["dz_n"] = rows[key].get("dz_n", 0.0) + 1
                    rows[key]["z_sum_m"] = rows[key].get("z_sum_m", 0.0) + float(
                        rig[0].depth(p[:1])[0]
                    )
            agg = rows.setdefault(key, {"scenes": 0})
            agg["scenes"] += 1
            for k, v in s.items():
                if k == "err_max_mm":
                    agg[k] = max(agg.get(k, 0.0), v)
                else:
                    agg[k] = agg.get(k, 0.0) + v
            agg["ms_sum"] = agg.get("ms_sum", 0.0) + loc.timing_ms["total"]
    return rows


def print_scene_rows(rows: dict[str, dict[str, float]]) -> None:
    """One line per (group, method)."""
    print(
        f"{'group / method':40s} scenes  recall          precision  mean_err_mm"
        "  (seen)  max_err_mm  false  dup  ms   depth_err_mm  depth_bias_mm  at_z_m"
    )
    for key, a in rows.items():
        rec = a["found_seen"] / max(1, a["seen"])
        prec = a["true"] / max(1, a["targets"])
        err = a["err_sum_mm"] / max(1, a["n_err"])
        print(
            f"{key:40s} {int(a['scenes']):5d}  {rec:6.1%} ({int(a['found_seen'])}/{int(a['seen'])})"
            f"  {prec:6.1%}  {err:8.2f}  {a['err_seen_sum_mm'] / max(1, a['n_seen_err']):6.2f}"
            f"  {a['err_max_mm']:9.2f}  {int(a['false']):5d}"
            f"  {int(a['duplicates']):3d}  {a['ms_sum'] / a['scenes']:5.1f}"
            f"  {a.get('dz_sum_mm', 0.0) / max(1, a.get('dz_n', 0.0)):8.2f}"
            f"  {a.get('dz_signed_mm', 0.0) / max(1, a.get('dz_n', 0.0)):+12.2f}"
            f"  {a.get('z_sum_m', 0.0) / max(1, a.get('dz_n', 0.0)):6.2f}"
        )


def _red_boxes_in_pieces(cents: list[tuple[float, float]], objects: list[dict]) -> int:
    """Red boxes that own two or more regions, each region owned by the box (of those that
    hold its centroid) whose centre is nearest: boxes overlap in a truss."""
    boxes = np.array([o["bbox"] for o in objects], float).reshape(-1, 4)
    mid = (boxes[:, :2] + boxes[:, 2:]) / 2
    owners = []
    for c in cents:
        holds = (boxes[:, :2] <= c).all(axis=1) & (c <= boxes[:, 2:]).all(axis=1)
        if holds.any():
            d = np.where(holds, np.linalg.norm(mid - c, axis=1), np.inf)
            owners.append(int(d.argmin()))
    counts = np.bincount(owners, minlength=len(objects))
    return sum(int(counts[i] > 1) for i, o in enumerate(objects) if o["class"] == "red")


def bench_realdata(root: Path) -> None:
    """Red-fruit segmentation recall / precision on the annotated photos (and a plain HSV)."""
    ann = json.loads((root / "annotations.json").read_text())["images"]

    def hsv_plain(img: np.ndarray) -> list[tuple[float, float]]:
        from vision.segment import RoseParams, regions_from_mask

        p = RoseParams(hue_lo_deg=340.0, hue_hi_deg=20.0, sat_min=0.4, int_min=0.2, open_px=5)
        mask = rose_mask(img, p)
        return [tuple(r.centroid) for r in regions_from_mask(mask, p.split)]

    for name, fn in (
        ("litchi", lambda im: [tuple(r.centroid) for r in SEGMENTERS["litchi"](im).regions]),
        ("rose", lambda im: [tuple(r.centroid) for r in SEGMENTERS["rose"](im).regions]),
        ("plain-hsv", hsv_plain),
    ):
        boxes_hit = boxes = regions_in = regions = split = 0
        t_ms = []
        for rec in ann:
            f = root / rec["file"]
            img = cv2.imread(str(f if f.exists() else root / "images" / rec["file"]))
            t0 = time.perf_counter()
            cents = fn(img)
            t_ms.append((time.perf_counter() - t0) * 1e3)
            red = [o["bbox"] for o in rec["objects"] if o["class"] == "red"]
            allb = [o["bbox"] for o in rec["objects"]]

            def inside(c: tuple[float, float], b: list[float]) -> bool:
                return b[0] <= c[0] <= b[2] and b[1] <= c[1] <= b[3]

            boxes += len(red)
            boxes_hit += sum(any(inside(c, b) for c in cents) for b in red)
            # a fruit cut into pieces scores as found and its pieces as inside: count it apart
            split += _red_boxes_in_pieces(cents, rec["objects"])
            regions += len(cents)
            regions_in += sum(any(inside(c, b) for b in allb) for c in cents)
        print(
            f"{name:10s} red boxes found {boxes_hit / max(1, boxes):6.1%} ({boxes_hit}/{boxes}),"
            f" regions inside a box {regions_in / max(1, regions):6.1%} ({regions_in}/{regions}),"
            f" red boxes in pieces {split / max(1, boxes_hit):6.1%} of found ({split}),"
            f" median {statistics.median(t_ms):.0f} ms/photo (1344x1008)"
        )


# litchi_default draws single-fruit radii from 14..18 mm; truth.json has no per-fruit radius
FRUIT_RADIUS_M = 0.016


def bench_fruit2d(dirs: list[Path]) -> None:
    """Per-fruit recognition in the images (litchi): segmentation only, no matching.

    In every camera, each fruit of a cluster that camera sees at least half of (truth.json
    "visible") and whose centre projects into the image is recognised when a region centroid
    lies within 0.6 fruit radii of its projected centre, one region per fruit (nearest first).
    Fruit hidden behind others of a seen cluster count as missed, so 100 % is out of reach.
    """
    from vision.segment import segment_litchi_views

    fruit = hit = regions = 0
    for d in dirs:
        rig, images, truth, crop = load_scene(d)
        if crop != "litchi":
            raise SystemExit(f"{d}: fruit2d needs a litchi scene")
        segs = segment_litchi_views(images)
        for ci, (cam, seg) in enumerate(zip(rig.cameras, segs, strict=True)):
            cents = seg.centroids
            regions += len(cents)
            free = np.ones(len(cents), bool)  # regions not yet given to a fruit
            for b in truth:
                if b["visible"][ci] < 0.5:
                    continue
                pts = np.array(b["fruit_positions"], float)
                for uv, z in zip(cam.project(pts), cam.depth(pts), strict=True):
                    if not cam.in_image(uv[None], margin=5)[0]:
                        continue
                    fruit += 1
                    r_px = cam.K[0, 0] * FRUIT_RADIUS_M / z
                    if len(cents) == 0:
                        continue
                    dd = np.linalg.norm(cents - uv, axis=1)
                    for k in np.argsort(dd):
                        if dd[k] > 0.6 * r_px:
                            break
                        if free[k]:
                            free[k] = False
                            hit += 1
                            break
    print(
        f"fruit recognised {hit / max(1, fruit):6.1%} ({hit}/{fruit}) over {len(dirs)} scenes,"
        f" {regions} regions"
    )


def bench_stems(dirs: list[Path]) -> None:
    """Rose cut points from the stem the images show (`vision.stem`) against the prior's
    (straight below the head, 1 cm deeper): the error to the true aim (ROSE_AIM_ABOVE_CUT_M
    above the true cut point, along the stem) of every target within 25 mm of a bloom, with the
    episode's vision parameters."""
    from sim.scenario import default_scenario
    from sim.strategy import HARVEST_VISION
    from sim.targets import ROSE_AIM_ABOVE_CUT_M, harvest_targets

    plant = default_scenario("rose").plant
    prior_err, stem_err, on_stem = [], [], []
    for d in dirs:
        rig, images, truth, crop = load_scene(d)
        if crop != "rose":
            raise SystemExit(f"{d}: stems needs a rose scene")
        loc = run_pipeline(images, rig, crop, params=HARVEST_VISION[crop])
        views = (loc.segmentations, rig)
        origin = (0.0, 0.0, 0.0)  # the arm stands at the world origin (sim.scene)
        prior = harvest_targets(loc.targets, crop, plant, origin)
        seen = harvest_targets(loc.targets, crop, plant, origin, views=views, images=images)
        for a, b in zip(prior, seen, strict=True):
            p = np.array(a.position)
            bloom = min(truth, key=lambda t: float(np.linalg.norm(np.array(t["position"]) - p)))
            if np.linalg.norm(np.array(bloom["position"]) - p) > MATCH_RADIUS_M:
                continue
            cut = np.array(bloom["cut_point"])
            up = np.array(bloom["position"]) - cut
            cut = cut + ROSE_AIM_ABOVE_CUT_M * up / np.linalg.norm(up)  # where both aim
            prior_err.append(float(np.linalg.norm(np.array(a.cut) - cut)) * 1e3)
            stem_err.append(float(np.linalg.norm(np.array(b.cut) - cut)) * 1e3)
            on_stem.append(b.stem)
    pe, se, m = np.array(prior_err), np.array(stem_err), np.array(on_stem, bool)
    if not len(pe):
        raise SystemExit("no targets near a bloom")
    print(
        f"targets {len(pe)}, cut on the seen stem {m.sum()} ({m.mean():.1%});"
        f" cut-point error, prior: mean {pe.mean():.1f} mm, with stems: mean {se.mean():.1f} mm"
    )
    if m.any():
        print(
            f"  where the stem was seen: prior {pe[m].mean():.1f} mm (median"
            f" {np.median(pe[m]):.1f}), stem {se[m].mean():.1f} mm (median {np.median(se[m]):.1f},"
            f" max {se[m].max():.1f})"
        )


def one_thread_blas(argv: list[str] | None) -> None:
    """Re-run this script with OpenBLAS / OpenMP / MKL limited to one thread (read when numpy
    loads, so the process restarts once); nothing when already so or when called with argv."""
    if argv is None and os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        os.environ.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        os.execv(sys.executable, [sys.executable, *sys.argv])


def bench_timing(
    dirs: list[Path], repeat: int, methods: tuple[str, ...] = ("epipolar", "ncc", "multi")
) -> None:
    """Median localize time per method on each scene, one thread (OpenCV; numpy's BLAS through
    `one_thread_blas` when run as a script); with several scenes, also the median over them of
    each scene's median total."""
    cv2.setNumThreads(1)
    totals: dict[tuple[str, str], list[float]] = {}
    for d in dirs:
        rig, images, _, crop = load_scene(d)
        for m in methods:
            ts: dict[str, list[float]] = {}
            for _ in range(repeat):
                loc = run_pipeline(images, rig, crop, m)
                for k, v in loc.timing_ms.items():
                    ts.setdefault(k, []).append(v)
            med = {k: statistics.median(v) for k, v in ts.items()}
            best = {k: min(v) for k, v in ts.items()}  # less sensitive to the machine's load
            totals.setdefault((crop, m), []).append(med["total"])
            print(
                f"{d} {crop} {m:9s} "
                + "  ".join(f"{k} {v:.2f} ms" for k, v in med.items())
                + "  | best: "
                + "  ".join(f"{k} {v:.2f}" for k, v in best.items())
            )
    if len(dirs) > 1:
        for (crop, m), v in totals.items():
            print(
                f"{crop} {m}: median {statistics.median(v):.1f} ms over {len(v)} scenes"
                f" (scene medians {min(v):.1f}-{max(v):.1f})"
            )


def bench_cameras(dirs: list[Path], subsets: list[list[int]], plot: Path | None) -> None:
    """Nested camera subsets of the same scenes, each with its default method (a pair: the
    stereo pipeline, 3+: fused): blooms found, precision and seen error per subset; with
    `plot`, a PNG of the three against the number of cameras."""
    crop = _crop(json.loads((dirs[0] / "truth.json").read_text())["blooms"])
    rows = []
    for cams in subsets:
        method = resolve_method(crop, None, len(cams))
        (a,) = bench_scenes(dirs, [method], cameras=cams).values()
        rows.append((cams, method, a))
        print(
            f"cameras {','.join(map(str, cams)):12s} {method:9s} found {int(a['found_seen'])}"
            f" / {int(a['seen'])} seen, precision {a['true'] / max(1, a['targets']):.1%}"
            f" ({int(a['false'])} false), seen error"
            f" {a['err_seen_sum_mm'] / max(1, a['n_seen_err']):.2f} mm"
        )
    if plot is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [len(c) for c, _, _ in rows]
    found = [a["found_seen"] for *_, a in rows]
    seen = [a["seen"] for *_, a in rows]
    prec = [100 * a["true"] / max(1, a["targets"]) for *_, a in rows]
    err = [a["err_seen_sum_mm"] / max(1, a["n_seen_err"]) for *_, a in rows]
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.4))
    ax[0].bar(n, seen, color="0.85", label="seen by 2+ of the cameras")
    ax[0].bar(n, found, color="tab:green", width=0.5, label="found")
    ax[0].set_ylabel("blooms")
    ax[0].set_ylim(0, 1.3 * max(seen))  # room for the legend above the bars
    ax[0].legend(loc="upper left", fontsize=8)
    ax[1].plot(n, prec, "o-", color="tab:blue")
    ax[1].axhline(98, color="0.5", ls="--", lw=1)
    ax[1].set_ylabel("precision [%] (target 98)")
    ax[2].plot(n, err, "o-", color="tab:red")
    ax[2].axhline(3, color="0.5", ls="--", lw=1)
    ax[2].set_ylabel("mean error of seen blooms [mm] (target 3)")
    for a_ in ax:
        a_.set_xlabel("cameras")
        a_.set_xticks(n)
    fig.suptitle(f"{dirs[0].parent.name}, {len(dirs)} scenes: nested camera subsets", fontsize=10)
    fig.tight_layout()
    plot.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(plot, dpi=110)
    print(f"wrote {plot}")


def _value(item: str, text: str) -> object:
    """A number, true / false or none from its text; a bad one exits with status 2."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "none":
        return None
    try:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    except ValueError:
        print(f"bench_vision: --param {item!r}: not a number", file=sys.stderr)
        sys.exit(2)


def _params(items: list[str]) -> dict[str, object]:
    """PipelineParams fields from FIELD=VALUE strings, and fields of its nested parameter sets
    as SET.FIELD=VALUE (ends.bridge_min_frac=0, bloom_fit.FIELD=...); a bad one exits with
    status 2."""
    fields = {f.name: f for f in dataclasses.fields(PipelineParams)}
    default = PipelineParams()
    out: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {}
    for item in items:
        key, _, text = item.partition("=")
        head, _, sub = key.partition(".")
        inner = getattr(default, head, None) if head in fields else None
        subs = (
            {f.name for f in dataclasses.fields(inner)}
            if dataclasses.is_dataclass(inner)
            else set()
        )
        ok = bool(text) and head in fields and (not sub or sub in subs)
        if not ok:
            msg = f"--param {item!r}: not FIELD=VALUE (or SET.FIELD=VALUE) of PipelineParams"
            print(f"bench_vision: {msg}", file=sys.stderr)
            sys.exit(2)
        if sub:
            nested.setdefault(head, {})[sub] = _value(item, text)
        else:
            out[key] = _value(item, text)
    for head, sub_fields in nested.items():
        out[head] = dataclasses.replace(getattr(default, head), **sub_fields)
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("scenes")
    s.add_argument("dirs", nargs="+", type=Path)
    s.add_argument("--methods", default="epipolar,ncc,multi")
    s.add_argument("--no-align", action="store_true", help="centroids, no silhouette alignment")
    s.add_argument("--cameras", default=None, help="comma-separated subset of rig cameras")
    s.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a PipelineParams field (number, true/false or none), repeatable",
    )
    s.add_argument(
        "--turn", action="store_true", help="the views of the rig turned a quarter on its side"
    )
    s.add_argument(
        "--level",
        choices=("unit", "fruit"),
        default="unit",
        help="litchi: score clusters (unit) or single fruit",
    )
    r = sub.add_parser("realdata")
    r.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parents[1] / "tests/fixtures/tomato_plant_factory",
    )
    f2 = sub.add_parser("fruit2d")
    f2.add_argument("dirs", nargs="+", type=Path)
    st = sub.add_parser("stems")
    st.add_argument("dirs", nargs="+", type=Path)
    cm = sub.add_parser("cameras")
    cm.add_argument("dirs", nargs="+", type=Path)
    cm.add_argument(
        "--subsets", required=True, help="colon-separated camera subsets, e.g. 0,1:0,1,3"
    )
    cm.add_argument("--plot", type=Path, default=None, help="write the figure here")
    t = sub.add_parser("timing")
    t.add_argument("dirs", nargs="+", type=Path)
    t.add_argument("--repeat", type=int, default=30)
    t.add_argument("--methods", default="epipolar,ncc,multi")
    a = ap.parse_args(argv)
    if a.what == "scenes":
        cams = [int(c) for c in a.cameras.split(",")] if a.cameras else None
        fields = _params(a.param)
        pp = PipelineParams(**fields) if fields else None
        rows = bench_scenes(a.dirs, a.methods.split(","), not a.no_align, pp, cams, a.level, a.turn)
        print_scene_rows(rows)
    elif a.what == "realdata":
        bench_realdata(a.root)
    elif a.what == "fruit2d":
        bench_fruit2d(a.dirs)
    elif a.what == "stems":
        bench_stems(a.dirs)
    elif a.what == "cameras":
        subsets = [[int(c) for c in part.split(",")] for part in a.subsets.split(":")]
        bench_cameras(a.dirs, subsets, a.plot)
    else:
        one_thread_blas(argv)
        bench_timing(a.dirs, a.repeat, tuple(a.methods.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
