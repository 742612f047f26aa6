"""Scenario validation and the CLI's handling of bad input: one line naming the key, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.cli import main
from sim.errors import ScenarioError
from sim.scenario import available_scenarios, default_scenario, load_scenario, scenario_from_dict
from sim.scene import camera_poses

SHIPPED = {
    "rose_default",
    "litchi_default",
    "rose_dense",
    "rose_low_light",
    "rose_multicam",
    "rose_multicam6",
    "rose_vertical",
    "rose_near",
    "rose_far",
}


def test_shipped_scenarios_load() -> None:
    assert set(available_scenarios()) >= SHIPPED
    for name in available_scenarios():
        scenario = load_scenario(name)
        assert scenario.name == name


def test_embedded_defaults_equal_the_default_files() -> None:
    for crop in ("rose", "litchi"):
        file = load_scenario(f"{crop}_default").model_dump(exclude={"description"})
        assert default_scenario(crop).model_dump(exclude={"description"}) == file


def test_multicam_has_four_cameras() -> None:
    assert load_scenario("rose_multicam").cameras.count == 4


def test_multicam6_is_two_layers_of_three() -> None:
    poses = camera_poses(load_scenario("rose_multicam6").cameras)
    assert [name for name, _, _ in poses] == [f"cam{i}" for i in range(6)]
    c = np.array([pos for _, pos, _ in poses])
    z = c[:, 2]
    assert np.allclose(z[:3], z[0]) and np.allclose(z[3:], z[3]) and z[0] > z[3]
    # 100 mm apart in a layer, the layers 120 mm apart, each camera above its partner
    assert np.allclose(np.linalg.norm(np.diff(c[:3], axis=0), axis=1), 0.1)
    assert np.allclose(np.linalg.norm(c[:3] - c[3:], axis=1), 0.12)


def test_rose_vertical_is_a_pair_one_above_the_other() -> None:
    poses = camera_poses(load_scenario("rose_vertical").cameras)
    (_, top, _), (_, bottom, _) = poses
    d = np.asarray(top) - np.asarray(bottom)
    assert np.isclose(np.linalg.norm(d), 0.1) and abs(d[2]) > 0.99 * 0.1


@pytest.mark.parametrize("name", ["rose_default", "rose_vertical", "rose_multicam"])
def test_converged_cameras_aim_at_the_look_at_point(name: str) -> None:
    cfg = load_scenario(name).cameras
    target = np.array(cfg.look_at_m)
    parallel = camera_poses(cfg)
    toed = camera_poses(cfg.model_copy(update={"converge": True}))
    for (n0, p0, _), (n1, p1, ax1) in zip(parallel, toed, strict=True):
        assert n0 == n1 and np.allclose(p0, p1)  # the same places
        right, up = ax1[:3], ax1[3:]
        forward = np.cross(up, right)  # MuJoCo cameras look along -z = up x right
        to_target = (target - p1) / np.linalg.norm(target - p1)
        assert np.allclose(forward, to_target, atol=1e-9)
        assert abs(right[2]) < 1e-12  # rows level
    assert not np.allclose(parallel[0][2], toed[0][2])  # (the parallel axes miss it)


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"cameras": {"baseline_mm": -50.0}}, "cameras.baseline_mm"),
        ({"cameras": {"count": 0, "layout": "multi"}}, "cameras.count"),
        ({"plant": {"blooms": 0}}, "plant.blooms"),
        ({"plant": {"bloomz": 3}}, "plant.bloomz"),
        ({"plant": {"blooms": "many"}}, "plant.blooms"),
        ({"lighting": {"intensity": -1}}, "lighting.intensity"),
        ({"cameras": {"count": 3}}, "stereo layout has exactly 2 cameras"),
        ({"plant": {"bloom_height_m": [1.0, 0.5]}}, "bloom_height_m"),
        ({"events": [{"kind": "camera_shift", "time_s": 1.0, "camera": 5}]}, "events[0].camera"),
        ({"crop": "tulip"}, "crop: must be one of litchi, rose"),
        ({"harvester": {"approach_opening_mm": 40.0}}, "harvester.approach_opening_mm"),
        ({"harvester": {"max_attempts": 0}}, "harvester.max_attempts"),
        ({"harvester": {"probe_steps_mm": []}}, "probe_steps_mm must list 1 or more"),
        ({"harvester": {"vision": "best"}}, "harvester.vision"),
        ({"harvester": {"vision_method": "fused"}}, "'fused' needs 3 or more cameras"),
    ],
)
def test_bad_scenarios_name_the_key(data: dict, key: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert key in str(info.value)
    assert "\n" not in str(info.value)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[cameras]\nbaseline_mm = -10.0\n", "cameras.baseline_mm"),
        ("[plant]\nblooms = 0\n", "plant.blooms"),
        ("[plant\nblooms = 3\n", "not valid TOML"),
        ("[camera]\ncount = 2\n", "camera: unknown key"),
    ],
)
def test_cli_bad_scenario_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needle: str
) -> None:
    path = _write(tmp_path, text)
    assert main(["scene", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_cli_unknown_scenario_lists_the_shipped_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["scene", "no_such_scenario", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no_such_scenario" in err and "rose_default" in err


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("harvester.max_attempts=0", "harvester.max_attempts"),
        ("plant.bloomz=3", "unknown key 'bloomz' in plant"),
        ("harvester.max_attempts=1,2", "one value here"),
        ("plant.blooms", "expected KEY=VALUE"),
    ],
)
def test_cli_bad_set_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, needle: str
) -> None:
    for command in ("scene", "run", "calibrate"):
        assert main([command, "--set", override, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_cli_set_changes_the_scenario(tmp_path: Path) -> None:
    """`--set` on one run: the scene and its truth are those of the changed scenario."""
    out = tmp_path / "scene"
    assert main(["scene", "--set", "plant.blooms=3", "--set", "plant.leaves=20",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert len(json.loads((out / "truth.json").read_text())["blooms"]) == 3


def test_cli_negative_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scene", "--seed", "-1", "--out", str(tmp_path)]) == 2
    assert "--seed" in capsys.readouterr().err


def test_cli_process_exit_status(tmp_path: Path) -> None:
    """The installed entry point, as a user runs it: status 2 and no traceback."""
    path = _write(tmp_path, "[cameras]\nbaseline_mm = -10.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "sim.cli", "scene", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "cameras.baseline_mm" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_gl_names_the_debian_packages() -> None:
    from sim.gl import missing_gl_message

    msg = missing_gl_message(RuntimeError("EGL not found"))
    assert "libegl1" in msg and "libgl1-mesa-dri" in msg
