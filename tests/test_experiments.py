"""`harvest experiment ... --quick`: structure of the outputs and the physical trends.

Each quick design runs in seconds (multicam: no rendering; stereo-error, litchi: a few
rendered scenes; baselines: three short episodes).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sim.cli import main
from sim.experiments import baselines, litchi, multicam, stereo_error
from sim.experiments.common import Options, tukey_groups, two_way_anova

QUICK = Options(quick=True, workers=1, progress=False)


def _cfg(rows: list[dict], n: int, s: float, d: float) -> dict:
    return next(r for r in rows if r["cameras"] == n and r["noise_px"] == s and r["d_px"] == d)


def test_multicam_quick_trends() -> None:
    out = multicam.run(QUICK)
    rows = list(out.doc["configs"])
    keys = {
        "cameras",
        "d_px",
        "noise_px",
        "trials",
        "false_positive_rate",
        "false_negative_rate",
        "mean_error_mm",
        "time_ms",
    }
    assert rows and all(keys <= set(r) for r in rows)
    assert len(rows) == 2 * 2 * 3
    for r in rows:
        assert 0.0 <= r["false_positive_rate"] <= 1.0
        assert 0.0 <= r["false_negative_rate"] <= 1.0
        assert r["trials"] >= 100
        if r["noise_px"] == 0.0:
            # no noise: every unique candidate is the fruit itself, and exact positions
            assert r["false_positive_rate"] == 0.0
            assert r["mean_error_mm"] < 1e-3
    for n in (2, 4):
        # with noise, a tolerance below the noise misses fruit and admits wrong ones
        tight, mid, wide = (_cfg(rows, n, 2.0, d) for d in (0.5, 2.0, 10.0))
        assert tight["false_negative_rate"] > mid["false_negative_rate"]
        assert tight["false_positive_rate"] > wide["false_positive_rate"]
        # without noise, a wide tolerance makes cameras ambiguous (#s_i > 1)
        assert (
            _cfg(rows, n, 0.0, 10.0)["false_negative_rate"]
            > _cfg(rows, n, 0.0, 0.5)["false_negative_rate"]
        )
        assert mid["mean_error_mm"] > 1.0
    # more cameras: fewer fruit missed
    for s, d in ((0.0, 10.0), (2.0, 2.0), (2.0, 10.0)):
        assert (
            _cfg(rows, 4, s, d)["false_negative_rate"] < _cfg(rows, 2, s, d)["false_negative_rate"]
        )


def test_batched_triangulation_matches_vision() -> None:
    from vision.triangulate import triangulate

    rig = multicam.ring_rig(4)
    rng = np.random.default_rng(0)
    X = multicam.BOX_LO + (multicam.BOX_HI - multicam.BOX_LO) * rng.random((5, 3))
    uv = np.stack([c.project(X) for c in rig.cameras], 1) + rng.normal(0, 1.0, (5, 4, 2))
    use = np.ones((5, 4), bool)
    use[0, 3] = False
    got = multicam.triangulate_batch(rig.cameras, uv, use)
    for k in range(5):
        cams = [rig[c] for c in range(4) if use[k, c]]
        ref = triangulate(cams, uv[k][use[k]]).position
        assert np.linalg.norm(got[k] - ref) < 1e-6


def test_anova_and_tukey_on_a_known_design() -> None:
    rng = np.random.default_rng(1)
    a, b, y = [], [], []
    for i in range(3):
        for j in range(4):
            for _ in range(5):
                a.append(i)
                b.append(j)
                y.append(2.0 * i + 1.0 * j + i * j + rng.normal(0, 0.5))
    t = two_way_anova(y, a, b, ("a", "b"))
    assert t["a"]["df"] == 2 and t["b"]["df"] == 3 and t["interaction"]["df"] == 6
    assert t["error"]["df"] == 60 - 12
    ss = t["a"]["ss"] + t["b"]["ss"] + t["interaction"]["ss"] + t["error"]["ss"]
    assert ss == pytest.approx(t["total"]["ss"])
    assert t["a"]["p"] < 1e-6 and t["interaction"]["p"] < 1e-3
    g = tukey_groups(y, a)
    assert [x["letters"] for x in g["groups"]] == ["a", "b", "c"]


def test_stereo_error_quick_trends(tmp_path: Path) -> None:
    out = stereo_error.run(QUICK)
    cells = {(c["baseline_mm"], c["distance_mm"]): c for c in out.doc["cells"]}
    keys = {
        "baseline_mm",
        "distance_mm",
        "n",
        "mean_depth_error_mm",
        "mean_x_error_mm",
        "var_x_error_mm2",
        "mean_y_error_mm",
        "var_y_error_mm2",
        "unmatched_pct",
    }
    assert set(cells) == {(50.0, 500.0), (50.0, 1250.0), (200.0, 500.0), (200.0, 1250.0)}
    assert all(keys <= set(c) for c in cells.values())
    assert all(c["n"] >= 2 for c in cells.values())
    # depth error grows with distance and falls with baseline (the narrow baseline, where
    # disparity resolution dominates the error)
    assert (
        cells[(50.0, 1250.0)]["mean_depth_error_mm"] > cells[(50.0, 500.0)]["mean_depth_error_mm"]
    )
    assert (
        cells[(50.0, 1250.0)]["mean_depth_error_mm"] > cells[(200.0, 1250.0)]["mean_depth_error_mm"]
    )
    assert {"depth", "baseline", "interaction", "error", "total"} <= set(out.doc["anova"])
    assert out.doc["posthoc"]["depth"]["groups"]
    unmatched = [c["unmatched_pct"] for c in cells.values() if np.isfinite(c["unmatched_pct"])]
    assert unmatched and all(0.0 <= u <= 100.0 for u in unmatched)


def test_litchi_quick_structure() -> None:
    out = litchi.run(QUICK)
    rows = list(out.doc["rows"])
    classes = [r for r in rows if r["row"] == "class"]
    assert [r["class"] for r in classes] == [
        "unoccluded",
        "partly occluded",
        "clusters (any fruit)",
    ]
    assert all(r["fruit"] > 0 for r in classes)
    assert all(0 <= r["recognition_pct"] <= 100 for r in classes)
    # recognition counts both images: an unoccluded fruit in view is found in each (the
    # litchi paper: 98.8 %); a count that ors the two images could never pass 50 %
    assert classes[0]["recognition_pct"] > 80.0
    dist = [r for r in rows if r["row"] == "distance"]
    assert [r["distance_mm"] for r in dist] == [400.0, 1200.0]
    # matched fruit are localised well inside a fruit radius
    assert all(r["mean_error_mm"] < 20.0 for r in dist)


def test_baselines_quick_via_cli(tmp_path: Path) -> None:
    js = tmp_path / "b.json"
    rc = main(
        [
            "experiment",
            "baselines",
            "--quick",
            "--workers",
            "1",
            "--quiet",
            "--out",
            str(tmp_path / "out"),
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    doc = json.loads(js.read_text())
    rows = doc["rows"]
    assert [r["baseline_mm"] for r in rows] == list(baselines.BASELINES_MM)
    for r in rows:
        assert r["episodes"] == 1 and r["blooms"] == 2
        assert 0 <= r["ci95_low_pct"] <= r["success_pct"] <= r["ci95_high_pct"] <= 100
    for f in ("baselines.json", "baselines.csv", "baselines.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0
    with (tmp_path / "out" / "baselines.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 3


def test_cli_rejects_bad_reps(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "multicam", "--reps", "0"]) == 2
    assert "--reps" in capsys.readouterr().err
