"""`harvest report DIR`: harvest success of a campaign with 95 % Wilson intervals.

Reads DIR/episodes.jsonl (the last record of each key; a torn trailing line is ignored) and
groups episodes per scenario and per (scenario, swept parameter, value), marginalising over the
other swept parameters. Success rate = harvested / blooms over all the group's blooms, as in the
rose paper's 76/82/74 %; the Wilson interval treats blooms as independent trials, which is
optimistic when blooms of one episode fail together. Localisation error is over matched blooms;
cycle time over blooms with one.

Writes a table to the terminal, DIR/report.csv (one row per group, no wall-clock figures, so
that a resumed campaign's report equals an uninterrupted one's) and DIR/success_vs_<key>.png
per swept parameter (DIR/success_by_scenario.png when nothing is swept).
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.campaign import (
    CAMPAIGN_FILE,
    EPISODES_FILE,
    CampaignError,
    is_error,
    latest_records,
    load_records,
)
from sim.stats import wilson_interval

CSV_COLUMNS = (
    "scenario",
    "parameter",
    "value",
    "episodes",
    "errors",
    "blooms",
    "detected",
    "matched",
    "harvested",
    "success_rate",
    "ci95_low",
    "ci95_high",
    "detected_rate",
    "matched_rate",
    "false_targets",
    "error_mm_mean",
    "error_mm_median",
    "error_mm_p95",
    "cycle_time_s_mean",
    "cycle_time_s_median",
    "failures",
)


@dataclass(frozen=True)
class GroupStats:
    """Harvest figures of a group of episodes.

    Attributes:
        scenario: Scenario name.
        parameter: Swept key, or None for the whole scenario.
        value: The swept value (None for the whole scenario).
        episodes: Episodes in the group (errors included).
        errors: Episodes that raised (no result).
        blooms: Harvestable units over the group's results.
        detected: Units detected.
        matched: Units matched into a 3D target.
        harvested: Units cut and in the bin.
        success_rate: harvested / blooms (nan without blooms).
        ci95: 95 % Wilson interval of the success rate.
        false_targets: Targets that matched no unit, summed.
        error_mm: Localisation errors of matched units [mm].
        cycle_time_s: Cycle times of units that have one [s].
        failures: Failure reason -> count of units.
    """

    scenario: str
    parameter: str | None
    value: Any
    episodes: int
    errors: int
    blooms: int
    detected: int
    matched: int
    harvested: int
    success_rate: float
    ci95: tuple[float, float]
    false_targets: int
    error_mm: tuple[float, ...]
    cycle_time_s: tuple[float, ...]
    failures: tuple[tuple[str, int], ...]

    def csv_row(self) -> dict[str, str]:
        """The group as a report.csv row (numbers at 6 significant digits, empty for none)."""
        values: dict[str, Any] = {
            "scenario": self.scenario,
            "parameter": self.parameter or "",
            "value": "" if self.parameter is None else _value_text(self.value),
            "episodes": self.episodes,
            "errors": self.errors,
            "blooms": self.blooms,
            "detected": self.detected,
            "matched": self.matched,
            "harvested": self.harvested,
            "success_rate": self.success_rate,
            "ci95_low": self.ci95[0],
            "ci95_high": self.ci95[1],
            "detected_rate": _ratio(self.detected, self.blooms),
            "matched_rate": _ratio(self.matched, self.blooms),
            "false_targets": self.false_targets,
            "error_mm_mean": _mean(self.error_mm),
            "error_mm_median": _median(self.error_mm),
            "error_mm_p95": _percentile(self.error_mm, 95),
            "cycle_time_s_mean": _mean(self.cycle_time_s),
            "cycle_time_s_median": _median(self.cycle_time_s),
            "failures": "; ".join(f"{k}={n}" for k, n in self.failures),
        }
        return {k: _num_text(v) for k, v in values.items()}


@dataclass(frozen=True)
class Report:
    """A campaign's report.

    Attributes:
        groups: Per scenario, then per (scenario, swept parameter, value), in a stable order.
        parameters: The swept keys.
        episodes: Episodes with a record.
        planned: Episodes in campaign.json's plan (None without campaign.json).
        missing: Planned keys with no record yet.
        wall_time_s: Median wall time of an episode [s] (terminal only, not in the CSV).
    """

    groups: tuple[GroupStats, ...]
    parameters: tuple[str, ...]
    episodes: int
    planned: int | None
    missing: tuple[str, ...]
    wall_time_s: float | None


def _ratio(a: int, b: int) -> float:
    return a / b if b else math.nan


def _mean(xs: Sequence[float]) -> float:
    return math.fsum(xs) / len(xs) if xs else math.nan


def _median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else math.nan


def _percentile(xs: Sequence[float], q: float) -> float:
    """Linear-interpolation percentile (numpy's default)."""
    if not xs:
        return math.nan
    s = sorted(xs)
    pos = (len(s) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def _num_text(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _value_text(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))


def _value_order(v: Any) -> tuple[int, float, str]:
    """Numbers first in numeric order, then everything else by its JSON text."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return (1, 0.0, json.dumps(v, sort_keys=True))
    return (0, float(v), "")


def _group(
    scenario: str, parameter: str | None, value: Any, records: Sequence[Mapping[str, Any]]
) -> GroupStats:
    blooms = detected = matched = harvested = false_targets = errors = 0
    error_mm: list[float] = []
    cycle: list[float] = []
    failures: Counter[str] = Counter()
    for r in records:
        if is_error(r):
            errors += 1
            continue
        summary = r.get("summary", {})
        false_targets += int(summary.get("false_targets") or 0)
        for b in r.get("blooms", []):
            blooms += 1
            detected += bool(b.get("detected"))
            matched += bool(b.get("matched"))
            harvested += bool(b.get("cut")) and bool(b.get("in_bin"))
            if b.get("matched") and b.get("error_mm") is not None:
                error_mm.append(float(b["error_mm"]))
            if b.get("cycle_time_s") is not None:
                cycle.append(float(b["cycle_time_s"]))
            if b.get("failure"):
                failures[str(b["failure"])] += 1
    return GroupStats(
        scenario=scenario,
        parameter=parameter,
        value=value,
        episodes=len(records),
        errors=errors,
        blooms=blooms,
        detected=detected,
        matched=matched,
        harvested=harvested,
        success_rate=_ratio(harvested, blooms),
        ci95=wilson_interval(harvested, blooms),
        false_targets=false_targets,
        error_mm=tuple(error_mm),
        cycle_time_s=tuple(cycle),
        failures=tuple(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))),
    )


def build_report(
    records: Iterable[Mapping[str, Any]], plan: Mapping[str, Any] | None = None
) -> Report:
    """Group the latest record of each key per scenario and per swept value.

    Args:
        records: Records of episodes.jsonl (later records of a key supersede earlier ones).
        plan: campaign.json's "plan", to count missing episodes (optional).
    """
    latest = latest_records(records)
    # Sum in key order, so the figures do not depend on the order episodes finished in.
    ordered = [latest[k] for k in sorted(latest)]
    names = sorted({str(r.get("name")) for r in ordered})
    parameters = sorted({k for r in ordered for k in r.get("overrides", {})})
    groups: list[GroupStats] = []
    for name in names:
        mine = [r for r in ordered if r.get("name") == name]
        groups.append(_group(name, None, None, mine))
    for name in names:
        mine = [r for r in ordered if r.get("name") == name]
        for key in parameters:
            values: dict[str, Any] = {}
            for r in mine:
                if key in r.get("overrides", {}):
                    v = r["overrides"][key]
                    values.setdefault(json.dumps(v, sort_keys=True), v)
            for value in sorted(values.values(), key=_value_order):
                canon = json.dumps(value, sort_keys=True)
                sel = [
                    r
                    for r in mine
                    if json.dumps(r.get("overrides", {}).get(key), sort_keys=True) == canon
                ]
                groups.append(_group(name, key, value, sel))
    walls = [
        float(r.get("summary", {}).get("wall_time_s") or r.get("wall_time_s") or 0.0)
        for r in ordered
        if not is_error(r)
    ]
    planned_keys = list(plan.get("keys", [])) if plan else []
    missing = tuple(k for k in planned_keys if k not in latest)
    return Report(
        groups=tuple(groups),
        parameters=tuple(parameters),
        episodes=len(ordered),
        planned=len(planned_keys) if plan else None,
        missing=missing,
        wall_time_s=_median(walls) if walls else None,
    )


def load_report(out: Path) -> Report:
    """The report of a campaign directory.

    Raises:
        CampaignError: DIR has no episodes.jsonl, or it holds no episode.
    """
    jsonl = out / EPISODES_FILE
    if not jsonl.exists():
        raise CampaignError(f"no {jsonl}: run `harvest campaign ... --out {out}` first")
    records = load_records(jsonl)
    if not records:
        raise CampaignError(f"{jsonl} holds no finished episode yet")
    plan = None
    info = out / CAMPAIGN_FILE
    if info.exists():
        try:
            plan = json.loads(info.read_text(encoding="utf-8")).get("plan")
        except ValueError:
            plan = None
    return build_report(records, plan)


def report_csv(report: Report) -> str:
    """report.csv's text."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for g in report.groups:
        writer.writerow(g.csv_row())
    return buf.getvalue()


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}"


def _fmt(x: float, digits: int = 1) -> str:
    return "-" if math.isnan(x) else f"{x:.{digits}f}"


def format_table(report: Report) -> str:
    """The terminal table: success with 95 % CI, detection, matching, errors, cycle times."""
    header = (
        "group", "episodes", "errors", "blooms", "success %", "95% CI %", "detected %",
        "matched %", "err mm mean", "err mm p95", "cycle s",
    )  # fmt: skip
    rows = []
    for g in report.groups:
        label = g.scenario if g.parameter is None else f"  {g.parameter}={_value_text(g.value)}"
        lo, hi = g.ci95
        rows.append((
            label, str(g.episodes), str(g.errors), str(g.blooms), _pct(g.success_rate),
            "-" if math.isnan(lo) else f"{100 * lo:.1f}-{100 * hi:.1f}",
            _pct(_ratio(g.detected, g.blooms)), _pct(_ratio(g.matched, g.blooms)),
            _fmt(_mean(g.error_mm)), _fmt(_percentile(g.error_mm, 95)),
            _fmt(_mean(g.cycle_time_s), 2),
        ))  # fmt: skip
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = []
    for n, r in enumerate([header, *rows]):
        cells = [r[0].ljust(widths[0])] + [
            c.rjust(w) for c, w in zip(r[1:], widths[1:], strict=True)
        ]
        lines.append("  ".join(cells))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append("")
    lines.append("failure reasons (blooms not harvested):")
    for g in report.groups:
        if g.parameter is None:
            reasons = (
                ", ".join(f"{k} {n} ({100 * n / g.blooms:.0f} %)" for k, n in g.failures) or "none"
            )
            lines.append(f"  {g.scenario}: {reasons}")
            if g.errors:
                lines.append(
                    f"  {g.scenario}: {g.errors} episode(s) raised (see 'error' in the JSONL)"
                )
    lines.append("")
    done = f"{report.episodes} episodes"
    if report.planned is not None:
        done += f" of {report.planned} planned"
        if report.missing:
            done += f" ({len(report.missing)} not run yet: rerun the campaign to finish)"
    if report.wall_time_s is not None:
        done += f"; median wall time {report.wall_time_s:.1f} s an episode"
    lines.append(done)
    return "\n".join(lines)


def _slug(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)


def write_plots(report: Report, out: Path) -> list[Path]:
    """PNG plots of success against each swept parameter (or per scenario when none is swept)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: list[Path] = []
    scenarios = [g for g in report.groups if g.parameter is None]
    if not report.parameters:
        fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(scenarios) + 2), 3.5))
        xs = list(range(len(scenarios)))
        rates = [g.success_rate for g in scenarios]
        err = _yerr(scenarios)
        ax.bar(xs, rates, yerr=err, capsize=4, color="#c0392b")
        ax.set_xticks(xs, [g.scenario for g in scenarios], rotation=20, ha="right")
        ax.set_ylim(0, 1)
        ax.set_ylabel("harvest success (harvested / blooms)")
        ax.set_title("Harvest success per scenario (95 % Wilson CI)")
        fig.tight_layout()
        path = out / "success_by_scenario.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return [path]
    for key in report.parameters:
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        groups = [g for g in report.groups if g.parameter == key]
        numeric = all(_value_order(g.value)[0] == 0 for g in groups)
        ticks: list[str] = []
        if not numeric:
            ticks = sorted({_value_text(g.value) for g in groups})
        for s in scenarios:
            mine = [g for g in groups if g.scenario == s.scenario]
            if not mine:
                continue
            xs_f = [
                float(g.value) if numeric else float(ticks.index(_value_text(g.value)))
                for g in mine
            ]
            ax.errorbar(
                xs_f, [g.success_rate for g in mine], yerr=_yerr(mine), marker="o", capsize=4,
                label=s.scenario,
            )  # fmt: skip
        if not numeric:
            ax.set_xticks(range(len(ticks)), ticks)
        else:
            values = sorted({float(g.value) for g in groups})
            positive = [v for v in values if v > 0]
            # a sweep over decades (stiffnesses, noise levels) reads on a log axis; 0 stays
            # on the linear stretch below the smallest positive value
            if values[0] >= 0 and positive and positive[-1] >= 20 * positive[0]:
                ax.set_xscale("symlog", linthresh=positive[0])
            if len(values) <= 8:
                ax.set_xticks(values, [_num_text(v) for v in values])
                ax.minorticks_off()
        ax.set_ylim(0, 1)
        ax.set_xlabel(key)
        ax.set_ylabel("harvest success (harvested / blooms)")
        ax.set_title("Harvest success (95 % Wilson CI)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"success_vs_{_slug(key)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


def _yerr(groups: Sequence[GroupStats]) -> list[list[float]]:
    lo = [0.0 if math.isnan(g.ci95[0]) else g.success_rate - g.ci95[0] for g in groups]
    hi = [0.0 if math.isnan(g.ci95[1]) else g.ci95[1] - g.success_rate for g in groups]
    return [lo, hi]


def write_report(out: Path, plots: bool = True) -> tuple[Report, list[Path]]:
    """Build the report of DIR and write DIR/report.csv (and the PNG plots)."""
    report = load_report(out)
    csv_path = out / "report.csv"
    csv_path.write_text(report_csv(report), encoding="utf-8")
    files = [csv_path]
    if plots:
        files += write_plots(report, out)
    return report, files
