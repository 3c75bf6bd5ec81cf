"""Monte-Carlo robustness sweeps: many plant variations, several controllers, one scenario.

:class:`PlantVariations` draws N plants around a base plant and sensing (default
``PAMParams.bench()`` and ``Sensing.bench()``) from stated ranges; :func:`run_sweep` runs every policy
on every plant through :func:`pam_gym.evaluation.evaluate` and returns a
:class:`SweepResult`: per variation and policy the metrics, with their mean,
spread, worst case and quantiles, as a table, CSV, JSON and box plots.

Reproducibility, whatever the split: variation i is drawn by its own generator,
``numpy.random.SeedSequence(seed, spawn_key=(i,))`` (the i-th child of
``SeedSequence(seed).spawn(...)``), so it does not depend on N; its reset seed
(sensor noise) is drawn the same way from the scenario's seed; the plants are
independent in the vector environment; and the metrics are computed on
contiguous copies of the members' rows, never on a lone row (see
:func:`rows_metrics`). So the numbers are identical, bit for bit, for any batch
size and any executor (:mod:`pam_gym.evaluation.executors`), and equal to a
scalar environment's to rounding (~1e-16).

The jobs sent to an executor are (policy, batch of variations): each builds its
policy from a *factory*, a picklable callable without arguments (a module-level
function, a class or a ``functools.partial``), so that it can run in another
process or on another machine. ``pam_gym`` never imports the controllers: the
caller passes the factories (``pam-gym sweep`` passes the shipped controllers), and may pass
an ``evaluator`` that runs a policy faster than the harness (``pam-gym sweep`` passes
:func:`controllers.rollout.rollout`, the compiled closed loop); the sweep then reports the
metrics :data:`~pam_gym.evaluation.harness.METRICS_ALONE` for every policy, the harness's for the
policies the evaluator refuses.
A policy with its own control period (``policy.dt`` set, as an RL agent's) runs
on an environment with that period; the others on the scenario's. The command
delay counts control periods (``Sensing``), so it is the same number of periods on either.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import pickle
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from pam_gym.atomic import write_atomic
from pam_gym.evaluation.executors import Executor, InProcessExecutor, split
from pam_gym.evaluation.harness import METRICS_ALONE, Scenario, evaluate, recording_metrics, step_transition
from pam_gym.evaluation.metrics import UNITS
from pam_gym.physics.params import PAMParams
from pam_gym.plotting import figure
from pam_gym.recording import CHANNELS, Recording
from pam_gym.task import Sensing

__all__ = ["RELATIVE_SPREAD", "SENSING_FIELDS", "PlantVariations", "default_ranges", "member_seed", "SweepJob",
           "run_job", "job_key", "rows_metrics", "auto_batch_size", "run_sweep", "SweepResult", "SUMMARY_METRICS",
           "QUANTILES"]

#: Half-widths of the default ranges, relative to the base plant's (or, for the noise, the base
#: sensing's) value (uniform draws in ``value * (1 - s, 1 + s)``), each with its reason:
#:
#: * ``mass`` 40 %: 3 to 7 kg, the paper's mass uncertainty around its 5 kg;
#: * ``damping`` 50 %: 100 to 300 N s/m; the 200 N s/m of the default plant is a
#:   modelling choice (``PAMParams`` docstring), not a measurement;
#: * ``coulomb_friction`` 100 %: 0 to 4 N; the bench's 2 N is an estimate from published
#:   hysteresis loops, not an identification;
#: * ``valve_time_constant`` 50 %: 0.8 to 2.4 ms around the MPYE's 1.6 ms (100 Hz);
#: * ``valve_deadband`` 50 %: 4 to 12 % of the opening around the bench's 8 %, the spread
#:   of measured MPYE opening curves (+-0.2 to +-0.6 V of the 5 V span);
#: * ``position_noise``, ``pressure_noise`` 100 %: 0 to twice the bench's sensors (0.02 mm,
#:   1 kPa): an ideal sensor to a noisier installation;
#: * ``supply_pressure`` 8 %: 5.5 to 6.5 bar abs, a regulator's drift around 6 bar.
RELATIVE_SPREAD: dict[str, float] = {
    "mass": 0.4,
    "damping": 0.5,
    "coulomb_friction": 1.0,
    "valve_time_constant": 0.5,
    "valve_deadband": 0.5,
    "position_noise": 1.0,
    "pressure_noise": 1.0,
    "supply_pressure": 0.5e5 / 6.0e5,
}

#: The metrics of the summary table (all: lower is better, so the worst case is the maximum).
SUMMARY_METRICS = ("rms_error_mm", "itae", "saturation_fraction", "action_variation_per_second")
#: Axis labels of the box plots.
PLOT_LABELS = {"rms_error_mm": "RMS tracking error [mm]", "itae": "ITAE [mm s^2]",
               "saturation_fraction": "valve saturated [% of the time]",
               "action_variation_per_second": "chattering: action variation [mm^2/s]"}
#: The quantiles of the summary.
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


#: The ``Sensing`` fields a sweep can vary (the delay is a whole number of periods: not drawn).
SENSING_FIELDS = ("position_noise", "pressure_noise")


def default_ranges(base: PAMParams | None = None, sensing: Sensing | None = None) -> dict[str, tuple[float, float]]:
    """The ranges of :data:`RELATIVE_SPREAD` around ``base`` and ``sensing`` (default ``PAMParams.bench()``
    and ``Sensing.bench()``), SI units."""
    base = PAMParams.bench() if base is None else base
    sensing = Sensing.bench() if sensing is None else sensing
    centre = {name: getattr(sensing if name in SENSING_FIELDS else base, name) for name in RELATIVE_SPREAD}
    return {name: (centre[name] * (1.0 - s), centre[name] * (1.0 + s)) for name, s in RELATIVE_SPREAD.items()}


def member_seed(seed: int, index: int) -> int:
    """The reset seed of variation ``index`` under a scenario seed: one 32-bit word of its own
    ``SeedSequence(seed, spawn_key=(index,))`` (independent of the batch it runs in)."""
    return int(np.random.SeedSequence(seed, spawn_key=(index,)).generate_state(1)[0])


def _check_seed(seed: Any, what: str) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{what} = {seed!r} must be an integer in the allowed range [0, inf)")
    return int(seed)


@dataclass(frozen=True)
class PlantVariations:
    """``count`` plants drawn uniformly from ``ranges`` around ``base``: a sequence of ``PAMParams``,
    each with its sensing (:meth:`sensing_at`).

    Args:
        count: how many variations (>= 1).
        seed: seed of the draws (>= 0). Variation i depends only on ``seed``, i and the ranges.
        ranges: ``{field: (low, high)}`` of ``PAMParams`` fields or of the ``Sensing`` noise fields
            (:data:`SENSING_FIELDS`) in SI units (low <= high); fields not named keep ``base``'s or
            ``sensing``'s value. Default: :func:`default_ranges` of ``base`` and ``sensing``.
        base: the centre plant (default ``PAMParams.bench()``).
        sensing: the centre sensing (default ``Sensing.bench()``).

    Every corner of the ranges is checked against ``PAMParams``' validation when the
    object is made, so a bad range fails here, naming the field, not in a worker later.
    """

    count: int
    seed: int = 0
    ranges: Mapping[str, tuple[float, float]] | None = None
    base: PAMParams = field(default_factory=PAMParams.bench)
    sensing: Sensing = field(default_factory=Sensing.bench)

    def __post_init__(self) -> None:
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)) or self.count < 1:
            raise ValueError(f"count = {self.count!r} is outside the allowed range [1, inf) (plant variations)")
        _check_seed(self.seed, "seed")
        if not isinstance(self.base, PAMParams):
            raise TypeError(f"base must be a PAMParams, got {self.base!r}")
        if not isinstance(self.sensing, Sensing):
            raise TypeError(f"sensing must be a pam_gym.Sensing, got {self.sensing!r}")
        ranges = default_ranges(self.base, self.sensing) if self.ranges is None else dict(self.ranges)
        fields = {f.name for f in dataclasses.fields(PAMParams)}
        checked: dict[str, tuple[float, float]] = {}
        for name, bounds in ranges.items():
            if name not in fields and name not in SENSING_FIELDS:
                raise ValueError(f"cannot vary {name!r}: not a PAMParams field nor one of {list(SENSING_FIELDS)}; "
                                 f"fields: {sorted(fields)}")
            try:
                low, high = (float(b) for b in bounds)
            except (TypeError, ValueError):
                raise ValueError(f"range of {name} = {bounds!r} must be a pair (low, high) of numbers") from None
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(f"range of {name} = ({low!r}, {high!r}) must be finite with low <= high")
            for corner in (low, high):
                try:
                    (self.sensing if name in SENSING_FIELDS else self.base).replace(**{name: corner})
                except ValueError as exc:
                    raise ValueError(f"range of {name} = ({low:g}, {high:g}): {exc}") from None
            checked[name] = (low, high)
        object.__setattr__(self, "count", int(self.count))
        object.__setattr__(self, "ranges", checked)

    def __len__(self) -> int:
        return self.count

    def values(self, index: int) -> dict[str, float]:
        """The varied fields of variation ``index`` (SI units), drawn by its own generator."""
        if not 0 <= index < self.count:
            raise IndexError(f"variation {index} is outside 0 .. {self.count - 1}")
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(int(index),)))
        return {name: float(rng.uniform(low, high)) for name, (low, high) in self.ranges.items()}

    def __getitem__(self, index: int) -> PAMParams:
        values = self.values(index)
        return self.base.replace(**{k: v for k, v in values.items() if k not in SENSING_FIELDS})

    def sensing_at(self, index: int) -> Sensing:
        """The sensing of variation ``index`` (its drawn noise; the centre's delay)."""
        values = self.values(index)
        return self.sensing.replace(**{k: v for k, v in values.items() if k in SENSING_FIELDS})

    def __iter__(self) -> Iterator[PAMParams]:
        return (self[i] for i in range(self.count))

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description: count, seed, ranges, base plant and sensing."""
        return {"count": self.count, "seed": self.seed, "ranges": {k: list(v) for k, v in self.ranges.items()},
                "base": self.base.to_dict(), "sensing": self.sensing.to_dict()}


# ------------------------------------------------------------------------- the jobs
@dataclass(frozen=True)
class SweepJob:
    """One policy on consecutive variations ``start`` .. ``start + len(params) - 1`` (what a worker runs)."""

    label: str
    factory: Callable[[], Any]
    start: int
    params: tuple[PAMParams, ...]
    seeds: tuple[int, ...]
    scenario: Scenario
    sensing: tuple[Sensing, ...]
    evaluator: Callable[..., Mapping[str, Any]] | None = None


def run_job(job: SweepJob) -> dict[str, np.ndarray]:
    """Run one :class:`SweepJob` on a native vector environment: ``{metric: (len(params),) array}``.

    With the job's ``evaluator``: its metrics :data:`~pam_gym.evaluation.harness.METRICS_ALONE`, or the
    harness's same metrics for a policy it refuses (``TypeError``). Module-level (picklable):
    the executors call it in their workers."""
    from pam_gym.envs.interface import pam_interface

    s = job.scenario
    policy = job.factory()
    own_dt = getattr(policy, "dt", None)
    dt = s.dt if own_dt is None else float(own_dt)
    params = list(job.params)
    env = s.make_env(params, dt=dt, sensing=job.sensing)
    options = {"state": s.state} if s.state is not None else None
    if job.evaluator is not None:
        try:
            fast = job.evaluator(policy, env, seed=list(job.seeds), options=options, warmup=s.warmup)
        except TypeError:  # not a policy it runs: the harness below
            fast = None
        if fast is not None:
            env.close()
            return {name: np.asarray(fast[name], dtype=float) for name in METRICS_ALONE}
    recording = evaluate(policy, env, seed=list(job.seeds), options=options, warmup=s.warmup,
                         settle_band=s.settle_band, metrics=(), policy_name=job.label).recording
    iface = pam_interface(env)
    n = len(params)
    stroke, valve_limit = np.broadcast_to(iface.stroke, n), np.broadcast_to(iface.valve_limit, n)
    transitions = [step_transition(r) for r in iface.current_references()]
    env.close()
    groups: dict[str, list[int]] = {}  # members that share the metrics' metadata are measured together
    for i in range(n):
        key = json.dumps([float(stroke[i]), float(valve_limit[i]), transitions[i]], sort_keys=True)
        groups.setdefault(key, []).append(i)
    out: dict[str, np.ndarray] = {}
    for rows in groups.values():
        i = rows[0]
        metadata = {**{k: recording.metadata[k] for k in ("policy", "dt", "warmup", "settle_band")},
                    "stroke_m": float(stroke[i]), "valve_limit_mm2": float(valve_limit[i]),
                    "transition": transitions[i]}
        for name, values in rows_metrics(recording, rows, metadata).items():
            out.setdefault(name, np.full(n, np.nan))[rows] = values  # NaN: not defined for that member
    return out if job.evaluator is None else {name: out[name] for name in METRICS_ALONE}


def rows_metrics(recording: Recording, rows: Sequence[int], metadata: dict[str, Any]) -> dict[str, np.ndarray]:
    """The metrics of members ``rows`` of a batch recording, one value per row, the same bits in any batch.

    numpy reduces each row of a C-contiguous (N, T) array with the same arithmetic for every
    N >= 2, but a single row the way it reduces a 1-D array (another summation order). So the
    rows are copied into contiguous arrays (fancy indexing copies), and a lone row is measured twice."""
    take = list(rows) if len(rows) > 1 else [rows[0], rows[0]]
    channels = {name: None if getattr(recording, name) is None else getattr(recording, name)[take]
                for name in CHANNELS if name != "t"}
    metrics = recording_metrics(Recording(t=recording.t, **channels, metadata=metadata))
    return {k: np.asarray(v, dtype=float)[:len(rows)] for k, v in metrics.items() if np.ndim(v) == 1}


# ------------------------------------------------------------------------- the sweep
#: The largest batch :func:`auto_batch_size` picks: at 20 s and 1 ms a batch of 500 holds about 2 GB
#: while it runs; above it the per-step overhead of Python is already spread thin.
LARGEST_AUTO_BATCH = 500


def auto_batch_size(variations: int, workers: int, largest: int = LARGEST_AUTO_BATCH) -> int:
    """Enough batches to give every worker one per policy, each as large as possible up to ``largest``.

    Larger batches spread the per-step cost of Python (environment, policy call, recording)
    over more plants (500 plants take 20 % less CPU a plant than 250, measured in one thread)."""
    return max(1, min(largest, math.ceil(variations / max(1, workers))))


def job_key(job: SweepJob) -> str:
    """A name for ``job``'s result in a job store: the hash of everything that makes it (its policy
    factory, plants, seeds, sensing, scenario and evaluator, as pickled)."""
    return hashlib.sha256(pickle.dumps(job, protocol=4)).hexdigest()[:24]


def _run_and_store(store: Path, keyed: tuple[str, SweepJob]) -> dict[str, np.ndarray]:
    """:func:`run_job`, its result also written (atomically) to ``store/<key>.npz`` by the worker that ran it."""
    key, job = keyed
    out = run_job(job)
    buffer = io.BytesIO()
    np.savez(buffer, **out)
    write_atomic(store / f"{key}.npz", buffer.getvalue())
    return out


def _stored(path: Path) -> dict[str, np.ndarray] | None:
    """The result kept at ``path``, or None when there is none (or a damaged one: the job runs again)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError):  # missing, truncated or not an npz
        return None


def run_sweep(policy_factories: Mapping[str, Callable[[], Any]], variations: Sequence[PAMParams],
              scenario: Scenario, *, executor: Executor | None = None, batch_size: int | None = None,
              progress: Callable[[int, int], None] | None = None,
              evaluator: Callable[..., Mapping[str, Any]] | None = None,
              job_store: str | Path | None = None) -> "SweepResult":
    """Every policy on every plant variation; the per-variation metrics and their statistics.

    Args:
        policy_factories: ``{label: factory}``, a factory a picklable callable without arguments
            that returns a fresh policy (SB3's ``predict``, mm^2 out).
        variations: the plants (a :class:`PlantVariations`, each with its own sensing, or any
            sequence of ``PAMParams``, each with the scenario's sensing).
        scenario: reference, duration [s], control period [s], warm-up [s], start state, dead-band
            compensation, sensing and the seed the variations' reset seeds are drawn from (its
            ``params`` are not used).
        executor: where the jobs run (default: :class:`InProcessExecutor`).
        batch_size: variations per vector environment (memory grows as batch x steps:
            about 0.2 MB a member-second at 1 ms); default :func:`auto_batch_size`.
        progress: ``progress(done, total)`` after each finished job.
        evaluator: ``evaluator(policy, env, seed=, options=, warmup=) -> {metric: (N,) array}``
            (picklable), run instead of the harness where it does not raise ``TypeError``, as
            :func:`controllers.rollout.rollout`; the sweep then reports
            :data:`~pam_gym.evaluation.harness.METRICS_ALONE` for every policy. Default: the harness
            for all, with all its metrics.
        job_store: a folder that keeps each finished job's result (``<job_key>.npz``): a sweep run
            again with the same store (after Ctrl-C, a crash) runs only the jobs it lacks. The
            workers write there, so on a cluster it must be a folder they share.
    """
    if not policy_factories:
        raise ValueError("run_sweep needs at least one policy factory")
    for label, factory in policy_factories.items():
        if not callable(factory):
            raise TypeError(f"the factory of {label!r} is {factory!r}, not a callable returning a policy")
    plants = list(variations)
    if not plants:
        raise ValueError("run_sweep needs at least one plant variation")
    for i, p in enumerate(plants):
        if not isinstance(p, PAMParams):
            raise TypeError(f"variation {i} is {p!r}, not a PAMParams")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a pam_gym.evaluation.Scenario, got {scenario!r}")
    seed = _check_seed(scenario.seed, "scenario.seed")
    seeds = [member_seed(seed, i) for i in range(len(plants))]
    sensing = ([variations.sensing_at(i) for i in range(len(plants))] if isinstance(variations, PlantVariations)
               else [scenario.sensing] * len(plants))
    executor = InProcessExecutor() if executor is None else executor
    if batch_size is None:
        batch_size = auto_batch_size(len(plants), executor.workers)
    batches = split(range(len(plants)), batch_size)
    jobs = [SweepJob(label, factory, batch.start, tuple(plants[batch.start:batch.stop]),
                     tuple(seeds[batch.start:batch.stop]), scenario, tuple(sensing[batch.start:batch.stop]),
                     evaluator)
            for label, factory in policy_factories.items() for batch in batches]
    clock = time.perf_counter()
    outputs: list[dict[str, np.ndarray] | None] = [None] * len(jobs)
    todo, function, items = list(range(len(jobs))), run_job, list(jobs)
    if job_store is not None:
        store = Path(job_store)
        store.mkdir(parents=True, exist_ok=True)
        keys = [job_key(job) for job in jobs]
        outputs = [_stored(store / f"{key}.npz") for key in keys]
        todo = [i for i, out in enumerate(outputs) if out is None]
        function, items = functools.partial(_run_and_store, store), [(keys[i], jobs[i]) for i in todo]
    kept = len(jobs) - len(todo)
    if progress is not None and kept:
        progress(kept, len(jobs))
    for i, out in zip(todo, executor.map(function, items, None if progress is None
                                         else (lambda done: progress(kept + done, len(jobs))))):
        outputs[i] = out
    seconds = time.perf_counter() - clock
    metrics: dict[str, dict[str, np.ndarray]] = {}
    for job, out in zip(jobs, outputs):
        parts = metrics.setdefault(job.label, {})
        for name, values in out.items():
            parts.setdefault(name, []).append(values)
    metrics = {label: {name: np.concatenate(parts) for name, parts in m.items()} for label, m in metrics.items()}
    return SweepResult(metrics=metrics, variations=plants, scenario=scenario, seeds=seeds, sensing=sensing,
                       description=variations.describe() if isinstance(variations, PlantVariations) else None,
                       run={**executor.describe(), "batch_size": batch_size, "jobs": len(jobs), "jobs_kept": kept,
                            "seconds": seconds})


@dataclass
class SweepResult:
    """The metrics of a sweep: ``metrics[label][metric]`` is an array over the variations.

    ``variations`` (the plants), ``sensing`` (theirs), ``seeds`` (their reset seeds), ``scenario``,
    ``description`` (of the :class:`PlantVariations`, if they were one) and ``run``
    (executor, batch size, jobs, wall time [s]) say what produced them.
    """

    metrics: dict[str, dict[str, np.ndarray]]
    variations: list[PAMParams]
    scenario: Scenario
    seeds: list[int]
    sensing: list[Sensing]
    description: dict[str, Any] | None = None
    run: dict[str, Any] = field(default_factory=dict)

    @property
    def labels(self) -> list[str]:
        return list(self.metrics)

    def _fields(self, i: int) -> dict[str, Any]:
        """Variation i's plant and sensing fields (SI; the delay in control periods)."""
        return {**self.variations[i].to_dict(), **self.sensing[i].to_dict()}

    def varied_fields(self) -> list[str]:
        """The PAMParams and Sensing fields that differ between the variations."""
        first = self._fields(0)
        return [k for k in first if any(self._fields(i)[k] != first[k] for i in range(1, len(self.variations)))]

    def summary(self, names: Sequence[str] = SUMMARY_METRICS) -> dict[str, dict[str, dict[str, float]]]:
        """``{label: {metric: {mean, std, worst, worst_variation, q05 .. q95}}}`` over the variations
        (``worst``: the largest value, the metrics being lower-is-better; NaNs ignored)."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for label, m in self.metrics.items():
            out[label] = {}
            for name in names:
                v = m[name]
                finite = np.isfinite(v)
                stats: dict[str, float] = {"mean": float(np.mean(v[finite])) if finite.any() else math.nan,
                                           "std": float(np.std(v[finite])) if finite.any() else math.nan,
                                           "worst": float(np.max(v[finite])) if finite.any() else math.nan,
                                           "worst_variation": int(np.flatnonzero(finite)[np.argmax(v[finite])])
                                           if finite.any() else -1}
                for q in QUANTILES:
                    stats[f"q{round(100 * q):02d}"] = float(np.quantile(v[finite], q)) if finite.any() else math.nan
                out[label][name] = stats
        return out

    def format(self, names: Sequence[str] = SUMMARY_METRICS) -> str:
        """The summary as a table that fits a terminal: one block per metric, one row per policy."""
        summary = self.summary(names)
        stats = ("mean", "std", "worst", "q05", "q50", "q95")
        headers = {name: f"{name} [{'%' if name == 'saturation_fraction' else UNITS.get(name, '')}]"
                   for name in names}
        width = max(len(label) for label in summary) + 2
        lines = [f"{len(self.variations)} plant variations, {self.scenario.duration:g} s each "
                 f"(reference {self.scenario.reference!r})"]
        for name in names:
            scale = 100.0 if name == "saturation_fraction" else 1.0
            lines.append("")
            lines.append(headers[name])
            lines.append("".ljust(width) + "".join(f"{s:>11}" for s in stats) + "  worst at")
            for label in summary:
                row = summary[label][name]
                lines.append(label.ljust(width) + "".join(f"{scale * row[s]:11.4g}" for s in stats)
                             + f"  #{row['worst_variation']}")
        return "\n".join(lines)

    def rows(self) -> list[dict[str, Any]]:
        """One row per (variation, policy): index, reset seed, varied fields (SI), metrics."""
        varied = self.varied_fields()
        out = []
        for label, m in self.metrics.items():
            for i in range(len(self.variations)):
                row: dict[str, Any] = {"variation": i, "policy": label, "seed": self.seeds[i]}
                fields = self._fields(i)
                row.update({name: fields[name] for name in varied})
                row.update({name: float(values[i]) for name, values in m.items()})
                out.append(row)
        return out

    def to_csv(self, path: str | Path | None = None) -> str:
        """Per-variation rows as CSV (the varied fields in SI units); written to ``path`` if given."""
        rows = self.rows()
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        text = buf.getvalue()
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
        return text

    def to_json(self, path: str | Path | None = None) -> str:
        """Everything as JSON: scenario, variations, run, summary and the per-variation metrics."""
        data = {"format": "pam-gym sweep", "version": 1, "scenario": self.scenario.describe(),
                "variations": self.description,
                "varied_fields": {k: [self._fields(i)[k] for i in range(len(self.variations))]
                                  for k in self.varied_fields()},
                "seeds": self.seeds, "run": self.run, "units": {k: UNITS.get(k, "") for k in SUMMARY_METRICS},
                "summary": self.summary(),
                "metrics": {label: {k: [None if not math.isfinite(x) else x for x in v.tolist()]
                                    for k, v in m.items()} for label, m in self.metrics.items()}}
        text = json.dumps(data, indent=1) + "\n"
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
        return text

    def plot(self, path: str | Path, names: Sequence[str] = SUMMARY_METRICS) -> None:
        """Box plots (one panel per metric, one box per policy; whiskers 5-95 %) to an image file."""
        columns = 2
        rows = math.ceil(len(names) / columns)
        fig = figure(11, 3.6 * rows, "the sweep's box plot")
        axes = fig.subplots(rows, columns, squeeze=False)
        labels = self.labels
        for ax, name in zip(axes.flat, names):
            scale, unit = (100.0, "%") if name == "saturation_fraction" else (1.0, UNITS.get(name, ""))
            data = [scale * v[np.isfinite(v)] for v in (self.metrics[label][name] for label in labels)]
            ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={"markersize": 2})
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=15)
            ax.set_ylabel(PLOT_LABELS.get(name, f"{name} [{unit}]"))
            ax.grid(axis="y", alpha=0.3)
        for ax in list(axes.flat)[len(names):]:
            ax.set_visible(False)
        fig.suptitle(f"{len(self.variations)} plant variations, {self.scenario.duration:g} s of "
                     f"{self.scenario.reference!r} each; boxes 25-75 %, whiskers 5-95 %\n"
                     f"varied: {', '.join(self.varied_fields())}", fontsize=10)
        fig.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
