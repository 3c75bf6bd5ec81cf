"""The benchmark's statistics, verdicts, tables and files.

Every number comes from the rows the runner measured: one per contestant, case and
episode (the metrics of the harness, or of the compiled rollout that equals it).

* Per contestant and case: the mean over the episodes, its 95 % interval (Student's t on
  n - 1 degrees of freedom, :func:`t_interval`) and the worst episode.
* A comparison "A below B" is the paired difference A - B on the same episodes (same seed,
  plant, reference, noise), its mean and 95 % t interval: it **holds** when the whole
  interval is below 0, **fails** when it is above 0, and is a **tie** otherwise
  (:func:`verdict`).
* The paper's ordering PID-DNN < SMC < PSO-PID holds in a (case, criterion) when its
  three pairs hold, fails when one of them fails, and is a tie otherwise.
* Only judged cases count; the infeasible and oracle cases, and any judged case where
  every verdict contestant spends more than :data:`SATURATED` of the window at the valve
  limit, are reported apart.

Lower is better in every column. The terminal tables fit 100 columns.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import stats

from pam_gym.evaluation.metrics import UNITS

__all__ = ["PAPER_TABLE4", "PAPER_ORDER", "PAPER_CLAIMS", "COMPARISONS", "CRITERIA", "SATURATED", "LEVEL",
           "format_number", "t_interval", "verdict", "case_kinds", "case_statistics", "paired_comparisons",
           "ordering_verdicts", "verdict_counts", "paper_ratios", "format_case_table", "format_comparisons",
           "format_ordering", "benchmark_document", "write_tables"]

#: The paper's Table 4 (units not given; its ISE exceeds its IAE, so they are mixed: docs/model.md).
PAPER_TABLE4 = {"PID-DNN": {"itae": 0.01158, "ise": 8.1803e-2, "iae": 1.615e-3},
                "SMC": {"itae": 0.8926, "ise": 0.5619, "iae": 0.7108},
                "PSO-PID": {"itae": 0.9744, "ise": 0.8792, "iae": 0.9601}}
#: The paper's other figures as issue 25 quotes them: largest error [% of stroke], settling after a ramp [s].
PAPER_CLAIMS = {"max_error_percent_stroke": (2.3, 5.1), "settling_after_ramp_s": 1.4}
#: The ordering the paper claims on ITAE, ISE and IAE, best first ("optimal PID" is the PSO-PID).
PAPER_ORDER = ("PID-DNN", "SMC", "PSO-PID")
#: The paired comparisons "A below B" every judged case reports.
COMPARISONS = (("PID-DNN", "PSO-PID"), ("PID-DNN", "PID+LinFF"), ("PID+LinFF", "PSO-PID"), ("PID-DNN", "SMC"),
               ("SMC", "PSO-PID"))
#: The criteria of the verdicts (the paper's eq. 22) and the other metrics the statistics cover.
CRITERIA = ("itae", "ise", "iae")
STAT_METRICS = (*CRITERIA, "rms_error_mm", "max_error_mm", "max_error_percent_stroke", "action_variation_per_second",
                "saturation_fraction")
#: A judged case where every verdict contestant is at the valve limit more than this share of the window is apart.
SATURATED = 0.25
#: The confidence level of every interval.
LEVEL = 0.95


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


# ------------------------------------------------------------------ statistics
def t_interval(values: Sequence[float], level: float = LEVEL) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``values`` and its Student-t interval at ``level``
    (infinite with fewer than two values, a point where they are all equal)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        raise ValueError("t_interval needs at least one value")
    mean = float(np.mean(x))
    if x.size < 2:
        return mean, -math.inf, math.inf
    half = float(stats.t.ppf(0.5 + level / 2.0, x.size - 1) * np.std(x, ddof=1) / math.sqrt(x.size))
    return mean, mean - half, mean + half


def verdict(low: float, high: float) -> str:
    """"holds" (the difference A - B is below 0 over its whole interval), "fails" (above 0) or "tie"."""
    if high < 0.0:
        return "holds"
    if low > 0.0:
        return "fails"
    return "tie"


def _by(rows: Sequence[dict[str, Any]], case: str, policy: str, metric: str) -> dict[int, float]:
    return {r["seed"]: float(r[metric]) for r in rows if r["case"] == case and r["policy"] == policy
            and r.get(metric) is not None}


def case_kinds(rows: Sequence[dict[str, Any]], verdict_policies: Sequence[str]) -> dict[str, str]:
    """case -> "judged", "infeasible", "oracle" or "saturated" (a judged case where every verdict
    contestant saturates more than :data:`SATURATED` of the window on average)."""
    kinds: dict[str, str] = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        kind = next(r["kind"] for r in rows if r["case"] == case)
        if kind == "judged":
            shares = [np.mean(list(_by(rows, case, p, "saturation_fraction").values()) or [0.0])
                      for p in verdict_policies]
            if shares and min(shares) > SATURATED:
                kind = "saturated"
        kinds[case] = kind
    return kinds


def case_statistics(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per case and contestant: for each metric of ``STAT_METRICS``, n, mean, the 95 % interval and the worst."""
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        for policy in dict.fromkeys(r["policy"] for r in rows if r["case"] == case):
            entry: dict[str, Any] = {"case": case, "policy": policy}
            for metric in STAT_METRICS:
                values = list(_by(rows, case, policy, metric).values())
                if not values:
                    continue
                mean, low, high = t_interval(values)
                entry[metric] = {"n": len(values), "mean": mean, "low": low, "high": high,
                                 "worst": float(np.max(values))}
            out.append(entry)
    return out


def _paired(rows, case: str, a: str, b: str, metric: str) -> dict[str, Any] | None:
    va, vb = _by(rows, case, a, metric), _by(rows, case, b, metric)
    seeds = sorted(set(va) & set(vb))
    if not seeds:
        return None
    diff = [va[s] - vb[s] for s in seeds]
    mean, low, high = t_interval(diff)
    return {"n": len(seeds), "mean_difference": mean, "low": low, "high": high, "verdict": verdict(low, high),
            "mean_a": float(np.mean([va[s] for s in seeds])), "mean_b": float(np.mean([vb[s] for s in seeds]))}


def paired_comparisons(rows: Sequence[dict[str, Any]], kinds: dict[str, str],
                       comparisons: Sequence[tuple[str, str]] = COMPARISONS,
                       metrics: Sequence[str] = (*CRITERIA, "max_error_mm")) -> list[dict[str, Any]]:
    """Every comparison "A below B" on every case and metric: the paired difference's mean and
    interval and its verdict (module docstring); ``kind`` says whether the case counts."""
    out = []
    for case, kind in kinds.items():
        for a, b in comparisons:
            for metric in metrics:
                result = _paired(rows, case, a, b, metric)
                if result is not None:
                    out.append({"case": case, "kind": kind, "a": a, "b": b, "metric": metric, **result})
    return out


def ordering_verdicts(rows: Sequence[dict[str, Any]], kinds: dict[str, str]) -> list[dict[str, Any]]:
    """The paper's ordering PID-DNN < SMC < PSO-PID per case and criterion: the three pairs and the verdict."""
    pairs = ((PAPER_ORDER[0], PAPER_ORDER[1]), (PAPER_ORDER[1], PAPER_ORDER[2]), (PAPER_ORDER[0], PAPER_ORDER[2]))
    out = []
    for case, kind in kinds.items():
        entry: dict[str, Any] = {"case": case, "kind": kind}
        for metric in CRITERIA:
            found = [_paired(rows, case, a, b, metric) for a, b in pairs]
            if any(f is None for f in found):
                break
            words = [f["verdict"] for f in found]
            overall = "fails" if "fails" in words else "holds" if all(w == "holds" for w in words) else "tie"
            entry[metric] = {"verdict": overall,
                             "pairs": [{"a": a, "b": b, **f} for (a, b), f in zip(pairs, found)]}
        else:
            out.append(entry)
    return out


def verdict_counts(items: Sequence[dict[str, Any]]) -> dict[str, int]:
    """holds / fails / tie counts of judged items (each with ``kind`` and ``verdict``)."""
    counts = {"holds": 0, "fails": 0, "tie": 0}
    for item in items:
        if item["kind"] == "judged":
            counts[item["verdict"]] += 1
    return counts


def paper_ratios(statistics: Sequence[dict[str, Any]], kinds: dict[str, str]) -> list[dict[str, Any]]:
    """SMC / PID-DNN and PSO-PID / PID-DNN of the case means on ITAE, ISE, IAE: the paper's Table 4
    and ours, per judged case (their range)."""
    means = {(s["case"], s["policy"]): s for s in statistics}
    out = []
    for metric in CRITERIA:
        paper = {p: PAPER_TABLE4[p][metric] / PAPER_TABLE4["PID-DNN"][metric] for p in ("SMC", "PSO-PID")}
        ours: dict[str, list[float]] = {"SMC": [], "PSO-PID": []}
        for case, kind in kinds.items():
            base = means.get((case, "PID-DNN"))
            if kind != "judged" or base is None:
                continue
            for p in ours:
                if (case, p) in means:
                    ours[p].append(means[(case, p)][metric]["mean"] / base[metric]["mean"])
        out.append({"metric": metric, "paper": paper,
                    "ours": {p: [min(v), max(v)] if v else None for p, v in ours.items()}})
    return out


# ------------------------------------------------------------------ tables
_POLICY_WIDTH = 13
_CASE_COLUMNS = (("itae", "ITAE", "mm s^2"), ("iae", "IAE", "mm s"), ("max_error_percent_stroke", "max e", "%"),
                 ("action_variation_per_second", "chatter", "mm^2/s"), ("saturation_fraction", "sat.", "%"))


def _shown(value: float | None, metric: str) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return 100.0 * value if metric == "saturation_fraction" else value


def format_case_table(statistics: Sequence[dict[str, Any]], kinds: dict[str, str], order: Sequence[str]) -> str:
    """Per case: each contestant's mean +- the interval's half width of ITAE, the worst ITAE, IAE,
    the largest error [% of stroke], chattering and saturation; ``*``: the lowest mean ITAE."""
    head = f"{'policy':<{_POLICY_WIDTH + 1}}{'ITAE':>7} {'+-95%':>7} {'worst':>7} " + "".join(
        f"{h:>7} " for _, h, _ in _CASE_COLUMNS[1:])
    units = f"{'':<{_POLICY_WIDTH + 1}}{'mm s^2':>7} {'':>7} {'mm s^2':>7} " + "".join(
        f"{u:>7} " for _, _, u in _CASE_COLUMNS[1:])
    lines = [f"Per case: mean over the episodes, its {LEVEL:.0%} t interval's half width and the worst episode",
             head.rstrip(), units.rstrip()]
    for case, kind in kinds.items():
        picked = sorted((s for s in statistics if s["case"] == case),
                        key=lambda s: order.index(s["policy"]) if s["policy"] in order else len(order))
        if not picked:
            continue
        n = picked[0]["itae"]["n"]
        note = "" if kind == "judged" else f" [{kind}: reported apart]"
        lines.append(f"-- {case} (n = {n}){note}")
        best = min(s["itae"]["mean"] for s in picked)
        for s in picked:
            it = s["itae"]
            cells = [it["mean"], (it["high"] - it["low"]) / 2.0, it["worst"]]
            cells += [_shown(s[m]["mean"], m) if m in s else None for m, _, _ in _CASE_COLUMNS[1:]]
            mark = "*" if it["mean"] == best else " "
            lines.append(f"{s['policy'][:_POLICY_WIDTH]:<{_POLICY_WIDTH + 1}}"
                         + "".join(f"{format_number(v):>6}{mark if j == 0 else ' '} " for j, v in enumerate(cells))
                         .rstrip())
    return "\n".join(lines)


def format_comparisons(comparisons: Sequence[dict[str, Any]]) -> str:
    """Per comparison and criterion: the counts of holds / fails / tie over the judged cases."""
    lines = [f"Paired comparisons 'A below B' over the judged cases (A - B per episode, {LEVEL:.0%} t interval): "
             "holds/fails/tie"]
    for a, b in dict.fromkeys((c["a"], c["b"]) for c in comparisons):
        parts = []
        for metric in dict.fromkeys(c["metric"] for c in comparisons):
            n = verdict_counts([c for c in comparisons if (c["a"], c["b"], c["metric"]) == (a, b, metric)])
            parts.append(f"{metric.upper().replace('MAX_ERROR_MM', 'max e')} {n['holds']}/{n['fails']}/{n['tie']}")
        lines.append(f"  {a + ' < ' + b:<24}" + "; ".join(parts))
    return "\n".join(lines)


def format_ordering(verdicts: Sequence[dict[str, Any]]) -> str:
    """The paper's ordering over the judged (case, criterion) pairs, and each case's words."""
    if not verdicts:
        return "The paper's ordering: not tested (PID-DNN, SMC or PSO-PID missing)"
    items = [{"kind": v["kind"], "verdict": v[m]["verdict"]} for v in verdicts for m in CRITERIA]
    n = verdict_counts(items)
    total = sum(n.values())
    lines = [f"The paper's ordering PID-DNN < SMC < PSO-PID over {total} judged (case, criterion) pairs:",
             f"  holds {n['holds']}, fails {n['fails']}, tie within the interval {n['tie']}"]
    for v in verdicts:
        note = "" if v["kind"] == "judged" else f"  [{v['kind']}, not counted]"
        lines.append(f"  {v['case']:<36}" + "; ".join(f"{m.upper()} {v[m]['verdict']}" for m in CRITERIA) + note)
    return "\n".join(lines)


# ------------------------------------------------------------------ files
def _clean(value: Any) -> Any:
    """JSON-ready: NaN and infinities become None (JSON has none), tuples lists, numpy scalars floats."""
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def benchmark_document(run) -> dict[str, Any]:
    """The JSON document of a run: everything measured and how, nothing that depends on the
    machine's speed (timings go to ``timing.json``), so the same seed gives the same bytes."""
    return _clean({
        "format": "pam-gym benchmark", "version": 2, "config": run.config, "protocol": run.protocol,
        "statistics_method": f"Student's t interval at {LEVEL:.0%} on n - 1 degrees of freedom; comparisons are "
                             "paired differences on the same episodes; a verdict holds when the interval is below "
                             "0, fails when above, and is a tie otherwise",
        "units": {**UNITS, "saturation_fraction": "- (fraction of the window)", "max_error_percent_stroke": "%"},
        "policies": [{"label": e.label, "dt_s": e.dt, "source": e.source, "role": e.role} for e in run.entries],
        "absent": run.absent, "case_kinds": run.kinds,
        "tuning": {f"{c} {p}": {"parameters": run.tuned.parameters(c, p),
                                "cost": run.tuned.documents[(c, p)]["tuning"]["cost"]}
                   for c, p in run.tuned.documents},
        "fair_tuning": run.tuned.manifest().get("fair_tuning"), "budgets": run.budgets,
        "statistics": run.statistics, "comparisons": run.comparisons, "ordering": run.ordering,
        "paper_measures": run.paper_measures, "paper_table4": PAPER_TABLE4, "paper_claims": PAPER_CLAIMS,
        "ratios_to_piddnn": paper_ratios(run.statistics, run.kinds), "rows": run.rows})


def write_tables(run, output: Path) -> dict[str, Path]:
    """``table.txt`` (the terminal tables), ``bench.csv`` (one row per contestant, case and
    episode) and ``bench.json`` (:func:`benchmark_document`) in ``output``."""
    paths = {"table": output / "table.txt", "csv": output / "bench.csv", "json": output / "bench.json"}
    paths["table"].write_text(run.text + "\n")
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
