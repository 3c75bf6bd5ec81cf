"""The benchmark's tables: the Table 4-like comparison, robustness statistics, the paper's ordering.

Every number comes from the rows the runner measured (one per policy and
scenario: the harness's metrics plus signal, plant, robustness group, seed).
Lower is better in every column, so the best entry of a column is its minimum
(marked ``*``). The terminal tables fit 100 columns.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pam_gym.evaluation.metrics import UNITS
from pam_experiment.suite import PLANTS, ROBUSTNESS_GROUPS, SIGNALS

__all__ = ["TABLE_COLUMNS", "PAPER_TABLE4", "PAPER_ORDER", "format_number", "main_rows", "best_marks",
           "format_main_table", "robustness_summary", "format_robustness_table", "ordering_verdicts",
           "format_ordering", "paper_ratios", "benchmark_document", "write_tables"]

#: (metric, short header, unit) of the main table; step metrics only exist on the trapezoid.
TABLE_COLUMNS = (("itae", "ITAE", "mm s^2"), ("ise", "ISE", "mm^2 s"), ("iae", "IAE", "mm s"),
                 ("rms_error_mm", "RMS e", "mm"), ("max_error_mm", "max e", "mm"),
                 ("settling_time", "settle", "s"), ("overshoot_percent", "o.s.", "%"),
                 ("rms_action", "effort", "mm^2"), ("action_variation_per_second", "chatter", "mm^2/s"),
                 ("saturation_fraction", "sat.", "%"))
#: The paper's Table 4 (units not given; its ISE exceeds its IAE, so they are mixed: docs/model.md).
PAPER_TABLE4 = {"PID-DNN": {"itae": 0.01158, "ise": 8.1803e-2, "iae": 1.615e-3},
                "SMC": {"itae": 0.8926, "ise": 0.5619, "iae": 0.7108},
                "PSO-PID": {"itae": 0.9744, "ise": 0.8792, "iae": 0.9601}}
#: The ordering the paper claims on ITAE, ISE and IAE, best first ("optimal PID" is the PSO-PID).
PAPER_ORDER = ("PID-DNN", "SMC", "PSO-PID")
_ORDER_METRICS = ("itae", "ise", "iae")
_POLICY_WIDTH = 13


def format_number(value: float | None, width: int = 6) -> str:
    """A number in at most ``width`` characters, 3 significant digits where they fit; ``-`` for none."""
    if value is None or not math.isfinite(value):
        return "-"
    a = abs(value)
    if a == 0:
        return "0"
    for text in (f"{value:.3f}" if a < 1 else "", f"{value:.2f}" if 1 <= a < 10 else "",
                 f"{value:.1f}" if 10 <= a < 100 else "", f"{value:.0f}" if a >= 100 else ""):
        if text and len(text) <= width and (a >= 0.01 or a < 1e-12):
            return text
    return f"{value:.0e}".replace("e-0", "e-").replace("e+0", "e+")


def _shown(row: dict[str, Any], metric: str) -> float | None:
    value = row.get(metric)
    if value is None or not math.isfinite(value):
        return None
    return 100.0 * value if metric == "saturation_fraction" else value


def main_rows(rows: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The rows of the main scenarios (no robustness group), by scenario, in suite order."""
    out: dict[str, list[dict[str, Any]]] = {}
    for plant in PLANTS:
        for signal in SIGNALS:
            name = f"{signal}, {plant}"
            picked = [r for r in rows if r["scenario"] == name]
            if picked:
                out[name] = picked
    return out


def best_marks(rows: Sequence[dict[str, Any]], metrics: Sequence[str]) -> dict[str, set[str]]:
    """metric -> the policies holding its minimum among ``rows`` (ties share it)."""
    marks = {}
    for metric in metrics:
        values = {r["policy"]: _shown(r, metric) for r in rows}
        finite = [v for v in values.values() if v is not None]
        marks[metric] = {p for p, v in values.items() if finite and v is not None and v == min(finite)}
    return marks


def _header(first: list[tuple[str, int]], columns: Sequence[tuple[str, str]]) -> list[str]:
    names = "".join(text.ljust(w) for text, w in first) + "".join(f"{h:>7} " for h, _ in columns)
    units = "".join(" " * w for _, w in first) + "".join(f"{u:>7} " for _, u in columns)
    return [names.rstrip(), units.rstrip()]


def _cells(values: Sequence[float | None], marked: Sequence[bool]) -> str:
    return "".join(f"{format_number(v):>6}{'*' if m else ' '} " for v, m in zip(values, marked))


def format_main_table(rows: Sequence[dict[str, Any]], order: Sequence[str]) -> str:
    """The Table 4-like comparison, one block per scenario, best of each column marked ``*``."""
    metrics = [m for m, _, _ in TABLE_COLUMNS]
    lines = ["Controller comparison (metrics after the warm-up; * best of the column in its scenario;",
             "errors in mm are also % of the 100 mm stroke; sat. = time at the valve limit)"]
    lines += _header([("policy", _POLICY_WIDTH + 1)], [(h, u) for _, h, u in TABLE_COLUMNS])
    for scenario, picked in main_rows(rows).items():
        picked = sorted(picked, key=lambda r: order.index(r["policy"]) if r["policy"] in order else len(order))
        lines.append(f"-- {scenario}" + (" (infeasible: beyond the valve's speed)" if scenario.startswith("stress")
                                         else ""))
        marks = best_marks(picked, metrics)
        for r in picked:
            values = [_shown(r, m) for m in metrics]
            lines.append(f"{r['policy'][:_POLICY_WIDTH]:<{_POLICY_WIDTH + 1}}"
                         + _cells(values, [r["policy"] in marks[m] for m in metrics]).rstrip())
    return "\n".join(lines)


# ------------------------------------------------------------------ robustness
_ROBUST_METRICS = ("itae", "rms_error_mm", "max_error_mm", "action_variation_per_second", "saturation_fraction")


def robustness_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per policy and robustness group: mean, standard deviation and worst (largest) of each
    metric over the seeds, and the values themselves (for box plots)."""
    out = []
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    for group in ROBUSTNESS_GROUPS:
        for policy in policies:
            picked = [r for r in rows if r["policy"] == policy and r["group"] == group]
            if not picked:
                continue
            entry: dict[str, Any] = {"policy": policy, "group": group, "seeds": [r["seed"] for r in picked]}
            for metric in _ROBUST_METRICS:
                values = np.array([r[metric] for r in picked], dtype=float)
                entry[metric] = {"mean": float(np.mean(values)), "std": float(np.std(values)),
                                 "worst": float(np.max(values)), "values": values.tolist()}
            out.append(entry)
    return out


def format_robustness_table(summary: Sequence[dict[str, Any]], order: Sequence[str]) -> str:
    """Mean, spread (standard deviation) and worst over the seeds, per robustness group."""
    if not summary:
        return "Robustness: no runs"
    seeds = len(summary[0]["seeds"])
    columns = [("ITAE", "mm s^2"), ("+-", "mm s^2"), ("worst", "mm s^2"), ("RMS e", "mm"), ("worst", "mm"),
               ("max e", "mm"), ("chatter", "mm^2/s"), ("sat.", "%")]
    lines = [f"Robustness on the bench plant, sine, {seeds} noise seeds each (mean, standard deviation, worst)"]
    lines += _header([("policy", _POLICY_WIDTH + 1)], columns)
    for group in ROBUSTNESS_GROUPS:
        picked = sorted((s for s in summary if s["group"] == group),
                        key=lambda s: order.index(s["policy"]) if s["policy"] in order else len(order))
        if not picked:
            continue
        lines.append(f"-- {group}" + (" (the controllers' nominal plant)" if group == "mass 5 kg" else ""))
        values = [[s["itae"]["mean"], s["itae"]["std"], s["itae"]["worst"], s["rms_error_mm"]["mean"],
                   s["rms_error_mm"]["worst"], s["max_error_mm"]["worst"], s["action_variation_per_second"]["mean"],
                   100 * s["saturation_fraction"]["mean"]] for s in picked]
        best = [min(col) if j != 1 else None for j, col in enumerate(zip(*values))]  # no "best" spread
        for s, vals in zip(picked, values):
            lines.append(f"{s['policy'][:_POLICY_WIDTH]:<{_POLICY_WIDTH + 1}}"
                         + _cells(vals, [b is not None and v == b for v, b in zip(vals, best)]).rstrip())
    return "\n".join(lines)


# ------------------------------------------------------------------ the paper's claim
def ordering_verdicts(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Whether PID-DNN < SMC < PSO-PID holds on ITAE, ISE and IAE, per main scenario and per
    robustness group (its mean over the seeds): the observed order, best first, and a verdict."""
    cases: list[tuple[str, dict[str, dict[str, float]]]] = []
    for scenario, picked in main_rows(rows).items():
        cases.append((scenario, {r["policy"]: r for r in picked}))
    for s_group in ROBUSTNESS_GROUPS:
        picked = [r for r in rows if r["group"] == s_group]
        if picked:
            means = {p: {m: float(np.mean([r[m] for r in picked if r["policy"] == p])) for m in _ORDER_METRICS}
                     for p in dict.fromkeys(r["policy"] for r in picked)}
            cases.append((f"sine, bench, {s_group} (seed mean)", means))
    verdicts = []
    for case, by_policy in cases:
        if not all(p in by_policy for p in PAPER_ORDER):
            continue
        entry: dict[str, Any] = {"case": case}
        for metric in _ORDER_METRICS:
            values = {p: float(by_policy[p][metric]) for p in PAPER_ORDER}
            observed = sorted(PAPER_ORDER, key=lambda p: values[p])
            entry[metric] = {"values": values, "observed_order": observed,
                             "holds": tuple(observed) == PAPER_ORDER,
                             "piddnn_best": observed[0] == "PID-DNN",
                             "piddnn_beats_pso_pid": values["PID-DNN"] < values["PSO-PID"]}
        verdicts.append(entry)
    return verdicts


def format_ordering(verdicts: Sequence[dict[str, Any]]) -> str:
    """One line per case: the paper's order PID-DNN < SMC < PSO-PID holds or the observed order."""
    if not verdicts:
        return "The paper's ordering: not tested (PID-DNN, SMC or PSO-PID missing)"
    holds = sum(v[m]["holds"] for v in verdicts for m in _ORDER_METRICS)
    total = len(verdicts) * len(_ORDER_METRICS)
    lines = [f"The paper's ordering PID-DNN < SMC < PSO-PID (Table 4): holds in {holds} of {total} "
             "(case, criterion) pairs"]
    for v in verdicts:
        parts = []
        for m in _ORDER_METRICS:
            order = "holds" if v[m]["holds"] else "<".join(_short(p) for p in v[m]["observed_order"])
            parts.append(f"{m.upper()} {order}")
        lines.append(f"  {v['case']:<42}" + "; ".join(parts))
    return "\n".join(lines)


def _short(policy: str) -> str:
    return {"PID-DNN": "DNN", "PSO-PID": "PSO"}.get(policy, policy)


def paper_ratios(rows: Sequence[dict[str, Any]], scenarios: Sequence[str] = ("sine, bench", "trapezoid, bench")
                 ) -> list[dict[str, Any]]:
    """SMC / PID-DNN and PSO-PID / PID-DNN on ITAE, ISE, IAE: the paper's Table 4 and ours."""
    out = []
    for metric in _ORDER_METRICS:
        paper = PAPER_TABLE4
        entry: dict[str, Any] = {"metric": metric,
                                 "paper": {p: paper[p][metric] / paper["PID-DNN"][metric] for p in ("SMC", "PSO-PID")}}
        for scenario in scenarios:
            picked = {r["policy"]: r for r in rows if r["scenario"] == scenario}
            if all(p in picked for p in PAPER_ORDER):
                entry[scenario] = {p: picked[p][metric] / picked["PID-DNN"][metric] for p in ("SMC", "PSO-PID")}
        out.append(entry)
    return out


# ------------------------------------------------------------------ files
def _clean(value: Any) -> Any:
    """JSON-ready: NaN and infinities become None (JSON has none), tuples lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def benchmark_document(run) -> dict[str, Any]:
    """The JSON document of a run: everything measured and how, nothing that depends on the
    machine's speed (timings go to ``timing.json``), so the same seed gives the same bytes."""
    return _clean({
        "format": "pam-gym benchmark", "version": 1, "config": run.config,
        "units": {**UNITS, "saturation_fraction": "- (fraction of the window)"},
        "policies": [{"label": e.label, "dt_s": e.dt, "source": e.source} for e in run.entries],
        "absent": run.absent, "feasibility": run.feasibility,
        "tuning": {f"{c} {p}": {"parameters": run.tuned.parameters(c, p),
                                "cost": run.tuned.documents[(c, p)]["tuning"]["cost"]}
                   for c, p in run.tuned.documents},
        "fair_tuning": run.tuned.manifest().get("fair_tuning"),
        "rows": run.rows, "robustness": robustness_summary(run.rows), "ordering": ordering_verdicts(run.rows),
        "paper_table4": PAPER_TABLE4, "ratios_to_piddnn": paper_ratios(run.rows)})


def write_tables(run, output: Path) -> dict[str, Path]:
    """``table.txt`` (the terminal tables), ``bench.csv`` (one row per policy and scenario) and
    ``bench.json`` (:func:`benchmark_document`) in ``output``."""
    order = [e.label for e in run.entries]
    text = "\n\n".join([format_main_table(run.rows, order),
                        format_robustness_table(robustness_summary(run.rows), order),
                        format_ordering(ordering_verdicts(run.rows))]) + "\n"
    paths = {"table": output / "table.txt", "csv": output / "bench.csv", "json": output / "bench.json"}
    paths["table"].write_text(text)
    columns: list[str] = []
    for row in run.rows:
        columns.extend(k for k in row if k not in columns)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(run.rows)
    paths["csv"].write_text(buffer.getvalue())
    paths["json"].write_text(json.dumps(benchmark_document(run), indent=1) + "\n")
    return paths
