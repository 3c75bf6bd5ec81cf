"""Run the protocol: every contestant on every episode of every case, then the statistics.

A contestant the compiled rollout runs (:func:`controllers.rollout.rollout`: PID, PID+LinFF,
SMC, PID-DNN) plays all the episodes of one plant in one compiled loop, with the harness's
metrics; any other (the RL agent, a user's policy) runs through
:func:`pam_gym.evaluation.run_scenarios`, every such contestant that shares a control period
in one batched vector environment (:class:`PolicyBank`). The first episode of the figure
cases is recorded through the harness for every contestant (the figures, the settling time
after a ramp). The same seed gives the same numbers bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from controllers.rollout import rollout
from pam_gym.evaluation import run_scenarios
from pam_gym.progress import ProgressBar
from pam_experiment import results as tables
from pam_experiment.suite import (DURATION, EPISODES, FIRST_JUDGED_SEED, JUDGED_MASSES, PLANTS, QUICK_DURATION,
                                  QUICK_EPISODES, TUNING, Case, PolicyEntry, apart_cases,
                                  disturbed_cases, judged_cases,
                                  policy_entries, protocol, rl_entry)
from pam_experiment.tuning import FairTuning, TunedSet, retune, ship

__all__ = ["BenchmarkRun", "PolicyBank", "Trace", "run_benchmark", "evaluate_entries",
           "record_figure_cases",
           "paper_measures", "FIGURE_CASES", "DEFAULT_OUTPUT"]

DEFAULT_OUTPUT = Path("results/bench")
#: The PSO budget of ``--retune --quick`` (a smoke run of the tuning, not for shipping).
QUICK_TUNING = FairTuning(swarm_size=4, iterations=2, duration=3.0)
#: The cases whose first episode every contestant also plays through the harness, recorded (figures, settling).
FIGURE_CASES = ("sine, bench, 5.5 kg", "trapezoid, bench, 5.5 kg", "trapezoid, default, 5.5 kg",
                "random, bench, 5.5 kg", "stress, bench, 5.5 kg", "step push, bench, 5.5 kg",
                "rehabilitation, bench, 5.5 kg")
#: Threads that run compiled rollouts side by side (each rollout is one thread's compiled loop).
ROLLOUT_THREADS = max(1, min(2, os.cpu_count() or 1))
#: The band [m] of the recovery time after a step force (as the settling band).
RECOVERY_BAND = 1e-3


@dataclass
class BenchmarkRun:
    """Everything one run measured: the rows (one per contestant, case and episode), the cases,
    the recordings of the figure cases, the contestants, the absent ones with why, the tuned set
    used, the statistics and verdicts, and the terminal text."""

    rows: list[dict[str, Any]]
    cases: list[Case]
    recordings: dict[tuple[str, str], Any]
    entries: list[PolicyEntry]
    absent: dict[str, str]
    tuned: TunedSet
    config: dict[str, Any]
    protocol: dict[str, Any] = field(default_factory=dict)
    kinds: dict[str, str] = field(default_factory=dict)
    statistics: list[dict[str, Any]] = field(default_factory=list)
    comparisons: list[dict[str, Any]] = field(default_factory=list)
    ordering: list[dict[str, Any]] = field(default_factory=list)
    paper_measures: dict[str, Any] = field(default_factory=dict)
    budgets: dict[str, Any] = field(default_factory=dict)
    text: str = ""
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


def _row(entry: PolicyEntry, case: Case, scenario, metrics: dict[str, Any]) -> dict[str, Any]:
    values = {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}
    values["max_error_percent_stroke"] = 100.0 * values["max_error_mm"] / (1e3 * scenario.params.stroke)
    return {"policy": entry.label, "case": case.name, "kind": case.kind, "signal": case.signal, "plant": case.plant,
            "mass_kg": case.mass, "seed": scenario.seed, "dt": entry.dt, **values}


@dataclass
class Trace:
    """What the figures and the settling times read of one episode: t [s], the reference [m], the
    tracking error r - x [m] and the applied opening [mm^2] (a harness recording's, or the
    compiled rollout's trace, which equals it)."""

    t: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    action_applied: np.ndarray
    valve_limit: float  # [mm^2]

    @property
    def position(self) -> np.ndarray:
        """The true position [m]."""
        return self.reference - self.error

    def tracking_error(self) -> np.ndarray:
        return self.error


def _trace(rec) -> Trace:
    return Trace(rec.t, rec.reference, rec.tracking_error(), rec.action_applied,
                 float(np.max(rec.metadata["valve_limit_mm2"])))


def evaluate_entries(entries: list[PolicyEntry], cases: list[Case], *,
                     progress: Callable[[int, int, str], None] | None = None
                     ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], Trace]]:
    """Every entry on every episode of every case (an entry with ``episodes`` set: the first that
    many of each case); one row each (module docstring: the compiled rollout where it applies, else
    the harness, one vector environment per control period), and the traces of the harness
    entries' first episodes of :data:`FIGURE_CASES` (the compiled ones' come from
    :func:`record_figure_cases`). ``progress(done, total, status)``: after each contestant and plant."""
    rows: list[dict[str, Any]] = []
    by_plant = {plant: [(c, s) for c in cases if c.plant == plant for s in c.episodes] for plant in PLANTS}
    jobs = [(entry, plant, episodes) for entry in entries for plant, episodes in by_plant.items() if episodes]
    harness: list[PolicyEntry] = []
    total, done = len(jobs), 0
    # the compiled rollouts release the GIL: one thread per core runs them side by side
    with ThreadPoolExecutor(max_workers=ROLLOUT_THREADS) as pool:
        futures = [pool.submit(rollout, entry.build(plant), [s for _, s in episodes])
                   for entry, plant, episodes in jobs]
        for (entry, plant, episodes), future in zip(jobs, futures):
            try:
                metrics = future.result()
            except TypeError:  # not a compiled controller: the harness runs it below
                if entry not in harness:
                    harness.append(entry)
                continue
            rows += [_row(entry, c, s, {k: v[i] for k, v in metrics.items()}) for i, (c, s) in enumerate(episodes)]
            done += 1
            if progress is not None:
                progress(done, total, f"{entry.label}, {plant}: {len(episodes)} episodes")
    traces: dict[tuple[str, str], Trace] = {}
    by_period: dict[float, list[PolicyEntry]] = {}
    for entry in harness:
        by_period.setdefault(entry.dt, []).append(entry)
    for dt, group in by_period.items():
        scenarios, owners, policies, sizes = [], [], [], []
        for entry in group:
            for plant in PLANTS:
                mine = [(c, s) for c in cases if c.plant == plant for s in c.episodes[:entry.episodes]]
                if mine:
                    scenarios += [replace(s, name=entry.label + _SEPARATOR + s.name, dt=dt) for _, s in mine]
                    owners += [(entry, c, s) for c, s in mine]
                    policies.append(entry.build(plant))
                    sizes.append(len(mine))
        _, results = run_scenarios(PolicyBank(policies, sizes), scenarios, name="bench")
        for (entry, c, s), scenario in zip(owners, scenarios):
            result = results[scenario.name]
            rows.append(_row(entry, c, s, result.metrics))
            if c.name in FIGURE_CASES and s is c.episodes[0]:
                traces[(entry.label, c.name)] = _trace(result.recording)
        done += sum(1 for entry, _, _ in jobs if entry in group)
        if progress is not None:
            progress(min(done, total), total, f"{len(group)} contestant(s) at {dt * 1e3:g} ms through the harness")
    order = {e.label: k for k, e in enumerate(entries)}
    place = {c.name: k for k, c in enumerate(cases)}
    rows.sort(key=lambda r: (order[r["policy"]], place[r["case"]], r["seed"]))
    return rows, traces


def record_figure_cases(entries: list[PolicyEntry], cases: list[Case], names=FIGURE_CASES
                        ) -> dict[tuple[str, str], Trace]:
    """The first episode of each case in ``names`` for every compiled entry, traced by the rollout:
    {(label, case): Trace} (the others' traces come from :func:`evaluate_entries`)."""
    picked = [c for c in cases if c.name in names]
    traces: dict[tuple[str, str], Trace] = {}
    for entry in entries:
        for plant in PLANTS:
            mine = [c for c in picked if c.plant == plant]
            if not mine:
                continue
            try:
                out = rollout(entry.build(plant), [c.episodes[0] for c in mine], trace=True)
            except TypeError:  # not compiled: evaluate_entries traced it through the harness
                break
            for i, case in enumerate(mine):
                scenario = case.episodes[0]
                t = np.arange(out["error"].shape[1]) * scenario.dt
                traces[(entry.label, case.name)] = Trace(t, np.asarray(scenario.reference.evaluate(t)[0]),
                                                         out["error"][i], out["action_applied"][i],
                                                         scenario.params.max_valve_area * 1e6)
    return traces


def step_response(t: np.ndarray, error: np.ndarray, start: float, end: float,
                  band: float = RECOVERY_BAND) -> tuple[float, float]:
    """(peak deviation [mm], recovery time [s]) of the error on [start, end): the largest |e| and
    the time after ``start`` until |e| stays within ``band`` [m] (NaN: not before ``end``)."""
    keep = (t >= start - 1e-9) & (t < end - 1e-9)
    e = np.abs(error[keep])
    outside = np.flatnonzero(e > band)
    if outside.size == 0:
        recovery = 0.0
    elif outside[-1] == e.size - 1:
        recovery = math.nan
    else:
        recovery = float(t[keep][outside[-1] + 1] - start)
    return 1e3 * float(np.max(e)), recovery


def disturbance_measures(entries: list[PolicyEntry], cases: list[Case]) -> dict[str, Any]:
    """Per step-push case and compiled contestant: the peak deviation [mm] and the recovery time [s]
    after the push's start and after its end, mean and 95 % interval over the episodes (NaN
    recoveries counted apart). Contestants the rollout does not compile are left out."""
    out: dict[str, Any] = {}
    for case in (c for c in cases if c.signal == "step push"):
        ends = (*case.step_times[1:], case.episodes[0].duration + 1.0)
        per: dict[str, Any] = {}
        for entry in entries:
            try:
                traced = rollout(entry.build(case.plant), case.episodes, trace=True)
            except TypeError:
                continue
            t = np.arange(traced["error"].shape[1]) * case.episodes[0].dt
            steps = {}
            for start, end in zip(case.step_times, ends):
                found = [step_response(t, e, start, end) for e in traced["error"]]
                peaks = [p for p, _ in found]
                recoveries = [r for _, r in found if math.isfinite(r)]
                steps[f"{start:g} s"] = {"peak_mm": dict(zip(("mean", "low", "high"), tables.t_interval(peaks))),
                                         "recovery_s": dict(zip(("mean", "low", "high"), tables.t_interval(
                                             recoveries))) if recoveries else None,
                                         "not_recovered": len(found) - len(recoveries)}
            per[entry.label] = steps
        out[case.name] = per
    return out


def paper_measures(run: BenchmarkRun) -> dict[str, Any]:
    """The paper's measures beside ours: the largest error [% of stroke] per judged reference (mean
    of the case means and the worst episode), the settling time after the end of each ramp of the
    recorded trapezoids [s] (to 1 mm), and ITAE/ISE/IAE against Table 4 (``ratios_to_piddnn``)."""
    from controllers.pid_dnn.pipeline import ramp_settling_times

    out: dict[str, Any] = {"max_error_percent_stroke": {}, "settling_after_ramp_s": {}}
    for s in run.statistics:
        if run.kinds.get(s["case"]) != "judged":
            continue
        signal = next(c.signal for c in run.cases if c.name == s["case"])
        plant = next(c.plant for c in run.cases if c.name == s["case"])
        entry = out["max_error_percent_stroke"].setdefault(f"{signal}, {plant}", {}).setdefault(
            s["policy"], {"mean": [], "worst": 0.0})
        entry["mean"].append(s["max_error_percent_stroke"]["mean"])
        entry["worst"] = max(entry["worst"], s["max_error_percent_stroke"]["worst"])
    for per_policy in out["max_error_percent_stroke"].values():
        for entry in per_policy.values():
            entry["mean"] = float(np.mean(entry["mean"]))
    for (label, name), recording in run.recordings.items():
        case = next(c for c in run.cases if c.name == name)
        if case.signal != "trapezoid":
            continue
        times = ramp_settling_times(recording, case.episodes[0].reference)
        scored = [t for t in times if math.isfinite(t)]
        out["settling_after_ramp_s"].setdefault(name, {})[label] = {
            "each_ramp": times, "mean": float(np.mean(scored)) if scored else None,
            "never_settled": sum(not math.isfinite(t) for t in times)}
    out["disturbance_rejection"] = disturbance_measures(run.entries, run.cases)
    return out


def _budgets(tuned: TunedSet, entries: list[PolicyEntry]) -> dict[str, Any]:
    """Simulated plant steps of each PSO tuning (evaluations x tuning scenarios x steps) beside
    the RL agent's training steps."""
    pso = {}
    for (controller, plant), doc in tuned.documents.items():
        t = doc["tuning"]
        steps = sum(round(s["duration"] / s["dt"]) for s in t["scenarios"])
        pso[f"{controller} {plant}"] = int(t["nfev"] * steps)
    out: dict[str, Any] = {"pso_plant_steps": pso}
    rl = next((e for e in entries if e.label.startswith("RL (")), None)
    if rl is not None:
        agent = rl.build("bench")
        meta = getattr(agent, "metadata", {}) or {}
        trained = meta.get("training_steps")
        out["rl"] = {"label": rl.label, "training_steps": trained, "planned_steps": meta.get("planned_steps")}
        if trained:
            out["rl"]["pso_steps_per_rl_step"] = float(np.median(list(pso.values())) / trained)
    return out


def run_benchmark(output: str | Path = DEFAULT_OUTPUT, *, quick: bool = False, seed: int = 0, retune_now: bool = False,
                  ship_tuned: bool = False, tuned_folder: str | Path | None = None, include_rl: bool = True,
                  figures: bool = True, progress: bool = True, episodes: int | None = None,
                  masses: tuple[float, ...] | None = None, duration: float | None = None) -> BenchmarkRun:
    """The whole benchmark: (re)tune if asked, run the protocol, print the tables, write CSV, JSON and the report.

    Args:
        output: folder for ``bench.csv``, ``bench.json``, ``table.txt``, ``report.md`` and ``figures/``.
        quick: 6 s episodes, 3 per case, at one judged mass (and, with ``retune_now``, a tiny PSO budget).
        seed: shifts the judged episodes' seeds (``1000 + seed`` on) and is the PSO's seed of ``--retune``.
        retune_now: train the network, fit the linear feedforward and PSO-tune every controller
            afresh into ``output/tuned``.
        ship_tuned: copy the retuned files into the package (only with ``retune_now``).
        tuned_folder: read tuned parameters from here (default: the shipped ones).
        include_rl: look for the shipped RL agent (``controllers.rl``).
        figures: draw the figures (needs matplotlib); the report lists them.
        episodes, masses [kg], duration [s]: override the protocol's (tests run a tiny one).
    """
    start = time.perf_counter()
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    duration = duration if duration is not None else QUICK_DURATION if quick else DURATION
    episodes = episodes if episodes is not None else QUICK_EPISODES if quick else EPISODES
    masses = masses if masses is not None else JUDGED_MASSES[1:2] if quick else JUDGED_MASSES
    first_seed = FIRST_JUDGED_SEED + seed
    judged = judged_cases(episodes=episodes, duration=duration, masses=masses, first_seed=first_seed)
    judged += disturbed_cases(episodes=episodes, duration=duration, first_seed=first_seed)
    apart = apart_cases(episodes=episodes, duration=duration, first_seed=first_seed)
    cases = judged + apart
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
    with ProgressBar("bench", unit="run") as bar:  # a contestant on a plant's episodes
        rows, recordings = evaluate_entries(entries, cases, progress=bar if progress else None)
    recordings.update(record_figure_cases(entries, cases))
    config = {"quick": quick, "seed": seed, "duration_s": duration, "episodes_per_case": episodes,
              "first_judged_seed": first_seed, "tuned_folder": str(tuned.folder), "retuned": retune_now,
              "tuning_set": {k: list(v) if isinstance(v, tuple) else v for k, v in TUNING.items()}}
    run = BenchmarkRun(rows=rows, cases=cases, recordings=recordings, entries=entries, absent=absent, tuned=tuned,
                       config=config, protocol=protocol(judged, apart))
    verdict_labels = [e.label for e in entries if e.role == "verdict"]
    run.kinds = tables.case_kinds(rows, verdict_labels)
    run.statistics = tables.case_statistics(rows)
    run.comparisons = tables.paired_comparisons(rows, run.kinds)
    run.ordering = tables.ordering_verdicts(rows, run.kinds)
    run.paper_measures = paper_measures(run)
    run.budgets = _budgets(tuned, entries)
    order = [e.label for e in entries]
    run.text = "\n\n".join([tables.format_case_table(run.statistics, run.kinds, order),
                             tables.format_comparisons(run.comparisons), tables.format_ordering(run.ordering)])
    print(run.text)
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
