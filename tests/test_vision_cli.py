"""`harvest localize / segment / calibrate`: contracts on success; bad input: one line, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.cli import main
from vision.synthetic import line_rig, make_scene, render_rig


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic litchi stereo scene on disk: rig.json, cam0.png, cam1.png."""
    d = tmp_path_factory.mktemp("scene")
    rng = np.random.default_rng(4)
    rig = line_rig(2, 0.1)
    for cam, view in zip(
        rig.cameras, render_rig(make_scene(rng, "litchi", 12), rig, rng), strict=True
    ):
        cv2.imwrite(str(d / f"{cam.name}.png"), view.image)
    rig.save(d / "rig.json")
    return d


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_localize_writes_the_answer(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.json"
    argv = ["localize", "--rig", str(scene_dir / "rig.json"), "--images",
            str(scene_dir / "cam0.png"), str(scene_dir / "cam1.png"), "--crop", "litchi",
            "--json", str(out), "--overlay", str(tmp_path / "ov")]  # fmt: skip
    rc, _, err = _run(argv, capsys)
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert set(doc) == {"targets", "timing_ms"}
    assert set(doc["timing_ms"]) == {"segment", "match", "triangulate", "total"}
    assert len(doc["targets"]) >= 5
    for t in doc["targets"]:
        assert set(t) == {"position", "cameras", "pixels", "reprojection_error_px"}
        assert len(t["position"]) == 3 and len(t["pixels"]) == len(t["cameras"]) >= 2
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == [
        "cam0_overlay.png", "cam1_overlay.png",
    ]  # fmt: skip


def test_segment_writes_regions(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "seg.json"
    img = str(scene_dir / "cam0.png")
    rc, _, err = _run(["segment", "--crop", "litchi", "--json", str(out), img], capsys)
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert [i["path"] for i in doc["images"]] == [img]
    regions = doc["images"][0]["regions"]
    assert len(regions) >= 5
    for r in regions:
        x0, y0, x1, y1 = r["bbox"]
        assert x0 <= r["centroid"][0] <= x1 and y0 <= r["centroid"][1] <= y1 and r["area"] > 0


def _bad_rig(tmp_path: Path, scene_dir: Path, edit: str) -> Path:
    doc = json.loads((scene_dir / "rig.json").read_text())
    cam = doc["cameras"][0]
    if edit == "missing":
        del cam["K"]
    elif edit == "singular":
        cam["K"] = [[0, 0, 0], [0, 0, 0], [0, 0, 1]]
    elif edit == "rotation":
        cam["R"] = [[1, 0, 0], [0, 2, 0], [0, 0, 1]]
    elif edit == "size":
        cam["width"] = 320
    p = tmp_path / f"rig_{edit}.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing_image", "no such image file"),
        ("unreadable_image", "cannot read image"),
        ("one_image", "got 1 image(s) for a rig of 2 camera(s)"),
        ("rig_missing_key", "missing key(s) K"),
        ("rig_singular_K", "K is singular"),
        ("rig_bad_R", "R is not a rotation"),
        ("rig_wrong_size", "is 640x480, camera is 320x480"),
        ("rig_not_json", "not valid JSON"),
        ("rig_missing_file", "cannot read rig"),
        ("fused_on_a_pair", "needs three or more cameras"),
        ("bad_unit_radius", "--unit-radius-mm must be a positive length"),
    ],
)
def test_localize_bad_input_exit_2(
    case: str, message: str, scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rig = scene_dir / "rig.json"
    images = [str(scene_dir / "cam0.png"), str(scene_dir / "cam1.png")]
    if case == "missing_image":
        images[1] = str(tmp_path / "nope.png")
    elif case == "unreadable_image":
        (tmp_path / "junk.png").write_text("not a png")
        images[1] = str(tmp_path / "junk.png")
    elif case == "one_image":
        images = images[:1]
    elif case.startswith("rig_") and case not in ("rig_not_json", "rig_missing_file"):
        edit = {"rig_missing_key": "missing", "rig_singular_K": "singular",
                "rig_bad_R": "rotation", "rig_wrong_size": "size"}[case]  # fmt: skip
        rig = _bad_rig(tmp_path, scene_dir, edit)
    elif case == "rig_not_json":
        rig = tmp_path / "rig.json"
        rig.write_text("{cameras: oops")
    elif case == "rig_missing_file":
        rig = tmp_path / "absent.json"
    argv = ["localize", "--rig", str(rig), "--images", *images, "--crop", "rose",
            "--json", str(tmp_path / "o.json")]  # fmt: skip
    if case == "fused_on_a_pair":
        argv += ["--method", "fused"]
    if case == "bad_unit_radius":
        argv += ["--unit-radius-mm", "-3"]
    rc, _, err = _run(argv, capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harvest localize: error:")
    assert message in lines[0]
    assert not (tmp_path / "o.json").exists()


def test_the_cli_offers_the_pipelines_methods() -> None:
    from sim.commands.vision import METHODS
    from vision.pipeline import METHODS as PIPELINE_METHODS

    assert METHODS == PIPELINE_METHODS


def test_bad_choices_exit_2(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv in (
        ["segment", "--crop", "tulip", "--json", str(tmp_path / "s.json"), "x.png"],
        ["localize", "--rig", str(scene_dir / "rig.json"), "--images", "a", "b", "--crop", "rose",
         "--method", "magic", "--json", str(tmp_path / "o.json")],
    ):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    capsys.readouterr()
    rc, _, err = _run(["segment", "--crop", "rose", "--json", str(tmp_path / "s.json"),
                       str(tmp_path / "missing.jpg")], capsys)  # fmt: skip
    assert rc == 2 and "no such image file" in err and len(err.strip().splitlines()) == 1


def test_calibrate_renders_and_recovers_the_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rig.json"
    rc, text, err = _run(["calibrate", "--poses", "16", "--out", str(out)], capsys)
    if rc == 2 and "rendering" in err:
        pytest.skip(err.strip())
    assert rc == 0, err
    from vision.camera import Rig

    rig = Rig.load(out)
    assert len(rig) == 2
    assert "RMS" in text and "baseline diff" in text
    # the true rig: f = 799.96 px (fovy 33.4 deg at 480 rows), centres 100 mm apart
    # (measured with 24 poses: focal within 0.3 px, baseline within 0.02 mm)
    assert all(
        abs(c.K[0, 0] - 799.96) < 1.5 and abs(c.K[1, 1] - c.K[0, 0]) < 1e-9 for c in rig.cameras
    )
    assert abs(np.linalg.norm(rig[0].centre - rig[1].centre) - 0.1) < 0.0005


def test_calibrate_bad_input_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = _run(["calibrate", "--poses", "5", "--out", str(tmp_path / "r.json")], capsys)
    assert rc == 2 and "--poses must be >= 15" in err
