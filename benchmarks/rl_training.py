"""The RL agents against the PSO-tuned PID: the judged table, unseen signals, degradation, learning curves.

For each agent folder (``pam-gym train-rl`` writes ``OUT/best``; default: the
shipped agent) and for the PSO-PID (``controllers/pid_dnn/pretrained/pso_pid_gains.json``)
and the hand-tuned PID (the residual's base), through ``pam_gym.evaluation.run_scenarios``:

* **judged**: the built-in ``sine`` and ``trapezoid`` (80 % of the stroke) on the
  nominal plant and on ``PAMParams.bench()`` at 3, 5 and 7 kg (20 s);
* **unseen**: :func:`controllers.rl.config.unseen_scenarios` (signals neither
  training nor validation used, 30 s);
* **degradation**: the sine and the trapezoid, without retraining, on
  ``PAMParams.paper()`` (no dissipation) and on the bench with 3x the valve lag,
  3x the sensor noise and 2 ms of command delay, at 5 kg.

Reported per scenario and policy: RMS error [mm], action variation per second
(chattering) [mm^2/s], saturation [%]; and each agent's training time and
validation score from its metadata. Writes ``OUT/evaluation.md``,
``OUT/evaluation.json`` and ``OUT/learning_curve.png`` (with matplotlib).
``--quick`` (a smoke test): the shipped agent only, 1 s scenarios, no figure.

    python benchmarks/rl_training.py [--agents DIR ...] [--out results/rl] [--quick] [--curves-only]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from controllers import HAND_TUNED_GAINS, PID
from controllers.pid_dnn import PRETRAINED_DIR as PID_DNN_DIR
from controllers.pid_dnn.controller import read_gains
from controllers.rl import PRETRAINED_DIR, load_agent
from controllers.rl.agent import read_metadata
from controllers.rl.config import CONTROL_PERIOD, judged_scenarios, unseen_scenarios
from pam_gym import PAMParams, Sensing
from pam_gym.evaluation import Scenario, run_scenarios
from pam_gym.extras import MissingExtraError
from pam_gym.plotting import figure

METRICS = (("rms_error_mm", "RMS mm", 1.0, "{:.3f}"), ("action_variation_per_second", "chatter mm^2/s", 1.0,
           "{:.0f}"), ("saturation_fraction", "sat %", 100.0, "{:.1f}"))


def degraded_plant() -> tuple[PAMParams, Sensing]:
    """The bench with 3x the valve lag and sensor noise and two periods of command delay."""
    bench, sensing = PAMParams.bench(), Sensing.bench()
    return (bench.replace(valve_time_constant=3 * bench.valve_time_constant),
            sensing.replace(position_noise=3 * sensing.position_noise, pressure_noise=3 * sensing.pressure_noise,
                            command_delay_periods=2))


def degradation(duration: float) -> list[Scenario]:
    plants = {"printed model": (PAMParams.paper(), Sensing.ideal()), "more lag and noise": degraded_plant()}
    return [Scenario(f"{ref} {label}", ref, params=params, duration=duration, dt=CONTROL_PERIOD, sensing=sensing)
            for ref in ("sine", "trapezoid") for label, (params, sensing) in plants.items()]


def policies(agent_dirs: list[Path]) -> dict:
    gains = read_gains(PID_DNN_DIR / "pso_pid_gains.json", "PID")["parameters"]
    out = {}
    for folder in agent_dirs:
        agent = load_agent(folder)
        out[agent.name if agent.name not in out else f"{agent.name} {folder}"] = agent
    out["PSO-PID"] = PID(**gains)
    out["PID hand-tuned"] = PID(**HAND_TUNED_GAINS)
    return out


def markdown(group: str, names: list[str], figures: dict) -> str:
    header = "| scenario | " + " | ".join(f"{p} {label}" for p in figures for _, label, _, _ in METRICS) + " |"
    lines = [f"### {group}", "", header, "|" + "---|" * (1 + len(figures) * len(METRICS))]
    for name in names:
        cells = [fmt.format(scale * figures[p][name][key]) for p in figures for key, _, scale, fmt in METRICS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_curves(agent_dirs: list[Path], path: Path) -> bool:
    try:
        fig = figure(7, 4, "the learning-curve figure")
    except MissingExtraError as error:
        print(f"no learning-curve figure: {error}", file=sys.stderr)
        return False
    ax = fig.add_subplot()
    for folder in agent_dirs:
        if not (folder / "learning_curve.csv").is_file():
            print(f"{folder} has no learning_curve.csv: left out of the figure", file=sys.stderr)
            continue
        with (folder / "learning_curve.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        meta = read_metadata(folder / "metadata.json")
        ax.plot([float(r["timesteps"]) for r in rows], [float(r["score_mm"]) for r in rows], "o-", label=meta["name"])
    ax.set_xlabel("environment steps (1 ms each)")
    ax.set_ylabel("validation RMS error [mm] (mean of 10 scenarios)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", nargs="+", type=Path, default=[PRETRAINED_DIR], help="agent folders")
    parser.add_argument("--out", type=Path, default=Path("results/rl"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke test: 1 s scenarios, no figure")
    parser.add_argument("--curves-only", action="store_true", help="draw the learning curves, evaluate nothing")
    args = parser.parse_args(argv)
    if args.curves_only:
        return 0 if plot_curves(args.agents, args.out / "learning_curve.png") else 1
    short = 1.0 if args.quick else None
    groups = {"judged": judged_scenarios(short or 20.0), "unseen signals": unseen_scenarios(short or 30.0),
              "degradation (no retraining)": degradation(short or 20.0)}
    runs = policies(args.agents)
    report, data = ["# RL agents against the PSO-PID (control period 1 ms)", ""], {"agents": {}, "groups": {}}
    for folder, (name, agent) in zip(args.agents, runs.items()):
        meta = agent.metadata
        line = (f"* {name}: {meta.get('training_steps')} of {meta.get('total_steps')} steps, trained in "
                f"{meta.get('total_wall_seconds', float('nan')) / 60:.1f} min (best after "
                f"{meta.get('wall_seconds', float('nan')) / 60:.1f} min), validation RMS "
                f"{meta.get('validation_score_mm', float('nan')):.3f} mm, seed {meta.get('seed')} ({folder})")
        report.append(line)
        data["agents"][name] = {k: meta.get(k) for k in ("training_steps", "total_steps", "wall_seconds",
                                                         "total_wall_seconds", "validation_score_mm", "seed")}
    report.append("")
    for group, scenarios in groups.items():
        figures = {}
        for name, policy in runs.items():
            _, results = run_scenarios(policy, scenarios, name=name)
            figures[name] = {s: {k: float(r.metrics[k]) for k, *_ in METRICS} for s, r in results.items()}
        report.append(markdown(group, [s.name for s in scenarios], figures))
        data["groups"][group] = figures
    text = "\n".join(report)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "evaluation.md").write_text(text)
    (args.out / "evaluation.json").write_text(json.dumps(data, indent=1) + "\n")
    if not args.quick and plot_curves(args.agents, args.out / "learning_curve.png"):
        print(f"learning curves: {args.out / 'learning_curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
