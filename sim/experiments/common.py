"""What every experiment shares: options, outcome, tables, JSON/CSV files, statistics, a pool.

Trials run on a `spawn` process pool (fork hangs once a parent created an EGL context,
../shared/STACK.md), one thread per worker, with a tqdm progress bar on stderr.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from sim.errors import HarvestError

T = TypeVar("T")
R = TypeVar("R")

Row = dict[str, Any]


@dataclass(frozen=True)
class Options:
    """How to run an experiment.

    Attributes:
        quick: A reduced design that runs in seconds (tests).
        reps: Replications per cell (None: the experiment's default, e.g. 21 in the rose paper).
        workers: Worker processes (1: run in this process).
        progress: Show a progress bar on stderr.
        out: The experiment's output directory (episode campaigns keep their JSONL there).
    """

    quick: bool = False
    reps: int | None = None
    workers: int = 1
    progress: bool = True
    out: Path | None = None


@dataclass(frozen=True)
class Outcome:
    """What an experiment measured.

    Attributes:
        name: Experiment name ("stereo-error", ...).
        doc: The JSON document (`--json`), schema per experiment (issue 6).
        rows: The rows of the main table (CSV), one dict per row.
        table: The printed table(s).
        extra_csv: Further CSV tables, file stem -> rows.
    """

    name: str
    doc: Mapping[str, Any]
    rows: tuple[Row, ...]
    table: str
    extra_csv: Mapping[str, tuple[Row, ...]] = field(default_factory=dict)


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


def _init_worker() -> None:
    from sim.campaign import limit_threads

    limit_threads(1)


def parallel_map(
    fn: Callable[[T], R],
    items: Sequence[T],
    workers: int = 1,
    desc: str = "trials",
    progress: bool = True,
) -> list[R]:
    """`[fn(x) for x in items]` on a spawn pool of `workers` processes, in order, with a bar.

    Args:
        fn: A module-level (picklable) function of one item.
        items: The items (picklable).
        workers: Pool size; 1 runs in this process.
        desc: Label of the progress bar.
        progress: Show the progress bar.
    """
    from tqdm import tqdm

    bar = tqdm(total=len(items), desc=desc, leave=False, disable=not progress)
    try:
        if workers <= 1 or len(items) <= 1:
            out = []
            for x in items:
                out.append(fn(x))
                bar.update(1)
            return out
        ctx = multiprocessing.get_context("spawn")
        results: list[Any] = [None] * len(items)
        with ProcessPoolExecutor(
            max_workers=min(workers, len(items)), mp_context=ctx, initializer=_init_worker
        ) as pool:
            futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
            from concurrent.futures import as_completed

            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update(1)
        return results
    finally:
        bar.close()


# ---- tables and files -------------------------------------------------------------------------
def _fmt(v: Any, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if spec else str(v)


def format_table(rows: Iterable[Mapping[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    """A plain-text table.

    Args:
        rows: The rows.
        columns: (key, header, format spec) per column, e.g. ("n", "n", "d").
    """
    body = [[_fmt(r.get(k), spec) for k, _, spec in columns] for r in rows]
    head = [h for _, h, _ in columns]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean(obj: Any) -> Any:
    """NaN/inf -> None (JSON has no NaN), recursively."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Mapping):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    """Write a JSON document atomically (NaN becomes null)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(doc), indent=2, default=_jsonable) + "\n", encoding="utf-8")
    tmp.replace(path)


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write rows as CSV (columns: the union of keys, first-seen order; lists as JSON)."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(
                {k: json.dumps(v) if isinstance(v, list | dict) else v for k, v in r.items()}
            )


def write_outputs(
    outcome: Outcome, out: Path, json_path: Path | None, plot: Callable[[Outcome, Path], None]
) -> list[Path]:
    """Write <out>/<name>.json, <name>.csv (+ extra CSVs), <name>.png, and --json FILE."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HarvestError(f"cannot create output directory {out}: {exc}") from None
    stem = outcome.name.replace("-", "_")
    written = [out / f"{stem}.json", out / f"{stem}.csv", out / f"{stem}.png"]
    write_json(written[0], outcome.doc)
    write_csv(written[1], outcome.rows)
    for name, rows in outcome.extra_csv.items():
        p = out / f"{stem}_{name}.csv"
        write_csv(p, rows)
        written.append(p)
    plot(outcome, written[2])
    if json_path is not None:
        write_json(json_path, outcome.doc)
        written.append(json_path)
    return written


def new_figure(ncols: int, width_in: float = 5.0, height_in: float = 3.8) -> tuple[Any, Any]:
    """A headless (Agg) matplotlib figure with `ncols` axes side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(width_in * ncols, height_in), squeeze=False)
    return fig, axes[0]


def save_figure(fig: Any, path: Path) -> None:
    """Save and close a figure (PNG, 110 dpi)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- statistics -------------------------------------------------------------------------------
def two_way_anova(
    values: Sequence[float], a: Sequence[Any], b: Sequence[Any], names: tuple[str, str]
) -> dict[str, dict[str, float]]:
    """Two-way ANOVA with interaction for a balanced (or unbalanced) complete factorial design.

    Sums of squares are sequential (type I; equal to type II/III when the design is balanced,
    as in the rose paper's 3 x 4 x 21). Rows: treatment (all cells), factor a, factor b,
    interaction, error, total, each with DF, SS, MS, F and p (F test against the error MS).

    Args:
        values: The response of each observation (e.g. depth error [mm]).
        a: Level of the first factor per observation.
        b: Level of the second factor per observation.
        names: Names of the two factors (row labels).
    """
    from scipy import stats

    y = np.asarray(values, dtype=np.float64)
    la, lb = sorted(set(a)), sorted(set(b))
    ia = np.array([la.index(x) for x in a])
    ib = np.array([lb.index(x) for x in b])
    grand = y.mean()
    ss_total = float(((y - grand) ** 2).sum())
    cell = ia * len(lb) + ib
    ss_treat = float(
        sum((cell == c).sum() * (y[cell == c].mean() - grand) ** 2 for c in np.unique(cell))
    )
    ss_a = float(sum((ia == i).sum() * (y[ia == i].mean() - grand) ** 2 for i in range(len(la))))
    ss_b = float(sum((ib == j).sum() * (y[ib == j].mean() - grand) ** 2 for j in range(len(lb))))
    ss_ab = ss_treat - ss_a - ss_b
    ss_err = ss_total - ss_treat
    df_a, df_b = len(la) - 1, len(lb) - 1
    df_ab = df_a * df_b
    df_treat = len(np.unique(cell)) - 1
    df_err = len(y) - len(np.unique(cell))
    ms_err = ss_err / df_err if df_err > 0 else float("nan")
    out: dict[str, dict[str, float]] = {}
    for name, df, ss in (
        ("treatment", df_treat, ss_treat),
        (names[0], df_a, ss_a),
        (names[1], df_b, ss_b),
        ("interaction", df_ab, ss_ab),
    ):
        ms = ss / df if df > 0 else float("nan")
        f = ms / ms_err if ms_err > 0 else float("nan")
        p = float(stats.f.sf(f, df, df_err)) if df_err > 0 and math.isfinite(f) else float("nan")
        out[name] = {"df": df, "ss": ss, "ms": ms, "f": f, "p": p}
    out["error"] = {"df": df_err, "ss": ss_err, "ms": ms_err}
    out["total"] = {"df": len(y) - 1, "ss": ss_total}
    return out


def tukey_groups(
    values: Sequence[float], labels: Sequence[Any], alpha: float = 0.01
) -> dict[str, Any]:
    """Tukey HSD (scipy.stats.tukey_hsd) over groups, with the paper's letter display.

    Groups are sorted by mean; two groups share a letter when their means do not differ
    significantly at `alpha` (the rose paper used Duncan's test at 1 %; Tukey's is stricter).

    Returns:
        {"alpha", "groups": [{"label", "mean", "n", "letters"}], "pairs": [{"a", "b", "p"}]}.
    """
    from scipy import stats

    y = np.asarray(values, dtype=np.float64)
    names = sorted(set(labels), key=lambda g: float(np.mean(y[[x == g for x in labels]])))
    samples = [y[[x == g for x in labels]] for g in names]
    if len(samples) < 2 or any(len(s) < 2 for s in samples):
        return {"alpha": alpha, "groups": [], "pairs": []}
    res = stats.tukey_hsd(*samples)
    p = np.asarray(res.pvalue)
    # letters: maximal runs of consecutive (by mean) groups that are pairwise not different
    k = len(names)
    runs: list[tuple[int, int]] = []
    for i in range(k):
        j = i
        while j + 1 < k and all(p[x, j + 1] >= alpha for x in range(i, j + 1)):
            j += 1
        if not any(s <= i and j <= e for s, e in runs):
            runs.append((i, j))
    letters = ["" for _ in names]
    for n_run, (s, e) in enumerate(runs):
        for x in range(s, e + 1):
            letters[x] += chr(ord("a") + n_run)
    groups = [
        {"label": str(g), "mean": float(s.mean()), "n": len(s), "letters": letters[i]}
        for i, (g, s) in enumerate(zip(names, samples, strict=True))
    ]
    pairs = [
        {"a": str(names[i]), "b": str(names[j]), "p": float(p[i, j])}
        for i in range(k)
        for j in range(i + 1, k)
    ]
    return {
        "alpha": alpha,
        "test": "Tukey HSD (scipy.stats.tukey_hsd)",
        "groups": groups,
        "pairs": pairs,
    }
