"""Campaigns: planning, the JSONL store, the report, and kill/resume and Ray on the real episode."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from sim.campaign import (
    CampaignError,
    _LineWriter,
    apply_overrides,
    episode_key,
    is_error,
    latest_records,
    load_records,
    make_plan,
    parse_seeds,
    parse_sweep,
    run_campaign,
)
from sim.cli import main
from sim.errors import ScenarioError
from sim.report import build_report, format_table, report_csv, wilson_interval, write_report
from sim.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent

# A tiny real scenario: 2 blooms, few leaves, small images, short time limit (~2 s an episode).
TINY_TOML = """
name = "tiny_rose"
crop = "rose"
[plant]
blooms = 2
leaves = 60
[cameras]
width = 320
height = 240
[episode]
time_limit_s = 20.0
"""
REAL_SEEDS = "0:4"
N_REAL = 4


# --------------------------------------------------------------------------------------------
# A stand-in episode with run_episode's signature, for the pool's error paths (no MuJoCo).


class _FakeResult:
    def __init__(self, data: dict[str, Any]) -> None:
        self._data = data

    def to_dict(self) -> dict[str, Any]:
        return self._data


def fake_episode(
    scenario: Any, seed: int, out: Path | None = None, video: bool = False, progress: Any = None
) -> _FakeResult:
    """Deterministic blooms; seed 66 raises, 67 kills its worker process, 68 hangs."""
    if seed == 68:
        time.sleep(120)
    if seed == 66:
        raise RuntimeError("fake failure in the episode")
    if seed == 67:
        os._exit(3)
    blooms = []
    for i in range(scenario.plant.blooms):
        ok = (seed + i) % 3 != 0
        blooms.append({
            "id": f"bloom_{i}", "true_position": [0.6, 0.0, 0.7],
            "estimated_position": [0.6, 0.0, 0.7],
            "error_mm": float(seed + i), "detected": True, "matched": ok or i % 2 == 0,
            "attempted": True, "cut": ok, "in_bin": ok, "failure": None if ok else "missed_cut",
            "cycle_time_s": 4.0 if ok else None,
        })  # fmt: skip
    summary = {"total": len(blooms), "false_targets": seed % 2, "wall_time_s": 0.01}
    return _FakeResult(
        {"scenario": scenario.to_dict(), "seed": seed, "blooms": blooms, "summary": summary}
    )


FAKE = f"{__name__}:fake_episode"


def _reproducible(value: Any) -> Any:
    """A record without wall-clock figures (keys containing 'wall')."""
    if isinstance(value, dict):
        return {k: _reproducible(v) for k, v in value.items() if "wall" not in k}
    if isinstance(value, list):
        return [_reproducible(v) for v in value]
    return value


# --------------------------------------------------------------------------------------------
# Planning


def test_parse_seeds() -> None:
    assert parse_seeds("0:200") == tuple(range(200))
    assert parse_seeds("3,5,7") == (3, 5, 7)
    assert parse_seeds("0:10:4, 100") == (0, 4, 8, 100)
    assert parse_seeds("9") == (9,)
    for bad in ("", "a", "5:", ":5", "0:5:0", "-1", "1,1", "5:2", "1:2:3:4"):
        with pytest.raises(CampaignError, match="--seeds"):
            parse_seeds(bad)


def test_parse_sweep() -> None:
    s = parse_sweep("cameras.baseline_mm=50,100,200")
    assert s.key == "cameras.baseline_mm" and s.values == (50, 100, 200)
    assert parse_sweep("plant.bloom_height_m=[0.5, 1.0],[0.6,1.1]").values == (
        [0.5, 1.0],
        [0.6, 1.1],
    )
    assert parse_sweep("cameras.layout=multi,stereo").values == ("multi", "stereo")
    assert parse_sweep("cameras.shadows=true,false").values == (True, False)
    for bad in ("cameras.baseline_mm", "=1", "cameras.baseline_mm=", "k=1,1", "k=1,,2"):
        with pytest.raises(CampaignError, match="--set"):
            parse_sweep(bad)


def test_plan_is_the_cross_product_with_stable_keys() -> None:
    sweeps = [parse_sweep("cameras.baseline_mm=50,100"), parse_sweep("noise.sigma=0,4")]
    plan = make_plan(["rose_default", "litchi_default"], parse_seeds("0:3"), sweeps)
    assert len(plan.episodes) == 2 * 2 * 2 * 3
    keys = [e.key for e in plan.episodes]
    assert len(set(keys)) == len(keys)
    assert keys[0] == "rose_default|cameras.baseline_mm=50.0|noise.sigma=0.0|seed=0"
    # Stable: the same command plans the same keys in the same order; 50 and 50.0 are one value.
    again = make_plan(["rose_default", "litchi_default"], (0, 1, 2), [
        parse_sweep("cameras.baseline_mm=50.0,100.0"), parse_sweep("noise.sigma=0.0,4.0")
    ])  # fmt: skip
    assert [e.key for e in again.episodes] == keys
    assert [e.scenario_sha for e in again.episodes] == [e.scenario_sha for e in plan.episodes]
    first = plan.episodes[0]
    assert (
        first.scenario["cameras"]["baseline_mm"] == 50.0 and first.scenario["noise"]["sigma"] == 0.0
    )
    assert first.scenario["name"] == "rose_default"
    # The resolved dict round-trips through validation unchanged (what the workers rebuild).
    assert scenario_from_dict(dict(first.scenario)).to_dict() == first.scenario
    assert plan.to_dict()["keys"] == keys
    assert episode_key("a", [("x.y", [1, 2])], 4) == "a|x.y=[1,2]|seed=4"


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("cameras.baseline_mm=-50", "cameras.baseline_mm"),
        ("cameras.baseline_mm=abc", "cameras.baseline_mm"),
        ("cameras.nope=1", "cameras.nope"),
        ("plant.blooms=0", "plant.blooms"),
        ("cameras=1", "cameras"),
        ("crop=litchi", "crop"),
    ],
)
def test_invalid_override_names_the_key(override: str, key: str) -> None:
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        make_plan(["rose_default"], (0,), [parse_sweep(override)])


def test_apply_overrides_indexes_lists() -> None:
    scenario = load_scenario("rose_events")
    assert scenario.events, "rose_events should have events"
    changed = apply_overrides(scenario, [("events.0.time_s", 1.5)])
    assert changed.events[0].time_s == 1.5


def test_plan_rejects_duplicates() -> None:
    with pytest.raises(CampaignError, match="share a name"):
        make_plan(["rose_default", "rose_default"], (0,))
    with pytest.raises(CampaignError, match="twice"):
        make_plan(
            ["rose_default"], (0,), [parse_sweep("noise.sigma=1"), parse_sweep("noise.sigma=2")]
        )


def test_cli_bad_input_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    args = ["campaign", "rose_default", "--seeds", "0:2", "--out", str(tmp_path / "c")]
    assert main([*args, "--set", "cameras.baseline_mm=-5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cameras.baseline_mm" in err and len(err.splitlines()) == 1
    assert main(["campaign", "rose_default", "--seeds", "x", "--out", str(tmp_path)]) == 2
    assert main(["report", str(tmp_path / "none")]) == 2
    assert "run `harvest campaign" in capsys.readouterr().err


def test_cli_without_ray_says_so(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    code = main(["campaign", "rose_default", "--seeds", "0", "--out", str(tmp_path), "--ray"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "pip install 'harvester[ray]'" in err


def test_dry_run_prints_the_plan(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "c"
    argv = [
        "campaign",
        "rose_default",
        "--seeds",
        "0:2",
        "--set",
        "noise.sigma=1,2",
        "--out",
        str(out),
    ]
    assert main([*argv, "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("4 episodes") and "rose_default|noise.sigma=2.0|seed=1" in text
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# The JSONL store and the report


def test_torn_trailing_line_is_ignored_and_cut(tmp_path: Path) -> None:
    path = tmp_path / "episodes.jsonl"
    path.write_bytes(
        b'{"key": "a", "status": "ok"}\n{"key": "b", "status": "ok"}\n{"key": "c", "sta'
    )
    assert [r["key"] for r in load_records(path)] == ["a", "b"]
    writer = _LineWriter(path)  # a resumed run first cuts the torn line
    writer.write(json.dumps({"key": "c", "status": "ok"}))
    writer.close()
    assert path.read_bytes().endswith(b'"b", "status": "ok"}\n{"key": "c", "status": "ok"}\n')
    assert [r["key"] for r in load_records(path)] == ["a", "b", "c"]
    path.write_bytes(b'{"key": "a"}\nnot json\n')
    with pytest.raises(CampaignError, match=":2:"):
        load_records(path)


def test_wilson_interval() -> None:
    # Reference values: Wilson score interval, z = 1.96 (Newcombe 1998, Table I).
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(82, 100)
    assert lo < 0.82 < hi and hi - lo < 0.16
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_pool_records_errors_and_dead_workers_and_goes_on(tmp_path: Path) -> None:
    plan = make_plan(["rose_default"], (0, 1, 66, 67, 2), [parse_sweep("plant.blooms=2,3")])
    summary = run_campaign(plan, tmp_path, workers=2, episode_fn=FAKE, progress=False)
    assert (summary.planned, summary.ran, summary.errors) == (10, 10, 4)
    records = latest_records(load_records(tmp_path / "episodes.jsonl"))
    assert set(records) == {e.key for e in plan.episodes}
    raised = records["rose_default|plant.blooms=2|seed=66"]
    assert is_error(raised) and "RuntimeError: fake failure" in raised["error"]
    died = records["rose_default|plant.blooms=3|seed=67"]
    assert is_error(died) and "exit code 3" in died["error"]
    ok = records["rose_default|plant.blooms=3|seed=2"]
    assert not is_error(ok) and ok["seed"] == 2 and len(ok["blooms"]) == 3
    assert ok["overrides"] == {"plant.blooms": 3}
    info = json.loads((tmp_path / "campaign.json").read_text())
    assert info["plan"]["episodes"] == 10 and info["versions"]["mujoco"]
    assert info["runs"][-1]["errors"] == 4

    # Rerun: nothing to do. With --retry-errors: only the 4 errors run again (and fail again).
    again = run_campaign(plan, tmp_path, workers=2, episode_fn=FAKE, progress=False)
    assert (again.skipped, again.ran) == (10, 0)
    retry = run_campaign(
        plan, tmp_path, workers=2, episode_fn=FAKE, retry_errors=True, progress=False
    )
    assert (retry.skipped, retry.ran, retry.errors) == (6, 4, 4)
    assert len(load_records(tmp_path / "episodes.jsonl")) == 14

    report, files = write_report(tmp_path)
    whole = report.groups[0]
    assert (whole.episodes, whole.errors, whole.blooms) == (10, 4, 3 * 2 + 3 * 3)
    assert whole.failures == (("missed_cut", whole.blooms - whole.harvested),)
    assert [g.value for g in report.groups if g.parameter == "plant.blooms"] == [2, 3]
    assert {f.name for f in files} == {"report.csv", "success_vs_plant.blooms.png"}
    table = format_table(report)
    assert "plant.blooms=3" in table and "4 episode(s) raised" in table


def test_pool_kills_an_episode_over_the_timeout(tmp_path: Path) -> None:
    plan = make_plan(["rose_default"], (68, 0))
    t0 = time.monotonic()
    summary = run_campaign(plan, tmp_path, workers=1, episode_fn=FAKE, progress=False, timeout_s=6)
    assert time.monotonic() - t0 < 60 and (summary.ran, summary.errors) == (2, 1)
    records = latest_records(load_records(tmp_path / "episodes.jsonl"))
    assert "timed out after 6 s" in records["rose_default|seed=68"]["error"]
    assert not is_error(records["rose_default|seed=0"])  # a fresh worker took over


def test_resume_refuses_an_edited_scenario(tmp_path: Path) -> None:
    plan = make_plan(["rose_default"], (0,))
    run_campaign(plan, tmp_path, workers=1, episode_fn=FAKE, progress=False)
    edited = make_plan(
        [scenario_from_dict({"name": "rose_default", "noise": {"sigma": 9.0}})], (0,)
    )
    with pytest.raises(CampaignError, match="different scenario"):
        run_campaign(edited, tmp_path, workers=1, episode_fn=FAKE, progress=False)


# --------------------------------------------------------------------------------------------
# The real episode: an uninterrupted pool run, a killed-and-resumed one, and Ray.


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "tiny_rose.toml"
    path.write_text(TINY_TOML, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(tiny: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted campaign of the real run_episode on the pool (2 workers)."""
    out = tmp_path_factory.mktemp("reference")
    plan = make_plan([str(tiny)], parse_seeds(REAL_SEEDS))
    summary = run_campaign(plan, out, workers=2, progress=False)
    records = load_records(out / "episodes.jsonl")
    errors = [r["error"] for r in records if is_error(r)]
    assert not errors, errors[0] if errors else ""
    assert summary.ran == len(plan.episodes) == len(records)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def test_kill_9_mid_run_then_resume(tiny: Path, reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "campaign"
    cmd = [sys.executable, "-m", "sim.cli", "campaign", str(tiny), "--seeds", REAL_SEEDS,
           "--out", str(out), "--workers", "2", "--quiet"]  # fmt: skip
    jsonl = out / "episodes.jsonl"
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 1):
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < deadline, "no episode finished in 120 s"
        time.sleep(0.05)
    workers = [
        int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    ]
    proc.send_signal(signal.SIGKILL)  # the parent only: its workers are orphaned mid-episode
    proc.wait()
    assert proc.stderr is not None
    proc.stderr.close()
    done_before = len(load_records(jsonl))
    assert 1 <= done_before < N_REAL, f"killed after {done_before} episodes: not mid-run"
    # A kill during a write would leave a torn line at worst: add one, as if it had.
    with jsonl.open("ab") as f:
        f.write(b'{"key": "tiny_rose|seed=3", "status": "ok", "blo')

    resumed = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    lines = jsonl.read_text().splitlines()
    keys = [json.loads(line)["key"] for line in lines]
    assert sorted(keys) == sorted(f"tiny_rose|seed={s}" for s in range(N_REAL))  # each exactly once
    info = json.loads((out / "campaign.json").read_text())
    assert [r["skipped"] for r in info["runs"]] == [0, done_before]

    # The report equals the uninterrupted run's, and so does every episode's record.
    ref_records = load_records(reference / "episodes.jsonl")
    assert report_csv(build_report(load_records(jsonl))) == report_csv(build_report(ref_records))
    ref = {r["key"]: _reproducible(r) for r in ref_records}
    assert {r["key"]: _reproducible(r) for r in load_records(jsonl)} == ref
    # Orphaned workers exit once their episode is done (they find the parent gone).
    deadline = time.monotonic() + 60
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in workers), "orphaned workers still running"


def test_ray_local_cluster_matches_the_pool(tiny: Path, reference: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'harvester[ray]')")
    plan = make_plan([str(tiny)], parse_seeds(REAL_SEEDS))
    summary = run_campaign(plan, tmp_path, workers=2, ray=True, progress=False)
    assert (summary.ran, summary.errors) == (N_REAL, 0)
    info = json.loads((tmp_path / "campaign.json").read_text())
    assert info["runs"][-1]["backend"] == "ray" and info["versions"]["ray"]
    got = {r["key"]: _reproducible(r) for r in load_records(tmp_path / "episodes.jsonl")}
    ref = {r["key"]: _reproducible(r) for r in load_records(reference / "episodes.jsonl")}
    assert got == ref
