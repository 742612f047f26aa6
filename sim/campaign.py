"""Campaigns: scenarios x seeds x swept parameters, run as independent harvest episodes.

A campaign plans one episode per (scenario, combination of swept values, seed), each with a stable
key (`rose_default|cameras.baseline_mm=50.0|seed=3`), and runs them on a pool of `spawn` worker
processes (fork hangs once EGL is initialised, see ../shared/STACK.md) or as Ray tasks. Results
stream to DIR/episodes.jsonl, one line per finished episode, written by the parent process only:
one `write` of a whole line, then fsync. A killed run leaves at most a torn trailing line, which
loading ignores (and a resumed run truncates); rerunning on the same DIR skips the keys already
there, so after `kill -9` nothing is lost and nothing is counted twice. DIR/campaign.json records
the command, the versions and the plan.

Line of DIR/episodes.jsonl: the episode's result.json dict (scenario, seed, blooms, summary) plus
`key`, `name` (the scenario's name), `overrides` (swept key -> value), `scenario_sha` and
`"status": "ok"`; an episode that raised is `{"key", "name", "overrides", "seed", "scenario_sha",
"status": "error", "error": traceback, "wall_time_s"}`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib
import itertools
import json
import multiprocessing
import multiprocessing.connection
import os
import platform
import signal
import subprocess
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from sim.errors import HarvestError, ScenarioError
from sim.scenario import Scenario, load_scenario, scenario_from_dict

DEFAULT_EPISODE_FN = "sim.episode:run_episode"
EPISODES_FILE = "episodes.jsonl"
CAMPAIGN_FILE = "campaign.json"
_LOCK_FILE = ".campaign.lock"
# Keys that would change what a scenario *is* rather than a parameter of it.
_FIXED_KEYS = ("name", "crop")
_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    # Mesa llvmpipe's rasteriser threads, besides the calling thread (0: render in it).
    "LP_NUM_THREADS",
)


class CampaignError(HarvestError):
    """A campaign cannot be planned, started or resumed; the message says what to change."""


# --------------------------------------------------------------------------------------------
# Planning


@dataclass(frozen=True)
class Sweep:
    """One swept scenario parameter.

    Attributes:
        key: Dotted key into the scenario, e.g. `cameras.baseline_mm`.
        values: The values to run, in the order given.
    """

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class EpisodeSpec:
    """One planned episode.

    Attributes:
        key: Stable identity: scenario name, resolved overrides and seed.
        name: The scenario's name.
        overrides: (dotted key, resolved value) pairs applied to the scenario.
        seed: The episode's seed.
        scenario: The resolved scenario, JSON-ready (`Scenario.to_dict()`).
        scenario_sha: Short SHA-256 of the resolved scenario (detects edited files on resume).
    """

    key: str
    name: str
    overrides: tuple[tuple[str, Any], ...]
    seed: int
    scenario: Mapping[str, Any] = field(compare=False, repr=False)
    scenario_sha: str = ""


@dataclass(frozen=True)
class Plan:
    """The cross product scenarios x swept values x seeds.

    Attributes:
        sources: The scenarios as given (paths or shipped names).
        names: The scenarios' names, in the same order.
        seeds: The seeds.
        sweeps: The swept parameters.
        episodes: Every planned episode, scenario-major, seed-minor.
    """

    sources: tuple[str, ...]
    names: tuple[str, ...]
    seeds: tuple[int, ...]
    sweeps: tuple[Sweep, ...]
    episodes: tuple[EpisodeSpec, ...]

    def to_dict(self) -> dict[str, Any]:
        """The plan as recorded in campaign.json."""
        return {
            "scenarios": [
                {"source": src, "name": name}
                for src, name in zip(self.sources, self.names, strict=True)
            ],
            "seeds": list(self.seeds),
            "sweeps": [{"key": s.key, "values": list(s.values)} for s in self.sweeps],
            "episodes": len(self.episodes),
            "keys": [e.key for e in self.episodes],
        }


def parse_seeds(text: str) -> tuple[int, ...]:
    """Seeds from `START:STOP[:STEP]` slices (STOP exclusive) and single seeds, comma-separated.

    Examples: `0:200` -> 0..199, `3,5,7`, `0:10:2,100`.
    """
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if ":" in part:
                bits = [int(b) if b.strip() else None for b in part.split(":")]
                if len(bits) > 3 or bits[0] is None or bits[1] is None:
                    raise ValueError
                step = bits[2] if len(bits) == 3 and bits[2] is not None else 1
                if step <= 0:
                    raise ValueError
                seeds.extend(range(bits[0], bits[1], step))
            else:
                seeds.append(int(part))
        except ValueError:
            raise CampaignError(
                f"--seeds: cannot read {part!r} in {text!r} "
                "(use START:STOP[:STEP] with STOP exclusive, or seeds separated by commas)"
            ) from None
    if not seeds:
        raise CampaignError(f"--seeds {text!r} selects no seed")
    if min(seeds) < 0:
        raise CampaignError(f"--seeds: seeds must be >= 0, got {min(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise CampaignError(f"--seeds {text!r} repeats a seed")
    return tuple(seeds)


def _split_top_level(text: str) -> list[str]:
    """Split on commas that are not inside [...] or quotes."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _parse_value(text: str) -> Any:
    """A TOML value (50, 0.5, true, [0.5, 1.0], "x"); a bare word stays a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sweep(text: str) -> Sweep:
    """`KEY=V1,V2,...` -> Sweep; values are TOML (`[0.5, 1.0]`, `true`); bare words are strings."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise CampaignError(f"--set {text!r}: expected KEY=VALUE[,VALUE...]")
    parsed = tuple(_parse_value(v) for v in _split_top_level(values))
    if any(v == "" for v in parsed):
        raise CampaignError(f"--set {text!r}: empty value")
    canon = [json.dumps(v, sort_keys=True) for v in parsed]
    if len(set(canon)) != len(canon):
        raise CampaignError(f"--set {text!r}: a value is repeated")
    return Sweep(key, parsed)


def _keys_of(node: Any, prefix: str = "") -> list[str]:
    if isinstance(node, dict):
        return [k for key, v in node.items() for k in _keys_of(v, f"{prefix}{key}.")]
    return [prefix.rstrip(".")]


def _set_dotted(data: dict[str, Any], key: str, value: Any, source: str) -> None:
    """Set `a.b.c` in a nested dict/list tree, naming the key when it does not exist."""
    parts = key.split(".")
    if parts[0] in _FIXED_KEYS:
        raise ScenarioError(f"--set {key}: {parts[0]!r} cannot be swept (use another scenario)")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, dict):
            if part not in node:
                here = ".".join(parts[:depth])
                choices = ", ".join(sorted(node)) if node else "none"
                raise ScenarioError(
                    f"invalid scenario {source}: {key}: unknown key {part!r}"
                    f"{' in ' + here if here else ''} (valid: {choices})"
                )
            if last:
                if isinstance(node[part], dict):
                    sub = ", ".join(_keys_of(node[part], f"{where}."))
                    raise ScenarioError(f"--set {key}: {key} is a section; set one of: {sub}")
                node[part] = value
            else:
                node = node[part]
        elif isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(
                    f"invalid scenario {source}: {key}: {where} must index 0..{len(node) - 1}"
                )
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        else:
            parent = ".".join(parts[:depth])
            raise ScenarioError(f"invalid scenario {source}: {key}: {parent} is not a section")


def _get_dotted(data: Any, key: str) -> Any:
    for part in key.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data


def apply_overrides(
    scenario: Scenario, overrides: Iterable[tuple[str, Any]], source: str = "--set"
) -> Scenario:
    """The scenario with dotted-key overrides applied and re-validated.

    Raises:
        ScenarioError: A key does not exist, or a value is invalid (the message names the key).
    """
    data = scenario.model_dump(mode="json")
    for key, value in overrides:
        _set_dotted(data, key, value, source)
    return scenario_from_dict(data, source=source)


def scenario_sha(data: Mapping[str, Any]) -> str:
    """Short SHA-256 of a resolved scenario dict (canonical JSON)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def episode_key(name: str, overrides: Sequence[tuple[str, Any]], seed: int) -> str:
    """The stable key of an episode: `name|key=value|...|seed=N`."""
    parts = [
        name,
        *(f"{k}={json.dumps(v, sort_keys=True, separators=(',', ':'))}" for k, v in overrides),
    ]
    return "|".join([*parts, f"seed={seed}"])


def make_plan(
    scenarios: Sequence[str | Scenario], seeds: Sequence[int], sweeps: Sequence[Sweep] = ()
) -> Plan:
    """Plan a campaign: every scenario x every combination of swept values x every seed.

    Args:
        scenarios: Scenario TOML paths, shipped scenario names, or Scenario objects.
        seeds: The seeds (each >= 0, no repeats).
        sweeps: Swept parameters; each value is applied through `apply_overrides`.

    Raises:
        ScenarioError: A scenario is missing, or an override key/value is invalid.
        CampaignError: Two scenarios share a name, or a key is swept twice.
    """
    if not scenarios:
        raise CampaignError("a campaign needs at least one scenario")
    keys = [s.key for s in sweeps]
    if len(set(keys)) != len(keys):
        raise CampaignError(f"--set: a key is given twice ({', '.join(keys)})")
    loaded = [s if isinstance(s, Scenario) else load_scenario(s) for s in scenarios]
    sources = tuple(s.name if isinstance(s, Scenario) else str(s) for s in scenarios)
    names = tuple(s.name for s in loaded)
    if len(set(names)) != len(names):
        raise CampaignError(f"two scenarios share a name ({', '.join(names)}): keys would collide")
    episodes: list[EpisodeSpec] = []
    for scenario in loaded:
        for combo in itertools.product(*(s.values for s in sweeps)):
            pairs = list(zip(keys, combo, strict=True))
            label = f"{scenario.name} with " + ", ".join(f"{k}={v}" for k, v in pairs)
            resolved = apply_overrides(scenario, pairs, source=label) if pairs else scenario
            data = resolved.to_dict()
            # Keys carry the validated value (50 and 50.0 are one episode).
            canon = tuple((k, _get_dotted(data, k)) for k in keys)
            sha = scenario_sha(data)
            for seed in seeds:
                episodes.append(
                    EpisodeSpec(
                        episode_key(scenario.name, canon, seed),
                        scenario.name,
                        canon,
                        seed,
                        data,
                        sha,
                    )
                )
    return Plan(sources, names, tuple(seeds), tuple(sweeps), tuple(episodes))


# --------------------------------------------------------------------------------------------
# The JSONL store


def load_records(path: Path) -> list[dict[str, Any]]:
    """Every complete line of an episodes.jsonl, in file order; a torn trailing line is ignored.

    Raises:
        CampaignError: A complete line (one that ends in a newline) is not valid JSON.
    """
    if not path.exists():
        return []
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    records = []
    # The last element is b"" for a complete file, or a torn line left by a kill: ignored.
    for number, line in enumerate(lines[:-1], start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError as exc:
            raise CampaignError(f"{path}:{number}: not a JSON line ({exc})") from None
        if not isinstance(record, dict) or "key" not in record:
            raise CampaignError(f"{path}:{number}: not an episode record (no 'key')")
        records.append(record)
    return records


def is_error(record: Mapping[str, Any]) -> bool:
    """Whether a record is an episode that raised (it has a traceback and no result)."""
    return record.get("status") == "error"


def latest_records(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Key -> the last record of that key (a retried error is superseded by its rerun)."""
    out: dict[str, dict[str, Any]] = {}
    for record in records:
        out[str(record["key"])] = dict(record)
    return out


class _LineWriter:
    """Appends whole lines: one os.write of line + newline, then fsync (parent process only)."""

    def __init__(self, path: Path) -> None:
        self._path = path
        _truncate_torn_tail(path)
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def write(self, line: str) -> None:
        data = (line.rstrip("\n") + "\n").encode()
        view = memoryview(data)
        while view:  # a regular file takes it in one write; loop only on a short write
            written = os.write(self._fd, view)
            view = view[written:]
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


def _truncate_torn_tail(path: Path) -> None:
    """Cut a torn trailing line (no newline) so the next line does not glue onto it."""
    if not path.exists():
        return
    with path.open("r+b") as f:
        size = f.seek(0, os.SEEK_END)
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        # Find the last newline, reading backwards in blocks.
        pos = size
        keep = 0
        while pos > 0:
            start = max(0, pos - 65536)
            f.seek(start)
            block = f.read(pos - start)
            idx = block.rfind(b"\n")
            if idx >= 0:
                keep = start + idx + 1
                break
            pos = start
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())


# --------------------------------------------------------------------------------------------
# Running one episode (in a worker process or a Ray task)


@dataclass(frozen=True)
class EpisodeOutcome:
    """What a worker hands back: the JSONL line, ready to append.

    Attributes:
        key: The episode's key.
        line: One JSON object, no newline.
        error: Whether the episode raised (the line holds the traceback).
        wall_time_s: Wall-clock duration of the episode in the worker [s].
    """

    key: str
    line: str
    error: bool
    wall_time_s: float


def resolve_episode_fn(path: str) -> Callable[..., Any]:
    """`module:function` -> the function (kept as a string so payloads pickle under spawn)."""
    module, sep, name = path.partition(":")
    if not sep:
        raise CampaignError(f"episode function {path!r}: expected MODULE:FUNCTION")
    fn = getattr(importlib.import_module(module), name, None)
    if not callable(fn):
        raise CampaignError(f"episode function {path!r}: {module} has no callable {name!r}")
    return fn  # type: ignore[no-any-return]


def _json_default(obj: Any) -> Any:
    """numpy scalars/arrays, tuples, paths -> JSON."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def limit_threads(threads: int, force: bool = False) -> None:
    """Cap the threads of numpy/BLAS, OpenCV and llvmpipe in this process.

    Episodes run in parallel, one per core, so each worker gets one thread by default: then
    llvmpipe rasterises in the calling thread (`LP_NUM_THREADS=0`; with 1 its extra thread
    takes ~0.14 of a core and two workers on two cores slow each other by ~14 %).
    Variables the user set win unless `force`. Must run before numpy and the GL context are
    first used in the process.
    """
    for var in _THREAD_VARS:
        value = str(threads - 1 if var == "LP_NUM_THREADS" else threads)
        if force:
            os.environ[var] = value
        else:
            os.environ.setdefault(var, value)
    try:
        import cv2

        cv2.setNumThreads(int(os.environ["OMP_NUM_THREADS"]))
    except (ImportError, ValueError):
        pass


def execute_episode(payload: Mapping[str, Any]) -> EpisodeOutcome:
    """Run one planned episode and serialise its record; an exception becomes an error record."""
    limit_threads(int(payload.get("threads", 1)), bool(payload.get("force_threads")))
    t0 = time.perf_counter()
    base = {
        "key": payload["key"],
        "name": payload["name"],
        "overrides": dict(payload["overrides"]),
        "scenario_sha": payload["scenario_sha"],
    }
    try:
        fn = resolve_episode_fn(payload["episode_fn"])
        scenario = scenario_from_dict(dict(payload["scenario"]), source=payload["key"])
        result = fn(scenario, int(payload["seed"]))
        data = result.to_dict() if hasattr(result, "to_dict") else dict(result)
        record = {**base, "status": "ok", **data, "seed": payload["seed"]}
        line = json.dumps(record, default=_json_default)
        error = False
    except Exception:
        record = {
            **base,
            "status": "error",
            "seed": payload["seed"],
            "error": traceback.format_exc(),
            "wall_time_s": time.perf_counter() - t0,
        }
        line = json.dumps(record, default=_json_default)
        error = True
    return EpisodeOutcome(str(payload["key"]), line, error, time.perf_counter() - t0)


def _payload(spec: EpisodeSpec, episode_fn: str, threads: int, force: bool) -> dict[str, Any]:
    return {
        "key": spec.key,
        "name": spec.name,
        "overrides": [list(p) for p in spec.overrides],
        "seed": spec.seed,
        "scenario": dict(spec.scenario),
        "scenario_sha": spec.scenario_sha,
        "episode_fn": episode_fn,
        "threads": threads,
        "force_threads": force,
    }


def _failed_outcome(payload: Mapping[str, Any], message: str) -> EpisodeOutcome:
    record = {
        "key": payload["key"],
        "name": payload["name"],
        "overrides": dict(payload["overrides"]),
        "seed": payload["seed"],
        "scenario_sha": payload["scenario_sha"],
        "status": "error",
        "error": message,
        "wall_time_s": 0.0,
    }
    return EpisodeOutcome(str(payload["key"]), json.dumps(record), True, 0.0)


# --------------------------------------------------------------------------------------------
# Backends: a spawn process pool, or Ray tasks


def _worker_main(conn: multiprocessing.connection.Connection) -> None:
    """A pool worker: run payloads until told to stop or the parent goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    while True:
        try:
            payload = conn.recv()
        except (EOFError, OSError):
            return  # the parent died
        if payload is None:
            return
        outcome = execute_episode(payload)
        try:
            conn.send(outcome)
        except (BrokenPipeError, OSError):
            return


@dataclass
class _Worker:
    process: Any
    conn: multiprocessing.connection.Connection
    payload: dict[str, Any] | None = None
    started: float = 0.0


def run_pool(
    payloads: Sequence[dict[str, Any]], workers: int, timeout_s: float | None = None
) -> Iterator[EpisodeOutcome]:
    """Run payloads on `workers` spawn processes, yielding outcomes as they finish.

    Each worker runs one episode at a time, so a worker that dies (a segfault, the OOM killer)
    or overruns `timeout_s` is blamed on exactly the episode it was running: that one is
    recorded as an error and a fresh worker takes its place.
    """
    ctx = multiprocessing.get_context("spawn")
    queue = list(reversed(payloads))
    pool: list[_Worker] = []

    def start() -> None:
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        process = ctx.Process(target=_worker_main, args=(child_conn,), daemon=True)
        process.start()
        child_conn.close()
        worker = _Worker(process, parent_conn)
        pool.append(worker)
        assign(worker)

    def retire(worker: _Worker) -> None:
        worker.process.join(1.0)
        if worker.process.is_alive():
            worker.process.terminate()
            worker.process.join(2.0)
        worker.conn.close()
        pool.remove(worker)
        if queue:
            start()

    def assign(worker: _Worker) -> None:
        worker.payload = None
        if not queue:
            return
        payload = queue.pop()
        try:
            worker.conn.send(payload)
        except OSError:  # the worker is gone before it took the episode: give it to another
            queue.append(payload)
            retire(worker)
            return
        worker.payload = payload
        worker.started = time.monotonic()

    try:
        for _ in range(min(workers, len(payloads))):
            start()
        while busy := [w for w in pool if w.payload is not None]:
            waitables: list[Any] = [w.conn for w in busy] + [w.process.sentinel for w in busy]
            wait_s = None
            if timeout_s is not None:
                wait_s = max(0.0, min(w.started for w in busy) + timeout_s - time.monotonic())
            ready = multiprocessing.connection.wait(waitables, timeout=wait_s)
            for worker in busy:
                payload = worker.payload
                assert payload is not None
                if worker.conn in ready:
                    try:
                        outcome: EpisodeOutcome | None = worker.conn.recv()
                    except (EOFError, OSError):
                        outcome = None
                    if outcome is not None:
                        assign(worker)
                        yield outcome
                        continue
                if worker.conn in ready or worker.process.sentinel in ready:
                    worker.process.join(1.0)
                    code = worker.process.exitcode
                    retire(worker)
                    yield _failed_outcome(
                        payload, f"the worker process running this episode died (exit code {code})"
                    )
                elif timeout_s is not None and time.monotonic() - worker.started > timeout_s:
                    worker.process.terminate()
                    retire(worker)
                    yield _failed_outcome(payload, f"timed out after {timeout_s:g} s (killed)")
    finally:
        for worker in pool:
            with contextlib.suppress(OSError):
                worker.conn.send(None)
        for worker in pool:
            worker.process.join(2.0 if worker.payload is None else 0.0)
            if worker.process.is_alive():
                worker.process.terminate()
                worker.process.join(2.0)
            worker.conn.close()


def ray_available() -> bool:
    """Whether Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def run_ray(
    payloads: Sequence[dict[str, Any]], address: str | None, num_cpus: int | None
) -> Iterator[EpisodeOutcome]:
    """Run payloads as Ray tasks (one CPU each), yielding outcomes as they finish.

    Args:
        payloads: Episode payloads.
        address: A cluster address (`HOST:6379`, `auto`, `ray://HOST:10001`), or None/"local" to
            start a local Ray instance for the run.
        num_cpus: CPUs of the local instance (ignored when connecting to a cluster).
    """
    try:
        import ray
    except ImportError:
        raise CampaignError(
            "--ray needs Ray, which is not installed: pip install 'harvester[ray]'"
        ) from None
    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    for var in ("PYOPENGL_PLATFORM", *_THREAD_VARS):
        if var in os.environ:
            env[var] = os.environ[var]
    runtime_env = {"env_vars": env}
    if address in (None, "", "local"):
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            runtime_env=runtime_env,
            log_to_driver=False,
        )
    else:
        try:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise CampaignError(
                f"--ray {address}: cannot connect to the Ray cluster: {exc}"
            ) from None
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(execute_episode)
        refs = {task.remote(p): p for p in payloads}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=0.5)
            for ref in ready:
                payload = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as exc:  # worker died, node lost, ...
                    yield _failed_outcome(payload, f"Ray task failed: {exc}")
    finally:
        ray.shutdown()


# --------------------------------------------------------------------------------------------
# The campaign


@dataclass(frozen=True)
class CampaignSummary:
    """What a campaign run did.

    Attributes:
        out: The campaign directory.
        planned: Episodes in the plan.
        skipped: Planned episodes already in episodes.jsonl (not rerun).
        ran: Episodes run now.
        errors: Episodes run now that raised.
        wall_time_s: Wall-clock duration of this run [s].
    """

    out: Path
    planned: int
    skipped: int
    ran: int
    errors: int
    wall_time_s: float


def versions(backend: str = "pool") -> dict[str, Any]:
    """Versions that decide an episode's numbers: Python, mujoco, numpy, the project (and git)."""

    def dist(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    out: dict[str, Any] = {
        "python": platform.python_version(),
        "mujoco": dist("mujoco"),
        "numpy": dist("numpy"),
        "harvester": dist("harvester"),
        "git_commit": None,
    }
    if backend == "ray":
        out["ray"] = dist("ray")
    root = Path(__file__).resolve().parent.parent
    if (root / ".git").exists():
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            out["git_commit"] = subprocess.run(
                ["git", "-C", str(root), "rev-parse", "HEAD"],
                capture_output=True, text=True, timeout=5, check=True,
            ).stdout.strip() or None  # fmt: skip
    return out


def _write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@contextlib.contextmanager
def _dir_lock(out: Path) -> Iterator[None]:
    """One campaign process per DIR at a time (released by the kernel if the process is killed)."""
    fd = os.open(out / _LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CampaignError(f"another campaign is running in {out}") from None
        yield
    finally:
        os.close(fd)


def run_campaign(
    plan: Plan,
    out: Path,
    *,
    workers: int | None = None,
    ray: bool = False,
    ray_address: str | None = None,
    episode_fn: str = DEFAULT_EPISODE_FN,
    retry_errors: bool = False,
    progress: bool = True,
    command: Sequence[str] | None = None,
    threads_per_worker: int | None = None,
    timeout_s: float | None = None,
    on_outcome: Callable[[EpisodeOutcome], None] | None = None,
) -> CampaignSummary:
    """Run (or resume) a campaign in `out`, appending one line per finished episode.

    Args:
        plan: The planned episodes.
        out: Campaign directory (episodes.jsonl, campaign.json); created if missing.
        workers: Pool size (default: one per core); with Ray, the CPUs of a local instance.
        ray: Run as Ray tasks instead of on a local process pool.
        ray_address: Cluster address for Ray (None or "local": start a local instance).
        episode_fn: `module:function` with run_episode's signature.
        retry_errors: Rerun episodes recorded as errors (their new line supersedes the old).
        progress: Show a progress bar on stderr.
        command: The command line to record (default: sys.argv).
        threads_per_worker: Thread cap of numpy/BLAS, OpenCV and llvmpipe in each worker
            (default 1: parallelism comes from running one episode per core; a second thread
            makes one episode only 2-5 % faster, see docs/campaign.md).
        timeout_s: Wall-clock limit of one episode on the pool [s]; an episode over it is
            killed and recorded as an error (None: no limit; not applied on Ray).
        on_outcome: Called with each outcome after its line is on disk (e.g. for timing).

    Raises:
        CampaignError: DIR holds results of a different scenario under the same key, another
            campaign holds DIR, or Ray is requested but missing.
    """
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers must be >= 1, got {workers}")
    if timeout_s is not None and timeout_s <= 0:
        raise CampaignError(f"--timeout must be > 0 s, got {timeout_s}")
    if threads_per_worker is not None and threads_per_worker < 1:
        raise CampaignError(f"--threads-per-worker must be >= 1, got {threads_per_worker}")
    if ray and not ray_available():
        raise CampaignError("--ray needs Ray, which is not installed: pip install 'harvester[ray]'")
    if episode_fn != DEFAULT_EPISODE_FN:
        resolve_episode_fn(episode_fn)  # fail early on a typo
    n_workers = workers or os.cpu_count() or 1
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with _dir_lock(out):
        jsonl = out / EPISODES_FILE
        done = latest_records(load_records(jsonl))
        by_key = {e.key: e for e in plan.episodes}
        for key, record in done.items():
            spec = by_key.get(key)
            if spec is not None and record.get("scenario_sha") != spec.scenario_sha:
                raise CampaignError(
                    f"{jsonl} holds episode {key} run with a different scenario "
                    "(was a scenario file edited?): use a new --out DIR"
                )
        skip = {k for k, r in done.items() if not (retry_errors and is_error(r))}
        todo = [e for e in plan.episodes if e.key not in skip]
        backend = "ray" if ray else "pool"
        info_path = out / CAMPAIGN_FILE
        info: dict[str, Any] = {}
        if info_path.exists():
            with contextlib.suppress(OSError, ValueError):
                info = json.loads(info_path.read_text(encoding="utf-8"))
        run_info: dict[str, Any] = {
            "command": list(command if command is not None else sys.argv),
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "backend": backend,
            "workers": n_workers if not (ray and ray_address not in (None, "local")) else None,
            "ray_address": ray_address if ray else None,
            "versions": versions(backend),
            "skipped": len(plan.episodes) - len(todo),
            "to_run": len(todo),
        }
        info = {
            "command": run_info["command"],
            "versions": run_info["versions"],
            "episode_fn": episode_fn,
            "plan": plan.to_dict(),
            "runs": [*info.get("runs", []), run_info],
        }
        _write_json_atomic(info_path, info)

        threads = threads_per_worker or 1
        run_info["threads_per_worker"] = threads
        forced = threads_per_worker is not None
        payloads = [_payload(e, episode_fn, threads, forced) for e in todo]
        ran = errors = 0
        writer = _LineWriter(jsonl)
        bar = _progress_bar(len(plan.episodes), len(plan.episodes) - len(todo), progress)
        try:
            outcomes = (
                run_ray(payloads, ray_address, n_workers if workers else None)
                if ray
                else run_pool(payloads, n_workers, timeout_s)
            )
            for outcome in outcomes:
                writer.write(outcome.line)
                if on_outcome is not None:
                    on_outcome(outcome)
                ran += 1
                errors += outcome.error
                bar.update(1)
                if errors:
                    bar.set_postfix(errors=errors, refresh=False)
        finally:
            bar.close()
            writer.close()
        wall = time.perf_counter() - t0
        run_info.update(
            finished=datetime.now(UTC).isoformat(timespec="seconds"),
            ran=ran,
            errors=errors,
            wall_time_s=round(wall, 3),
        )
        _write_json_atomic(info_path, info)
    return CampaignSummary(
        out, len(plan.episodes), len(plan.episodes) - len(todo), ran, errors, wall
    )


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def set_postfix(self, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, initial: int, enabled: bool) -> Any:
    """tqdm bar: episodes done / planned, rate and ETA (the rate counts this run's episodes)."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="episode", desc="campaign", file=sys.stderr,
        dynamic_ncols=True, smoothing=0.05,
    )  # fmt: skip
