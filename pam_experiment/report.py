"""The benchmark's figures (PNG, matplotlib's Agg backend) and ``report.md``.

Figures, named after the paper's: tracking of the trapezoid and the sine
(Figs. 9, 10) on both plants with a zoom on a corner, tracking errors
(Fig. 11), control signals (Fig. 12), PSO convergence of every tuned
controller (Fig. 6), the network's training (Fig. 8), robustness box plots
and the stress case (beyond feasibility).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pam_experiment import results as tables
from pam_experiment.suite import PLANTS, ROBUSTNESS_GROUPS, SIGNALS, WARMUP
from pam_gym.plotting import figure

__all__ = ["COLOURS", "write_report", "draw_figures"]

#: One colour per contestant, the same in every figure; the reference is black and dashed.
COLOURS = {"PID": "#7f7f7f", "PID (Table 2)": "#bcbd22", "PSO-PID": "#1f77b4", "SMC": "#ff7f0e",
           "PID-DNN": "#2ca02c"}
_RL_COLOUR = "#9467bd"
_REFERENCE = {"color": "black", "linestyle": (0, (4, 2)), "linewidth": 2.2, "label": "reference", "zorder": 5}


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
    fig.savefig(path, dpi=100)
    return path


def _zoom_window(signal: str, t: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """A few seconds around the corner a reader wants to see: the end of the trapezoid's first rise,
    the sine's first crest after the warm-up."""
    if signal == "trapezoid":
        corner = SIGNALS["trapezoid"].low_dwell + SIGNALS["trapezoid"].rise_time
        return corner - 1.5, corner + 3.0
    keep = t >= WARMUP
    crest = float(t[keep][np.argmax(reference[keep])])
    return crest - 2.5, crest + 2.5


def _tracking(run, signal: str, path: Path) -> Path:
    labels = [e.label for e in run.entries]
    fig, axes = _figure(len(PLANTS), 2, (11, 7))
    for i, plant in enumerate(PLANTS):
        scenario = f"{signal}, {plant}"
        first = run.recordings[(labels[0], scenario)]
        for j in range(2):
            ax = axes[i, j]
            for label in labels:
                rec = run.recordings[(label, scenario)]
                ax.plot(rec.t, rec.position * 1e3, color=_colour(label), lw=1.3, label=label)
            ax.plot(first.t, first.reference * 1e3, **_REFERENCE)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("position [mm]")
            ax.grid(alpha=0.3)
        lo, hi = _zoom_window(signal, first.t, first.reference)
        lo, hi = max(lo, float(first.t[0])), min(hi, float(first.t[-1]))
        axes[i, 0].axvspan(lo, hi, color="0.85", zorder=0)
        axes[i, 0].set_title(f"{signal}, {plant} plant (shaded: the zoom on the right)")
        keep = (first.t >= lo) & (first.t <= hi)
        axes[i, 1].set_xlim(lo, hi)
        span = first.reference[keep] * 1e3
        # the zoom shows the reference's range there plus the largest deviation, at most 5 mm
        deviation = max(float(np.max(np.abs(run.recordings[(label, scenario)].tracking_error()[keep]))) * 1e3
                        for label in labels)
        margin = min(deviation, 5.0) + 0.3
        axes[i, 1].set_ylim(span.min() - margin, span.max() + margin)
        axes[i, 1].set_title(f"zoom, {plant} plant")
    number = 9 if signal == "trapezoid" else 10
    fig.suptitle(f"Fig. {number}: tracking of the {signal} (true position; cf. the paper's Fig. {number})")
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def _errors(run, path: Path) -> Path:
    labels = [e.label for e in run.entries]
    fig, axes = _figure(2, len(PLANTS), (11, 7))
    for i, signal in enumerate(("trapezoid", "sine")):
        for j, plant in enumerate(PLANTS):
            ax = axes[i, j]
            scenario = f"{signal}, {plant}"
            for label in labels:
                rec = run.recordings[(label, scenario)]
                ax.plot(rec.t, rec.tracking_error() * 1e3, color=_colour(label), lw=1.0, label=label)
            ax.axvspan(0, WARMUP, color="0.9", zorder=0)
            ax.set_title(f"{signal}, {plant} plant (shaded: warm-up, not scored)")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("error r - x [mm] (= % of stroke)")
            ax.grid(alpha=0.3)
            # the start from the stop is off the scale: show the scored window's range
            scored = [np.abs(run.recordings[(label, scenario)].tracking_error()[
                run.recordings[(label, scenario)].t >= WARMUP]).max() * 1e3 for label in labels]
            limit = 1.1 * float(np.max(scored))
            ax.set_ylim(-limit, limit)
    fig.suptitle("Fig. 11: tracking errors (cf. the paper's Fig. 11; the start from the stop is off the scale)")
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def _controls(run, path: Path) -> Path:
    labels = [e.label for e in run.entries]
    fig, axes = _figure(len(labels), 2, (11, 1.7 * len(labels) + 1.0))
    for j, signal in enumerate(("trapezoid", "sine")):
        for i, label in enumerate(labels):
            ax = axes[i, j]
            rec = run.recordings[(label, f"{signal}, bench")]
            limit = float(rec.metadata["valve_limit_mm2"])
            ax.plot(rec.t, rec.action_applied, color=_colour(label), lw=0.6, label=label)
            ax.axhline(limit, color="red", lw=0.8, ls=":")
            ax.axhline(-limit, color="red", lw=0.8, ls=":")
            ax.set_ylim(-1.15 * limit, 1.15 * limit)
            ax.set_ylabel("[mm^2]")
            ax.legend(loc="upper right", fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, j].set_title(f"{signal}, bench plant (dotted: the valve limit)")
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
        ax.set_title(f"tuned on the {plant} plant")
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


def _robustness(run, path: Path) -> Path:
    summary = tables.robustness_summary(run.rows)
    labels = [e.label for e in run.entries]
    groups = [g for g in ROBUSTNESS_GROUPS if any(s["group"] == g for s in summary)]
    panels = (("itae", "ITAE [mm s^2]"), ("max_error_mm", "max error [mm]"),
              ("action_variation_per_second", "action variation [mm^2/s]"))
    fig, axes = _figure(len(panels), 1, (11, 10))
    width = 0.8 / len(labels)
    for ax, (metric, title) in zip(axes[:, 0], panels):
        for k, label in enumerate(labels):
            data = [next((s[metric]["values"] for s in summary if s["group"] == g and s["policy"] == label), [])
                    for g in groups]
            positions = np.arange(len(groups)) + (k - (len(labels) - 1) / 2) * width
            box = ax.boxplot(data, positions=positions, widths=0.9 * width, patch_artist=True, whis=(0, 100),
                             medianprops={"color": "black", "linewidth": 1.5}, showfliers=False)
            for patch in box["boxes"]:
                patch.set_facecolor(_colour(label))
                patch.set_alpha(0.6)
            # the seeds themselves: over noise seeds the spread is often smaller than the box's line
            for x, values in zip(positions, data):
                ax.plot(np.full(len(values), x), values, "o", ms=4, color=_colour(label), mec="black", mew=0.4)
            ax.plot([], [], "o", ms=7, color=_colour(label), mec="black", mew=0.4, label=label)
        for boundary in np.arange(len(groups) - 1) + 0.5:
            ax.axvline(boundary, color="0.8", lw=0.8)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_yscale("log")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3, axis="y", which="both")
    seeds = len(summary[0]["seeds"]) if summary else 0
    fig.suptitle(f"Robustness on the bench plant, sine (the controllers' nominal mass: 5 kg)\n{seeds} noise seeds "
                 "a box; dots: the seeds; whiskers: min and max")
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def _stress(run, path: Path) -> Path:
    labels = [e.label for e in run.entries]
    fig, axes = _figure(2, 1, (11, 7))
    first = run.recordings[(labels[0], "stress, bench")]
    end = 6.0
    for label in labels:
        rec = run.recordings[(label, "stress, bench")]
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
    ratio = next(r["speed_ratio"] for r in run.feasibility if r["signal"] == "stress" and r["plant"] == "bench")
    fig.suptitle(f"Stress: full-stroke sine at 0.5 Hz on the bench plant, {ratio:.1f}x the speed the valve allows "
                 f"(first {end:g} s)")
    _legend_below(fig, axes[0, 0])
    return _save(fig, path)


def draw_figures(run, folder: Path) -> dict[str, Path]:
    """Every figure of the report into ``folder``; name -> path."""
    folder.mkdir(parents=True, exist_ok=True)
    figures = {"fig09": _tracking(run, "trapezoid", folder / "fig09_tracking_trapezoid.png"),
               "fig10": _tracking(run, "sine", folder / "fig10_tracking_sine.png"),
               "fig11": _errors(run, folder / "fig11_tracking_errors.png"),
               "fig12": _controls(run, folder / "fig12_control_signals.png"),
               "fig06": _convergence(run, folder / "fig06_pso_convergence.png"),
               "robustness": _robustness(run, folder / "robustness_boxplots.png"),
               "stress": _stress(run, folder / "stress_0p5hz.png")}
    network = _network(run, folder / "fig08_network_training.png")
    if network is not None:
        figures["fig08"] = network
    return figures


# ------------------------------------------------------------------ report.md
def _markdown_ordering(verdicts: list[dict[str, Any]]) -> list[str]:
    lines = ["| case | ITAE | ISE | IAE |", "|---|---|---|---|"]
    for v in verdicts:
        cells = []
        for m in ("itae", "ise", "iae"):
            if v[m]["holds"]:
                cells.append("holds")
            else:
                cells.append("**fails**: " + " < ".join(v[m]["observed_order"]))
        lines.append(f"| {v['case']} | " + " | ".join(cells) + " |")
    return lines


def _markdown_ratios(ratios: list[dict[str, Any]]) -> list[str]:
    cases = [k for k in ratios[0] if k not in ("metric", "paper")] if ratios else []
    head = "| criterion | paper: SMC / PID-DNN | paper: PSO-PID / PID-DNN | " + " | ".join(
        f"{c}: SMC / PID-DNN | {c}: PSO-PID / PID-DNN" for c in cases) + " |"
    lines = [head, "|" + "---|" * (3 + 2 * len(cases))]
    for r in ratios:
        cells = [f"{r['paper']['SMC']:.3g}", f"{r['paper']['PSO-PID']:.3g}"]
        for c in cases:
            cells += [f"{r[c]['SMC']:.3g}", f"{r[c]['PSO-PID']:.3g}"]
        lines.append(f"| {r['metric'].upper()} | " + " | ".join(cells) + " |")
    return lines


def _ratio_sentence(ratios: list[dict[str, Any]]) -> str:
    """The paper's ratios to the PID-DNN against ours, as one sentence from the numbers."""
    paper = [v for r in ratios for v in r["paper"].values()]
    ours = [v for r in ratios for k, case in r.items() if k not in ("metric", "paper") for v in case.values()]
    if not ours:
        return "No ratios: the PID-DNN, the SMC or the PSO-PID is missing."
    return (f"In the paper the SMC and the optimal PID score {min(paper):.3g} to {max(paper):.3g} times the PID-DNN; "
            f"here, every controller tuned with the same budget and cost on the plant it is judged on, "
            f"{min(ours):.2g} to {max(ours):.2g} times.")


def _markdown_tuning(run) -> list[str]:
    lines = ["| controller | plant | tuned parameters | cost |", "|---|---|---|---|"]
    for (controller, plant), doc in run.tuned.documents.items():
        params = ", ".join(f"{k} {v:.4g}" for k, v in doc["tuning"]["parameters"].items())
        lines.append(f"| {controller} | {plant} | {params} | {doc['tuning']['cost']:.3f} |")
    return lines


def write_report(run, output: Path) -> dict[str, Path]:
    """The figures (``output/figures``) and ``output/report.md``; name -> path."""
    figures = draw_figures(run, output / "figures")
    order = [e.label for e in run.entries]
    verdicts = tables.ordering_verdicts(run.rows)
    fair = run.tuned.manifest().get("fair_tuning") or {}
    holds = sum(v[m]["holds"] for v in verdicts for m in ("itae", "ise", "iae"))
    best = sum(v[m]["piddnn_best"] for v in verdicts for m in ("itae", "ise", "iae"))
    beats = sum(v[m]["piddnn_beats_pso_pid"] for v in verdicts for m in ("itae", "ise", "iae"))
    total = 3 * len(verdicts)
    c = run.config
    rel = {name: path.relative_to(output).as_posix() for name, path in figures.items()}
    lines = [
        "# pam-gym bench: the controller comparison", "",
        f"Command: `pam-gym bench{' --quick' if c['quick'] else ''} --seed {c['seed']}`; {c['duration_s']:g} s a "
        f"scenario at 1 ms control period (the RL agent: its own), metrics after {c['warmup_s']:g} s of warm-up. "
        "What it runs and how to read it: `docs/benchmark.md`.", "",
        "## Contestants", "",
        *[f"* **{e.label}**: {e.source}" for e in run.entries],
        *[f"* **{name}**: absent: {reason}. No numbers are shown for it." for name, reason in run.absent.items()],
        "", "## The comparison (Table 4)", "",
        "Lower is better in every column; `*` marks the best of each column in its scenario. The sine is "
        "5-95 mm at 0.04 Hz, the trapezoid 5-95 mm (rise 4 s, dwell 3 s, fall 12 s, dwell 5 s); settling time "
        "(to 1 mm) and overshoot are those of the trapezoid's first rise; effort is the RMS valve opening, "
        "chatter the mean |d(opening)/dt|, sat. the share of time at the valve limit.", "",
        "```text", tables.format_main_table(run.rows, order), "```", "",
        f"![Fig. 9]({rel['fig09']})", "", f"![Fig. 10]({rel['fig10']})", "", f"![Fig. 11]({rel['fig11']})", "",
        f"![Fig. 12]({rel['fig12']})", "",
        "## The paper's ordering, tested", "",
        f"The paper claims PID-DNN < SMC < optimal (PSO) PID on ITAE, ISE and IAE. Here it holds in **{holds} of "
        f"{total}** (case, criterion) pairs; the PID-DNN is best of the three in {best} of {total} and below the "
        f"PSO-PID (the paper's optimal PID) in {beats} of {total}.", "",
        *_markdown_ordering(verdicts), "",
        "## Beside the paper's Table 4", "",
        "Table 4 (PID-DNN, SMC, optimal PID): ITAE 0.01158, 0.8926, 0.9744; ISE 0.081803, 0.5619, 0.8792; "
        "IAE 0.001615, 0.7108, 0.9601, with no units. Its absolute values cannot be compared with ours: its "
        "ISE exceeds its IAE while its IAE is tiny (mixed units, `docs/model.md`), its time windows are not "
        "given, and its simulated plant, the model as printed, has no damping at all (no linear PID is stable "
        "on it). What can be compared are ratios to the PID-DNN and the ordering:", "",
        *_markdown_ratios(tables.paper_ratios(run.rows)), "",
        _ratio_sentence(tables.paper_ratios(run.rows)), "",
        "## Robustness", "",
        "```text", tables.format_robustness_table(tables.robustness_summary(run.rows), order), "```", "",
        f"![robustness]({rel['robustness']})", "",
        "## Stress: beyond feasibility", "",
        "A full-stroke sine at 0.5 Hz asks for about 9 times the speed the valve can give "
        "(`pam_gym.physics.analysis.check_feasible`); every controller saturates and the table's `stress` rows "
        "show how each degrades.", "", f"![stress]({rel['stress']})", "",
        "## The fair tuning", "",
        f"Every tunable controller: {fair.get('swarm_size')} particles x {fair.get('iterations')} PSO iterations, "
        f"seed {fair.get('seed')}, on the built-in sine (0-80 mm, 0.05 Hz, {fair.get('duration')} s) at "
        f"{fair.get('masses')} kg of the plant it is judged on; cost = mean over those of ITAE [mm s^2] + "
        f"{fair.get('saturation_weight')} x saturation fraction + {fair.get('chattering_weight')} x action "
        "variation [mm^2/s]. Parameters (from `" + str(run.tuned.folder) + "`):", "",
        *_markdown_tuning(run), "", f"![Fig. 6]({rel['fig06']})", ""]
    if "fig08" in rel:
        lines += ["## The network's training", "", f"![Fig. 8]({rel['fig08']})", ""]
    lines += ["## Feasibility of the signals", "", "| signal | plant | feasible | speed / limit |", "|---|---|---|---|",
              *[f"| {r['signal']} | {r['plant']} | {'yes' if r['feasible'] else 'no'} | {r['speed_ratio']:.2f} |"
                for r in run.feasibility if r["plant"] in PLANTS], ""]
    path = output / "report.md"
    path.write_text("\n".join(lines))
    return {"report": path, **{f"figure {k}": v for k, v in figures.items()}}
