"""Measure the vision pipeline on rendered scenes and on the real photos.

Scenes: directories written by `harvest scene [SCENARIO] --seed N --out DIR` (rig.json, one PNG per
rig camera, truth.json). For every scene and matching method: recall of the units that at least
two cameras see at least half of, precision (a target counts when it lies within 25 mm of a unit
centre: a rose bloom, or a single litchi fruit), mean / max 3D error of the true positives [mm],
false targets, and the median localize time.

Usage:
    python scripts/bench_vision.py scenes DIR [DIR ...] [--methods epipolar,ncc,multi]
    python scripts/bench_vision.py realdata [--root ../shared/realdata/tomato_plant_factory]
    python scripts/bench_vision.py timing DIR [--repeat 30]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from vision.camera import Rig
from vision.pipeline import PipelineParams, run_pipeline
from vision.segment import SEGMENTERS, rose_mask

MATCH_RADIUS_M = 0.025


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
    crop = "litchi" if any(b.get("fruit_positions") for b in truth) else "rose"
    return rig, images, truth, crop


def units(truth: list[dict], crop: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit centres (N, 3) [m] and whether each is 'seen' (>= 2 cameras with >= 50 % visible).

    For litchi the units are single fruit; a fruit takes its cluster's visibility.
    """
    pos, seen = [], []
    for b in truth:
        s = sum(v >= 0.5 for v in b["visible"]) >= 2
        pts = b["fruit_positions"] if crop == "litchi" else [b["position"]]
        for p in pts:
            pos.append(p)
            seen.append(s)
    return np.array(pos, float).reshape(-1, 3), np.array(seen, bool)


def score(targets: np.ndarray, pos: np.ndarray, seen: np.ndarray) -> dict[str, float]:
    """Greedy one-to-one association within 25 mm; recall over seen units, precision overall."""
    n_t = len(targets)
    if n_t and len(pos):
        d = np.linalg.norm(targets[:, None] - pos[None], axis=2)
    else:
        d = np.zeros((n_t, len(pos)))
    pairs = sorted(((d[i, j], i, j) for i in range(n_t) for j in range(len(pos))), key=lambda q: q[0])
    used_t: set[int] = set()
    used_u: set[int] = set()
    errs = []
    errs_seen = []
    hit = np.zeros(len(pos), bool)
    for dist, i, j in pairs:
        if dist > MATCH_RADIUS_M:
            break
        if i in used_t or j in used_u:
            continue
        used_t.add(i)
        used_u.add(j)
        hit[j] = True
        errs.append(dist * 1e3)
        if seen[j]:
            errs_seen.append(dist * 1e3)
    # a target near any unit (even one already claimed, e.g. a duplicate) is not "false"
    near_any = (d.min(axis=1) <= MATCH_RADIUS_M) if len(pos) else np.zeros(n_t, bool)
    return {
        "seen": int(seen.sum()),
        "found_seen": int((hit & seen).sum()),
        "targets": n_t,
        "true": len(used_t),
        "false": int((~near_any).sum()),
        "duplicates": int(near_any.sum()) - len(used_t),
        "err_sum_mm": float(sum(errs)),
        "err_seen_sum_mm": float(sum(errs_seen)),
        "n_seen_err": len(errs_seen),
        "err_max_mm": float(max(errs, default=0.0)),
    }


def bench_scenes(
    dirs: list[Path], methods: list[str], align: bool = True
) -> dict[str, dict[str, float]]:
    """Aggregate figures per (scene group, method)."""
    rows: dict[str, dict[str, float]] = {}
    for d in dirs:
        rig, images, truth, crop = load_scene(d)
        pos, seen = units(truth, crop)
        group = d.parent.name
        for m in methods:
            loc = run_pipeline(images, rig, crop, m, PipelineParams(align=align))
            tp = np.array([t.position for t in loc.targets]).reshape(-1, 3)
            s = score(tp, pos, seen)
            key = f"{group} [{len(rig)} cams] {m}{'' if align else ' (no align)'}"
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
        "  (seen)  max_err_mm  false  dup  ms"
    )
    for key, a in rows.items():
        rec = a["found_seen"] / max(1, a["seen"])
        prec = a["true"] / max(1, a["targets"])
        err = a["err_sum_mm"] / max(1, a["true"])
        print(
            f"{key:40s} {int(a['scenes']):5d}  {rec:6.1%} ({int(a['found_seen'])}/{int(a['seen'])})"
            f"  {prec:6.1%}  {err:8.2f}  {a['err_seen_sum_mm'] / max(1, a['n_seen_err']):6.2f}"
            f"  {a['err_max_mm']:9.2f}  {int(a['false']):5d}"
            f"  {int(a['duplicates']):3d}  {a['ms_sum'] / a['scenes']:.1f}"
        )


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
        boxes_hit = boxes = regions_in = regions = 0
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
            regions += len(cents)
            regions_in += sum(any(inside(c, b) for b in allb) for c in cents)
        print(
            f"{name:10s} red boxes found {boxes_hit / max(1, boxes):6.1%} ({boxes_hit}/{boxes}),"
            f" regions inside a box {regions_in / max(1, regions):6.1%} ({regions_in}/{regions}),"
            f" median {statistics.median(t_ms):.0f} ms/photo (1344x1008)"
        )


def bench_timing(d: Path, repeat: int) -> None:
    """Median localize time per method on one scene, one thread."""
    cv2.setNumThreads(1)
    rig, images, _, crop = load_scene(d)
    for m in ("epipolar", "ncc", "multi"):
        ts: dict[str, list[float]] = {}
        for _ in range(repeat):
            loc = run_pipeline(images, rig, crop, m)
            for k, v in loc.timing_ms.items():
                ts.setdefault(k, []).append(v)
        med = {k: statistics.median(v) for k, v in ts.items()}
        print(f"{crop} {m:9s} " + "  ".join(f"{k} {v:.2f} ms" for k, v in med.items()))


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("scenes")
    s.add_argument("dirs", nargs="+", type=Path)
    s.add_argument("--methods", default="epipolar,ncc,multi")
    s.add_argument("--no-align", action="store_true", help="centroids, no silhouette alignment")
    r = sub.add_parser("realdata")
    r.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parents[2] / "shared/realdata/tomato_plant_factory",
    )
    t = sub.add_parser("timing")
    t.add_argument("dir", type=Path)
    t.add_argument("--repeat", type=int, default=30)
    a = ap.parse_args(argv)
    if a.what == "scenes":
        print_scene_rows(bench_scenes(a.dirs, a.methods.split(","), not a.no_align))
    elif a.what == "realdata":
        bench_realdata(a.root)
    else:
        bench_timing(a.dir, a.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
