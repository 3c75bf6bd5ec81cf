"""Run the suite: every policy on every scenario through the harness, with a progress bar.

One :func:`pam_gym.evaluation.run_scenarios` call runs every contestant that
shares a control period on every scenario (main signals and the stress sine on
both plants, every robustness variation and seed on the bench plant) as one
batched native vector environment, each contestant on its own members
(:class:`PolicyBank`). The same seed gives the same numbers bit for bit.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pam_gym.evaluation import run_scenarios
from pam_gym.progress import ProgressBar
from pam_experiment import results as tables
from pam_experiment.suite import (DURATION, PLANTS, QUICK_DURATION, PolicyEntry, main_scenarios,
                                         policy_entries, rl_entry, robustness_scenarios, scenario_group,
                                         signal_feasibility)
from pam_experiment.tuning import FairTuning, TunedSet, retune, ship

__all__ = ["BenchmarkRun", "PolicyBank", "run_benchmark", "evaluate_entries", "DEFAULT_OUTPUT"]

DEFAULT_OUTPUT = Path("results/bench")
#: The PSO budget of ``--retune --quick`` (a smoke run of the tuning, not for shipping).
QUICK_TUNING = FairTuning(swarm_size=4, iterations=2, duration=3.0)


@dataclass
class BenchmarkRun:
    """Everything one run measured: the rows, the recordings of the main scenarios, the
    contestants, the absent ones with why, the feasibility checks and the tuned set used."""

    rows: list[dict[str, Any]]
    recordings: dict[tuple[str, str], Any]
    entries: list[PolicyEntry]
    absent: dict[str, str]
    feasibility: list[dict[str, Any]]
    tuned: TunedSet
    config: dict[str, Any]
    seconds: float = 0.0
    files: dict[str, Path] = field(default_factory=dict)


class PolicyBank:
    """Several policies side by side on one vector environment: each gets its own slice of
    the members (its observations, its episode starts) and the bank stacks their actions.

    With every contestant and scenario in one environment the per-step cost of the
    environment is paid once for all of them. ``on_step(k)`` is called after control step k."""

    def __init__(self, policies: Sequence[Any], sizes: Sequence[int], on_step: Callable[[int], None] | None = None):
        if len(policies) != len(sizes) or any(n < 1 for n in sizes):
            raise ValueError(f"one member count >= 1 per policy, got {list(sizes)} for {len(policies)} policies")
        bounds = np.cumsum([0, *sizes])
        self.policies = list(policies)
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self.on_step = on_step
        self.steps = 0

    def attach(self, env: Any) -> "PolicyBank":
        for policy in self.policies:
            if hasattr(policy, "attach"):
                policy.attach(env)
        return self

    def reset(self) -> None:
        self.steps = 0
        for policy in self.policies:
            if hasattr(policy, "reset"):
                policy.reset()

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.atleast_2d(observation)
        actions = []
        for policy, members in zip(self.policies, self.slices):
            starts = None if episode_start is None else np.asarray(episode_start)[members]
            action, _ = policy.predict(obs[members], state=None, episode_start=starts, deterministic=deterministic)
            actions.append(np.reshape(action, (-1, 1)))
        self.steps += 1
        if self.on_step is not None:
            self.on_step(self.steps)
        return np.concatenate(actions).astype(np.float32), state


_SEPARATOR = " | "


def evaluate_entries(entries: list[PolicyEntry], *, duration: float, seed: int, robustness_seeds: tuple[int, ...],
                     progress: Callable[[int, int, str], None] | None = None
                     ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], Any]]:
    """Every entry on every plant's scenarios; (rows, {(policy, main scenario): Recording}).

    Entries that share a control period run as one :class:`PolicyBank` through
    :func:`pam_gym.evaluation.run_scenarios` (one vector environment); the scenario
    names carry the entry's label (``"label | scenario"``) while they run.
    ``progress(done, total, status)``: after each percent of each batch's simulated time."""
    rows, recordings = [], {}
    by_period: dict[float, list[PolicyEntry]] = {}
    for entry in entries:
        by_period.setdefault(entry.dt, []).append(entry)
    total = 100 * len(by_period)
    for batch, (dt, group) in enumerate(by_period.items()):
        labels = f"{len(group)} contestants at {dt * 1e3:g} ms"
        steps = int(round(duration / dt))
        scenarios, policies, sizes = [], [], []
        for entry in group:
            for plant in PLANTS:
                mine = main_scenarios(plant, dt=dt, duration=duration, seed=seed)
                if plant == "bench":
                    mine += robustness_scenarios(seeds=robustness_seeds, dt=dt, duration=duration)
                scenarios += [replace(s, name=entry.label + _SEPARATOR + s.name) for s in mine]
                policies.append(entry.build(plant))
                sizes.append(len(mine))

        def on_step(k: int, labels=labels, steps=steps, dt=dt, batch=batch) -> None:
            percent = k // max(1, steps // 100)
            if progress is not None and k % max(1, steps // 100) == 0 and percent <= 100:
                progress(100 * batch + percent, total, f"{labels}: {k * dt:.1f} of {duration:g} s simulated")

        _, results = run_scenarios(PolicyBank(policies, sizes, on_step), scenarios, name="bench")
        for scenario in scenarios:
            label, name = scenario.name.split(_SEPARATOR)
            signal, plant, robustness = scenario_group(name)
            result = results[scenario.name]
            rows.append({"policy": label, "scenario": name, "signal": signal, "plant": plant, "group": robustness,
                         "seed": scenario.seed, "dt": dt,
                         **{k: float(v) for k, v in result.metrics.items() if np.ndim(v) == 0}})
            if not robustness:
                result.recording.metadata["policy"] = label
                recordings[(label, name)] = result.recording
    return rows, recordings


def run_benchmark(output: str | Path = DEFAULT_OUTPUT, *, quick: bool = False, seed: int = 0, retune_now: bool = False,
                  ship_tuned: bool = False, tuned_folder: str | Path | None = None, include_rl: bool = True,
                  figures: bool = True, progress: bool = True) -> BenchmarkRun:
    """The whole benchmark: (re)tune if asked, run, print the tables, write CSV, JSON and the report.

    Args:
        output: folder for ``bench.csv``, ``bench.json``, ``table.txt``, ``report.md`` and ``figures/``.
        quick: 14 s scenarios and two robustness seeds (and, with ``retune_now``, a tiny PSO budget).
        seed: base seed: the main scenarios use it, the robustness runs ``seed .. seed + 4``.
        retune_now: train the network and PSO-tune every controller afresh into ``output/tuned``.
        ship_tuned: copy the retuned files into the package (only with ``retune_now``).
        tuned_folder: read tuned parameters from here (default: the shipped ones).
        include_rl: look for the shipped RL agent (``controllers.rl``).
        figures: draw the figures (needs matplotlib); the report lists them.
    """
    start = time.perf_counter()
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    duration = QUICK_DURATION if quick else DURATION
    robustness_seeds = tuple(seed + k for k in range(2 if quick else 5))
    feasibility = signal_feasibility(duration)
    if retune_now:
        fair = QUICK_TUNING if quick else FairTuning(seed=seed)
        command = "pam-gym bench --retune" + (" --quick" if quick else "") + f" --seed {seed} --out {output}"
        tuned = retune(output / "tuned", fair, quick=quick, command=command)
        if ship_tuned:
            for path in ship(output / "tuned"):
                print(f"shipped {path}")
    else:
        tuned = TunedSet(tuned_folder) if tuned_folder is not None else TunedSet()
    entries = policy_entries(tuned)
    absent: dict[str, str] = {}
    if include_rl:
        rl, reason = rl_entry()
        if rl is None:
            absent["RL"] = reason
        else:
            entries.append(rl)
    else:
        absent["RL"] = "not requested (--no-rl)"
    with ProgressBar("bench", unit="%") as bar:  # a percent of each batch's simulated time
        rows, recordings = evaluate_entries(entries, duration=duration, seed=seed, robustness_seeds=robustness_seeds,
                                            progress=bar if progress else None)
    config = {"quick": quick, "seed": seed, "duration_s": duration, "warmup_s": main_scenarios("default")[0].warmup,
              "robustness_seeds": list(robustness_seeds), "tuned_folder": str(tuned.folder),
              "retuned": retune_now}
    run = BenchmarkRun(rows=rows, recordings=recordings, entries=entries, absent=absent, feasibility=feasibility,
                       tuned=tuned, config=config)
    print(tables.format_main_table(rows, [e.label for e in entries]))
    print()
    print(tables.format_robustness_table(tables.robustness_summary(rows), [e.label for e in entries]))
    print()
    print(tables.format_ordering(tables.ordering_verdicts(rows)))
    for name, reason in absent.items():
        print(f"{name}: absent, {reason}")
    run.files.update(tables.write_tables(run, output))
    if figures:
        from pam_experiment.report import write_report

        run.files.update(write_report(run, output))
    run.seconds = time.perf_counter() - start
    run.files["timing"] = output / "timing.json"  # apart from bench.json: it depends on the machine
    run.files["timing"].write_text(json.dumps({"seconds": run.seconds, "config": config}, indent=1) + "\n")
    for path in run.files.values():
        print(f"wrote {path}")
    print(f"pam-gym bench: {run.seconds:.0f} s")
    return run
