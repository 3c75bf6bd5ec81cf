"""The benchmark's figures (PNG, matplotlib's Agg backend) and ``report.md``.

Figures, named after the paper's where they stand for one: PSO convergence of every tuned
controller (Fig. 6), the network's training (Fig. 8), tracking with a zoom on a corner
(Figs. 9, 10), tracking errors one panel per contestant so that none hides another (Fig. 11),
control signals (Fig. 12), and, for the statistics, every judged case's mean ITAE with its
95 % interval and the paired differences behind each verdict; the stress case apart.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pam_experiment import results as tables
from pam_experiment.suite import PLANTS
from pam_gym.plotting import figure

__all__ = ["COLOURS", "write_report", "draw_figures"]

#: One colour per contestant, the same in every figure; the reference is black and dashed.
COLOURS = {"PSO-PID": "#1f77b4", "PID+LinFF": "#d62728", "SMC": "#ff7f0e", "PID-DNN": "#2ca02c",
           "DNN off": "#8c564b", "PID (Table 2)": "#bcbd22"}
_RL_COLOUR = "#9467bd"
#: Samples per point of the long line plots (1 ms samples: a 5 ms line is smooth at a figure's width).
_EVERY = 5
_REFERENCE = {"color": "black", "linestyle": (0, (4, 2)), "linewidth": 1.6, "label": "reference", "zorder": 5}


def _colour(label: str) -> str:
    return COLOURS.get(label, _RL_COLOUR)


def _figure(rows: int, cols: int, size: tuple[float, float]):
    fig = figure(*size, "the benchmark's figures")
    return fig, fig.subplots(rows, cols, squeeze=False)


def _legend_below(fig, ax) -> None:
    """One legend for the whole figure, below the panels (it hides no curve)."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 7), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=90)
    return path


def _recorded(run, case: str) -> list[str]:
    return [e.label for e in run.entries if (e.label, case) in run.recordings]


def _case(run, name: str):
    return next(c for c in run.cases if c.name == name)


def _zoom_window(run, name: str, rec) -> tuple[float, float]:
    """A few seconds around a corner: the end of the trapezoid's first rise after the warm-up,
    the sine's first crest after it."""
    scenario = _case(run, name).episodes[0]
    reference = scenario.reference
    if hasattr(reference, "rise_time"):
        corner = reference.low_dwell + reference.rise_time
        return corner - 1.0, corner + 2.5
    keep = rec.t >= scenario.warmup
    crest = float(rec.t[keep][np.argmax(rec.reference[keep])])
    return crest - 2.0, crest + 2.0


def _tracking(run, names: list[str], number: int, path: Path) -> Path | None:
    names = [n for n in names if _recorded(run, n)]
    if not names:
        return None
    fig, axes = _figure(len(names), 2, (11, 3.4 * len(names) + 0.8))
    for i, name in enumerate(names):
        labels = _recorded(run, name)
        first = run.recordings[(labels[0], name)]
        lo, hi = _zoom_window(run, name, first)
        lo, hi = max(lo, float(first.t[0])), min(hi, float(first.t[-1]))
        keep = (first.t >= lo) & (first.t <= hi)
        for label in labels:
            rec = run.recordings[(label, name)]
            axes[i, 0].plot(rec.t[::_EVERY], rec.position[::_EVERY] * 1e3, color=_colour(label), lw=1.0, label=label)
            axes[i, 1].plot(rec.t[keep], rec.position[keep] * 1e3, color=_colour(label), lw=1.4, label=label)
        axes[i, 0].plot(first.t[::_EVERY], first.reference[::_EVERY] * 1e3, **_REFERENCE)
        axes[i, 1].plot(first.t[keep], first.reference[keep] * 1e3, **_REFERENCE)
        axes[i, 0].axvspan(lo, hi, color="0.85", zorder=0)
        axes[i, 0].set_title(f"{name}, first episode (shaded: the zoom)")
        axes[i, 1].set_title("zoom (true position)")
        for ax in axes[i]:
            ax.set_xlabel("time [s]")
            ax.set_ylabel("position [mm]")
            ax.grid(alpha=0.3)
    fig.suptitle(f"Fig. {number}: tracking (cf. the paper's Fig. {number}); the errors are in Fig. 11")
    _legend_below(fig, axes[0, 1])
    return _save(fig, path)


def _errors(run, names: list[str], path: Path, title: str = "Fig. 11") -> Path | None:
    """Tracking error, one row per contestant and one column per case, each column on one scale."""
    names = [n for n in names if _recorded(run, n)]
    if not names:
        return None
    labels = [e.label for e in run.entries if any((e.label, n) in run.recordings for n in names)]
    fig, axes = _figure(len(labels), len(names), (11, 1.35 * len(labels) + 1.2))
    for j, name in enumerate(names):
        warmup = _case(run, name).episodes[0].warmup
        limit = 0.0
        for label in labels:
            rec = run.recordings.get((label, name))
            if rec is not None:
                limit = max(limit, float(np.max(np.abs(rec.tracking_error()[rec.t >= warmup]))) * 1e3)
        for i, label in enumerate(labels):
            ax = axes[i, j]
            rec = run.recordings.get((label, name))
            if rec is not None:
                keep = rec.t >= warmup
                ax.plot(rec.t[keep][::_EVERY], rec.tracking_error()[keep][::_EVERY] * 1e3, color=_colour(label),
                        lw=0.7)
            ax.axhline(0.0, color="black", lw=0.5)
            ax.set_ylim(-1.05 * limit, 1.05 * limit)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{label}\n[mm]", fontsize=8)
        axes[0, j].set_title(f"{name}", fontsize=9)
        axes[-1, j].set_xlabel("time [s] (the scored window)")
    fig.suptitle(f"{title}: tracking error r - x [mm] (= % of the 100 mm stroke), one row per contestant, "
                 "one scale per column")
    fig.tight_layout()
    return _save(fig, path)


def _controls(run, names: list[str], path: Path) -> Path | None:
    names = [n for n in names if _recorded(run, n)]
    if not names:
        return None
    labels = [e.label for e in run.entries if any((e.label, n) in run.recordings for n in names)]
    fig, axes = _figure(len(labels), len(names), (11, 1.35 * len(labels) + 1.2))
    for j, name in enumerate(names):
        for i, label in enumerate(labels):
            ax = axes[i, j]
            rec = run.recordings.get((label, name))
            if rec is None:
                continue
            limit = rec.valve_limit
            ax.plot(rec.t, rec.action_applied, color=_colour(label), lw=0.5)
            for sign in (1, -1):
                ax.axhline(sign * limit, color="red", lw=0.8, ls=":")
            ax.set_ylim(-1.15 * limit, 1.15 * limit)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(f"{label}\n[mm^2]", fontsize=8)
        axes[0, j].set_title(f"{name} (dotted: the valve limit)", fontsize=9)
        axes[-1, j].set_xlabel("time [s]")
    fig.suptitle("Fig. 12: control signals, applied valve opening (cf. the paper's Fig. 12)")
    fig.tight_layout()
    return _save(fig, path)


def _convergence(run, path: Path) -> Path:
    histories = run.tuned.histories()
    fig, axes = _figure(1, len(PLANTS), (11, 4.2))
    for j, plant in enumerate(PLANTS):
        ax = axes[0, j]
        for (controller, where), history in histories.items():
            if where != plant:
                continue
            ax.plot(history.iteration, history.best, color=_colour(controller), lw=1.8, label=f"{controller} best")
            ax.plot(history.iteration, history.mean, color=_colour(controller), lw=0.9, ls=":",
                    label=f"{controller} swarm mean")
        ax.set_yscale("log")
        ax.set_xlabel("PSO iteration")
        ax.set_ylabel("cost (ITAE [mm s^2] + penalties)")
        ax.set_title(f"tuned on the {plant} plant's tuning set")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 6: PSO convergence of every tuned controller, same budget and cost (cf. the paper's Fig. 6)")
    fig.tight_layout()
    return _save(fig, path)


def _network(run, path: Path) -> Path | None:
    history = run.tuned.network_history()
    if history is None:
        return None
    fig, axes = _figure(1, 2, (11, 4.0))
    epochs = np.array(history["epochs"])
    ax = axes[0, 0]
    ax.plot(epochs, history["train_mse_scaled"], label="training blocks")
    ax.plot(epochs, history["validation_mse_scaled"], label="validation blocks", ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean squared error (scaled output, -)")
    ax.set_title("inverse model error")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    ax = axes[0, 1]
    ax.plot(epochs, np.array(history["parameters"]), lw=0.7)
    ax.set_xlabel("epoch")
    ax.set_ylabel("weight or bias (-)")
    ax.set_title(f"the {history['inputs']}-{history['hidden']}-1 network's {len(history['parameters'][0])} "
                 "weights and biases")
    ax.grid(alpha=0.3)
    fig.suptitle("Fig. 8: training of the PID-DNN's network (cf. the paper's Fig. 8)")
    fig.tight_layout()
    return _save(fig, path)


def _intervals(run, path: Path) -> Path | None:
    """Every case, one panel per plant: each contestant's mean ITAE (dot) with its 95 % interval
    (bar) and worst episode (cross), the contestants side by side within a case's row."""
    cases = list(run.kinds)
    if not cases:
        return None
    labels = [e.label for e in run.entries]
    plants = [p for p in PLANTS if any(_case(run, c).plant == p for c in cases)]
    rows = max(sum(_case(run, c).plant == p for c in cases) for p in plants)
    fig, axes = _figure(1, len(plants), (11, 0.45 * rows + 1.6))
    stats_of = {(s["case"], s["policy"]): s["itae"] for s in run.statistics}
    offsets = (np.arange(len(labels)) - (len(labels) - 1) / 2) * 0.8 / len(labels)
    for j, plant in enumerate(plants):
        ax = axes[0, j]
        mine = [c for c in cases if _case(run, c).plant == plant]
        for y, case in enumerate(mine):
            for k, label in enumerate(labels):
                it = stats_of.get((case, label))
                if it is None:
                    continue
                low = it["low"] if it["low"] is not None and math.isfinite(it["low"]) else it["mean"]
                high = it["high"] if it["high"] is not None and math.isfinite(it["high"]) else it["mean"]
                yy = y + offsets[k]
                # a log axis cannot show an interval reaching 0: clipped at a tenth of the mean
                ax.plot([max(low, 0.1 * it["mean"]), high], [yy, yy], color=_colour(label), lw=2.0,
                        solid_capstyle="butt")
                ax.plot([it["mean"]], [yy], "o", color=_colour(label), ms=2.5,
                        label=label if y == 0 else None)
                ax.plot([it["worst"]], [yy], "x", color=_colour(label), ms=3)
        names = [c + ("" if run.kinds[c] == "judged" else f" [{run.kinds[c]}]") for c in mine]
        ax.set_yticks(range(len(mine)), names, fontsize=7)
        ax.set_ylim(len(mine) - 0.5, -0.5)
        ax.set_xscale("log")
        ax.set_xlabel("ITAE [mm s^2]")
        ax.set_title(f"{plant} plant", fontsize=9)
        ax.grid(alpha=0.3, axis="x", which="both")
    fig.suptitle("ITAE per case: mean (dot), 95 % t interval (bar, clipped at a tenth of the mean), worst episode "
                 "(x); log scale", fontsize=10)
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def _paired(run, path: Path) -> Path | None:
    """Each comparison's paired difference A - B per judged case, relative to B's mean, with its interval."""
    items = [c for c in run.comparisons if c["metric"] == "itae" and c["kind"] == "judged"]
    pairs = list(dict.fromkeys((c["a"], c["b"]) for c in items))
    if not pairs:
        return None
    cases = list(dict.fromkeys(c["case"] for c in items))
    fig, axes = _figure(1, len(pairs), (11, 0.32 * len(cases) + 1.8))
    for j, (a, b) in enumerate(pairs):
        ax = axes[0, j]
        for y, case in enumerate(cases):
            c = next((c for c in items if (c["a"], c["b"], c["case"]) == (a, b, case)), None)
            if c is None or not c["mean_b"]:
                continue
            scale = 100.0 / abs(c["mean_b"])
            colour = {"holds": "#2ca02c", "fails": "#d62728", "tie": "0.5"}[c["verdict"]]
            low = c["low"] if math.isfinite(c["low"]) else c["mean_difference"]
            high = c["high"] if math.isfinite(c["high"]) else c["mean_difference"]
            ax.plot([low * scale, high * scale], [y, y], color=colour, lw=2.5)
            ax.plot([c["mean_difference"] * scale], [y], "o", color=colour, ms=3)
        ax.axvline(0.0, color="black", lw=0.8)
        ax.set_yticks(range(len(cases)), cases if j == 0 else [""] * len(cases), fontsize=7)
        ax.invert_yaxis()
        ax.set_title(f"{a} - {b}", fontsize=8)
        ax.set_xlabel("[% of B's mean]", fontsize=7)
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle("Paired ITAE differences A - B on the same episodes [% of B's mean], 95 % t interval: green holds "
                 "(A below B), red fails, grey tie", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _stress(run, name: str, path: Path) -> Path | None:
    labels = _recorded(run, name)
    if not labels:
        return None
    fig, axes = _figure(2, 1, (11, 7))
    first = run.recordings[(labels[0], name)]
    end = 6.0
    for label in labels:
        rec = run.recordings[(label, name)]
        keep = rec.t <= end
        axes[0, 0].plot(rec.t[keep], rec.position[keep] * 1e3, color=_colour(label), lw=1.2, label=label)
        axes[1, 0].plot(rec.t[keep], rec.action_applied[keep], color=_colour(label), lw=0.8, label=label)
    keep = first.t <= end
    axes[0, 0].plot(first.t[keep], first.reference[keep] * 1e3, **_REFERENCE)
    axes[0, 0].set_ylabel("position [mm]")
    axes[1, 0].set_ylabel("valve opening [mm^2]")
    for ax in axes[:, 0]:
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    ratio = _case(run, name).feasibility[0]["speed_ratio"]
    fig.suptitle(f"Stress (apart): full-stroke sine at 0.5 Hz, {ratio:.1f}x the speed the valve allows "
                 f"(first {end:g} s)")
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def draw_figures(run, folder: Path) -> dict[str, Path]:
    """Every figure of the report into ``folder``; name -> path (figures without data are left out)."""
    folder.mkdir(parents=True, exist_ok=True)
    bench = ["sine, bench, 5.5 kg", "trapezoid, bench, 5.5 kg", "random, bench, 5.5 kg"]
    figures = {"fig06": _convergence(run, folder / "fig06_pso_convergence.png"),
               "fig08": _network(run, folder / "fig08_network_training.png"),
               "fig09": _tracking(run, ["trapezoid, bench, 5.5 kg", "trapezoid, default, 5.5 kg"], 9,
                                  folder / "fig09_tracking_trapezoid.png"),
               "fig10": _tracking(run, ["sine, bench, 5.5 kg", "random, bench, 5.5 kg"], 10,
                                  folder / "fig10_tracking_sine.png"),
               "fig11": _errors(run, bench, folder / "fig11_tracking_errors.png"),
               "fig12": _controls(run, bench, folder / "fig12_control_signals.png"),
               "intervals": _intervals(run, folder / "itae_intervals.png"),
               "paired": _paired(run, folder / "paired_differences.png"),
               "disturbance": _errors(run, ["step push, bench, 5.5 kg", "rehabilitation, bench, 5.5 kg"],
                                      folder / "disturbance_errors.png", "Disturbances"),
               "stress": _stress(run, "stress, bench, 5.5 kg", folder / "stress_0p5hz.png")}
    return {k: v for k, v in figures.items() if v is not None}


# ------------------------------------------------------------------ report.md
def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def _number(value: float | None) -> str:
    return tables.format_number(value, 8)


def _markdown_protocol(run) -> list[str]:
    p = run.protocol
    tuning, judged = p["tuning"], p["judged"]
    lines = ["| | tuning set | judged set |", "|---|---|---|",
             f"| masses [kg] | {', '.join(f'{m:g}' for m in tuning['masses_kg'])} | "
             f"{', '.join(f'{m:g}' for m in judged['masses_kg'])} |",
             f"| references | built-in {', '.join(tuning['reference_names'])} | "
             + "; ".join(f"`{r}`" for r in judged["references"] if not r.startswith("MultiSine")) +
             f"; {sum(r.startswith('MultiSine') for r in judged['references'])} random draws |",
             f"| plant variations | {tuning['plant_variations']} | "
             + ", ".join(f"{k} x{lo:g}-{hi:g}" for k, (lo, hi) in judged["plant_variations"].items()) + " |",
             f"| seeds | {', '.join(map(str, tuning['seeds']))} | {judged['seeds'][0]}-{judged['seeds'][-1]} "
             f"({judged['episodes_per_case']} episodes a case) |"]
    return lines


def _markdown_ordering(run) -> list[str]:
    rows = []
    for v in run.ordering:
        cells = []
        for m in tables.CRITERIA:
            word = v[m]["verdict"]
            cells.append(f"**{word}**" if word == "fails" else word)
        rows.append([v["case"] + ("" if v["kind"] == "judged" else f" ({v['kind']}, not counted)"), *cells])
    return _table(["case", "ITAE", "ISE", "IAE"], rows)


def _markdown_comparisons(run) -> list[str]:
    rows = []
    for a, b in dict.fromkeys((c["a"], c["b"]) for c in run.comparisons):
        cells = []
        for m in (*tables.CRITERIA, "max_error_mm"):
            n = tables.verdict_counts([c for c in run.comparisons if (c["a"], c["b"], c["metric"]) == (a, b, m)])
            cells.append(f"{n['holds']} / {n['fails']} / {n['tie']}")
        rows.append([f"{a} below {b}", *cells])
    return _table(["comparison (holds / fails / tie)", "ITAE", "ISE", "IAE", "max error"], rows)


def _markdown_paper(run) -> list[str]:
    m = run.paper_measures
    labels = [e.label for e in run.entries]
    lo, hi = tables.PAPER_CLAIMS["max_error_percent_stroke"]
    rows = []
    for where, per in m["max_error_percent_stroke"].items():
        rows.append([where, *(f"{per[label]['mean']:.2f} ({per[label]['worst']:.2f})" if label in per else "-"
                              for label in labels)])
    lines = [f"Largest error [% of the stroke], mean over the judged cases of the case means (worst episode); "
             f"the paper: {lo:g} % and {hi:g} %:", "", *_table(["reference, plant", *labels], rows), ""]
    rows = []
    for name, per in m["settling_after_ramp_s"].items():
        rows.append([name, *(_number(per[label]["mean"]) + (f" ({per[label]['never_settled']} never)"
                                                               if per[label]["never_settled"] else "")
                              if label in per else "-" for label in labels)])
    lines += [f"Settling time to 1 mm after the END of each ramp [s], mean over the ramps of the first episode "
              f"(\"never\": ramps after which the error did not stay within 1 mm before the next ramp); the "
              f"paper: {tables.PAPER_CLAIMS['settling_after_ramp_s']:g} s:", "",
              *_table(["case", *labels], rows), ""]
    rows = []
    for name, per in m.get("disturbance_rejection", {}).items():
        for label, steps in per.items():
            cells = []
            for step in steps.values():
                peak, rec = step["peak_mm"], step["recovery_s"]
                cells.append(f"{_number(peak['mean'])} [{_number(peak['low'])}, {_number(peak['high'])}]")
                cells.append("-" if rec is None else f"{_number(rec['mean'])} [{_number(rec['low'])}, "
                             f"{_number(rec['high'])}]" + (f" ({step['not_recovered']} never)"
                                                          if step["not_recovered"] else ""))
            rows.append([name, label, *cells])
    if rows:
        lines += ["Disturbance rejection, the step push (+20 N, then removed; `bench.json` has the times): peak "
                  "deviation [mm] and recovery time to 1 mm [s] after each step, mean [95 % interval] over the "
                  "episodes:", "",
                  *_table(["case", "contestant", "peak after the push", "recovery", "peak after the release",
                           "recovery"], rows), ""]
    rows = []
    for r in tables.paper_ratios(run.statistics, run.kinds):
        cells = [f"{r['paper']['SMC']:.3g}", f"{r['paper']['PSO-PID']:.3g}"]
        for p in ("SMC", "PSO-PID"):
            span = r["ours"][p]
            cells.append("-" if span is None else f"{span[0]:.2g} to {span[1]:.2g}")
        rows.append([r["metric"].upper(), *cells])
    lines += ["Table 4 as ratios to the PID-DNN (its absolute values have mixed, unstated units), ours over the "
              "judged cases:", "",
              *_table(["criterion", "paper SMC / PID-DNN", "paper PSO-PID / PID-DNN", "ours SMC / PID-DNN",
                       "ours PSO-PID / PID-DNN"], rows)]
    return lines


def _markdown_budgets(run) -> list[str]:
    b = run.budgets
    pso = b["pso_plant_steps"]
    lines = [f"Each PSO tuning simulated {min(pso.values()):,} to {max(pso.values()):,} plant steps "
             "(evaluations x tuning scenarios x steps)."]
    rl = b.get("rl")
    if rl and rl.get("training_steps"):
        lines.append(f"The {rl['label']} agent's shipped checkpoint saw {rl['training_steps']:,} plant steps "
                     f"(of {rl['planned_steps']:,} planned): about 1/{rl['pso_steps_per_rl_step']:.0f} of one "
                     "PSO tuning. It is under-trained by that factor against the tuned rows, and it is a +-2 mm^2 "
                     "correction on a hand-picked PID: read its row as context, not as a peer.")
    return lines


def _markdown_tuning(run) -> list[str]:
    rows = [[c, p, ", ".join(f"{k} {v:.4g}" for k, v in doc["tuning"]["parameters"].items()),
             f"{doc['tuning']['cost']:.3f}"] for (c, p), doc in run.tuned.documents.items()]
    return _table(["controller", "plant", "tuned parameters", "cost"], rows)


def write_report(run, output: Path) -> dict[str, Path]:
    """The figures (``output/figures``) and ``output/report.md``; name -> path."""
    figures = draw_figures(run, output / "figures")
    rel = {name: path.relative_to(output).as_posix() for name, path in figures.items()}
    fair = run.tuned.manifest().get("fair_tuning") or {}
    items = [{"kind": v["kind"], "verdict": v[m]["verdict"]} for v in run.ordering for m in tables.CRITERIA]
    n = tables.verdict_counts(items)
    c = run.config

    def figure(name: str) -> list[str]:
        return [f"![{name}]({rel[name]})", ""] if name in rel else []

    lines = [
        "# pam-gym bench: the controller comparison", "",
        f"Command: `pam-gym bench{' --quick' if c['quick'] else ''} --seed {c['seed']}`; {c['duration_s']:g} s "
        f"episodes at 1 ms, {c['episodes_per_case']} a case. What it runs and how to read it: `docs/benchmark.md`.",
        "", "## Protocol", "",
        "Tuning and judged sets share no mass, reference, plant or seed (`bench.json`: `protocol`). Periodic "
        "references are scored over whole periods. Reported apart and not counted: "
        + "; ".join(f"{a['case']} ({a['kind']})" for a in run.protocol["apart"]) + ".", "",
        *_markdown_protocol(run), "",
        "## Contestants", "",
        *[f"* **{e.label}** ({'verdict' if e.role == 'verdict' else 'report only'}): {e.source}"
          for e in run.entries],
        *[f"* **{name}**: absent: {reason}." for name, reason in run.absent.items()],
        "", "## Per case", "",
        "```text", tables.format_case_table(run.statistics, run.kinds, [e.label for e in run.entries]), "```", "",
        *figure("intervals"),
        "## Comparisons", "", tables.format_comparisons(run.comparisons).splitlines()[0] + ":", "",
        *_markdown_comparisons(run), "", *figure("paired"),
        "## The paper's ordering, tested", "",
        f"PID-DNN < SMC < PSO-PID on ITAE, ISE and IAE over {sum(n.values())} judged (case, criterion) pairs: "
        f"**holds {n['holds']}, fails {n['fails']}, tie within the interval {n['tie']}**.", "",
        *_markdown_ordering(run), "",
        "## The paper's measures beside ours", "", *_markdown_paper(run), "",
        "## Budgets", "", *_markdown_budgets(run), "",
        "## Figures", "", *figure("fig09"), *figure("fig10"), *figure("fig11"), *figure("disturbance"),
        *figure("fig12"), *figure("stress"),
        "## The fair tuning", "",
        f"Every tuned controller: {fair.get('swarm_size')} particles x {fair.get('iterations')} PSO iterations, "
        f"seed {fair.get('seed')}, on the tuning set of the plant it is judged on; cost = mean of ITAE [mm s^2] + "
        f"{fair.get('saturation_weight')} x saturation fraction + {fair.get('chattering_weight')} x action "
        f"variation [mm^2/s]. Parameters (from `{run.tuned.folder}`):", "",
        *_markdown_tuning(run), "", *figure("fig06"), *figure("fig08")]
    path = output / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return {"report": path, **{f"figure {k}": v for k, v in figures.items()}}
