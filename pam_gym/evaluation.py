"""The evaluation harness: run any policy on any environment, record, compute the metrics.

Every comparison in pam-gym (tests, tuning, the benchmark) goes through
:func:`evaluate` (one environment, scalar or native vector) or
:func:`run_scenarios` (a grid of scenarios, run as one batch per control
period and duration on the vector environment).

A policy is anything with stable-baselines3's
``predict(observation, state=None, episode_start=None, deterministic=True)``:
the controllers of ``controllers/`` and trained SB3 models alike. Policies
that have ``attach(env)`` get the control period and valve limit from the
environment first.

The recorded trajectory has one sample per control instant ``t_k = k dt``,
k = 0 (the reset) to T (the last step): arrays of shape (T+1,) or (N, T+1).
``action`` / ``action_applied`` at index k is what acts on ``[t_k, t_k+1)``; the
entry at k = T repeats k = T-1 (held). The metrics are exactly
``pam_gym.metrics.tracking_metrics(t, reference - position, action_applied,
a_max, stroke, start=warmup)`` on these arrays, plus step metrics for step and
trapezoid references.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pam_gym import metrics as M
from pam_gym.params import PAMParams
from pam_gym.references import Reference, Step, Trapezoid
from pam_gym.spaces import OBSERVATION

__all__ = ["Scenario", "EvaluationResult", "evaluate", "run_scenarios", "ResultsTable", "step_metrics"]

TRAJECTORY_KEYS = ("t", "reference", "position_measured", "position", "velocity", "pressure", "action",
                   "action_applied")


@dataclass(frozen=True)
class Scenario:
    """One evaluation case: data, not code.

    Args:
        name: label in result tables.
        reference: a built-in name or a ``Reference``.
        params: the plant (mass uncertainty, noise, lag, dead band ...).
        seed: reset seed (noise and any randomisation).
        duration: episode length [s].
        dt: control period [s].
        warmup: metrics skip ``[0, warmup)`` [s].
        state: start state (x [m], v [m/s], P [Pa abs]) or None for the paper's start.
        settle_band: band [m] of the settling time (step and trapezoid references).
    """

    name: str
    reference: str | Reference = "sine"
    params: PAMParams = field(default_factory=PAMParams)
    seed: int = 0
    duration: float = 20.0
    dt: float = 1e-3
    warmup: float = 0.0
    state: tuple[float, float, float] | None = None
    settle_band: float = 0.001

    def reset_options(self) -> dict[str, Any]:
        options: dict[str, Any] = {"reference": self.reference}
        if self.state is not None:
            options["state"] = self.state
        return options


@dataclass
class EvaluationResult:
    """Metrics (floats, or arrays of shape (N,) for a vector env) and the recorded trajectory."""

    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=lambda: dict(M.UNITS))


def _is_vector(env) -> bool:
    return hasattr(getattr(env, "unwrapped", env), "num_envs") or hasattr(env, "num_envs")


def _base(env):
    return getattr(env, "unwrapped", env)


def step_metrics(t: np.ndarray, position: np.ndarray, reference: Reference, band: float) -> dict[str, Any]:
    """Rise time [s], settling time [s] (to ``band`` m) and overshoot [%] of the first
    transition of a Step (from its jump) or a Trapezoid (from the start of its first
    ramp, until the end of its high dwell); empty for other references."""
    if isinstance(reference, Step):
        t0, t1, y0, y1 = reference.time, t[-1], reference.initial, reference.final
    elif isinstance(reference, Trapezoid):
        t0 = reference.low_dwell
        t1 = min(t[-1], t0 + reference.rise_time + reference.high_dwell)
        y0, y1 = reference.low, reference.high
    else:
        return {}
    keep = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    if keep.sum() < 2 or y1 == y0:
        return {}
    tau, y = t[keep] - t0, position[..., keep]
    return {"rise_time": M.rise_time(tau, y, y0, y1),
            "settling_time": M.settling_time(tau, y, y1, band),
            "overshoot_percent": M.overshoot_percent(y, y0, y1)}


def evaluate(policy, env, *, seed: int | list[int] | None = None, options: dict | None = None,
             warmup: float = 0.0, settle_band: float = 0.001, deterministic: bool = True,
             metrics: Sequence[str] | None = None) -> EvaluationResult:
    """Run ``policy`` on ``env`` for one episode (until truncation) and measure it.

    Args:
        policy: anything with SB3's ``predict``.
        env: a ``PAMPosition-v0`` environment (``gym.make`` or direct), or the native vector env.
        seed, options: passed to ``env.reset``.
        warmup: the metrics skip ``[0, warmup)`` [s].
        settle_band: band [m] for the settling time of step and trapezoid references.
        metrics: compute only these of ``tracking_metrics``' keys (tuning needs one or
            three of them); default: all, plus the step metrics.
    """
    vector = _is_vector(env)
    base = _base(env)
    if hasattr(policy, "attach"):
        policy.attach(env)
    if hasattr(policy, "reset"):
        policy.reset()
    obs, info = env.reset(seed=seed, options=options)
    n = base.num_envs if vector else 1
    steps = base.episode_steps
    # time-major while recording (contiguous rows), member-major in the result
    rec = {k: np.empty((steps + 1, n)) for k in TRAJECTORY_KEYS if k != "t"}
    i_pos = OBSERVATION.index("position")
    pos_scale = OBSERVATION.scales[i_pos]

    def record(k, obs, info):
        rec["reference"][k] = info["reference"]
        rec["position"][k] = info["x"]
        rec["velocity"][k] = info["v"]
        rec["pressure"][k] = info["p"]
        rec["position_measured"][k] = np.reshape(obs, (n, -1))[:, i_pos]

    record(0, obs, info)
    # SB3's convention: True where an episode starts (here only at the first step; None afterwards)
    episode_start: np.ndarray | None = np.ones(n, dtype=bool)
    state = None
    for k in range(steps):
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        episode_start = None
        rec["action"][k] = np.reshape(action, n)
        obs, _, terminated, truncated, info = env.step(action)
        rec["action_applied"][k] = info["action_applied"]
        record(k + 1, obs, info)
        if k + 1 < steps and (np.any(terminated) or np.any(truncated)):
            raise RuntimeError(f"the episode ended early at step {k + 1} of {steps}; "
                               "evaluate expects episodes that run until truncation")
    rec["action"][steps] = rec["action"][steps - 1]
    rec["action_applied"][steps] = rec["action_applied"][steps - 1]
    rec["position_measured"] *= pos_scale
    t = np.arange(steps + 1) * base.dt
    trajectory = {"t": t, **{k: (v.T if vector else v[:, 0]) for k, v in rec.items()}}
    a_max = base.params.max_valve_area * 1e6  # the valve's limit as the plant saturates to it
    stroke = base.params.stroke
    error = trajectory["reference"] - trajectory["position"]
    if metrics is not None:
        return EvaluationResult(metrics=_some_metrics(metrics, t, error, trajectory["action_applied"], a_max,
                                                      stroke, warmup), trajectory=trajectory)
    result = M.tracking_metrics(t, error, trajectory["action_applied"], a_max, stroke, start=warmup)
    references = base.sim.references if vector else [base.reference]
    if len({id(r) for r in references}) == 1:
        result.update(step_metrics(t, trajectory["position"], references[0], settle_band))
    return EvaluationResult(metrics=result, trajectory=trajectory)


def _some_metrics(names, t, error, action, a_max, stroke, warmup) -> dict[str, Any]:
    """The named metrics alone, each exactly as ``tracking_metrics`` computes it."""
    error_metrics = {"itae": M.itae, "ise": M.ise, "iae": M.iae, "rms_error_mm": M.rms_error_mm,
                     "max_error_mm": M.max_error_mm}
    out: dict[str, Any] = {}
    keep = t >= t[0] + warmup - 1e-12
    for name in names:
        if name in error_metrics:
            out[name] = error_metrics[name](t, error, start=warmup)
        elif name == "saturation_fraction":
            out[name] = M.saturation_fraction(action[..., keep], a_max)
        elif name == "action_variation_per_second":
            out[name] = M.action_variation_per_second(t[keep], action[..., keep])
        elif name == "rms_action":
            out[name] = M.rms_action(action[..., keep])
        else:
            raise ValueError(f"metric {name!r} cannot be computed alone; choose from "
                             f"{sorted(error_metrics) + ['saturation_fraction', 'action_variation_per_second', 'rms_action']}")
    return out


# ------------------------------------------------------------------- tables
class ResultsTable:
    """Rows of (policy, scenario, metrics): print, save as CSV or JSON, compare."""

    def __init__(self, rows: list[dict[str, Any]] | None = None) -> None:
        self.rows: list[dict[str, Any]] = list(rows or [])

    def add(self, policy: str, scenario: str, metrics: dict[str, Any]) -> None:
        self.rows.append({"policy": policy, "scenario": scenario,
                          **{k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}})

    def extend(self, other: "ResultsTable") -> None:
        self.rows.extend(other.rows)

    def metric(self, policy: str, scenario: str, name: str) -> float:
        for row in self.rows:
            if row["policy"] == policy and row["scenario"] == scenario:
                return row[name]
        raise KeyError(f"no row for policy {policy!r} on scenario {scenario!r}")

    def columns(self) -> list[str]:
        cols: list[str] = []
        for row in self.rows:
            cols.extend(k for k in row if k not in cols)
        return cols

    def format(self, names: Sequence[str] = ("itae", "ise", "iae", "rms_error_mm", "max_error_mm",
                                             "saturation_fraction")) -> str:
        names = [n for n in names if any(n in r for r in self.rows)]
        head = ["policy", "scenario"] + [f"{n} [{M.UNITS.get(n, '')}]" for n in names]
        body = [[r["policy"], r["scenario"]] + [_fmt(r.get(n, math.nan)) for n in names] for r in self.rows]
        widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
        lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in [head] + body]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()

    def to_csv(self, path: str | Path | None = None) -> str:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns())
        writer.writeheader()
        writer.writerows(self.rows)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(buf.getvalue())
        return buf.getvalue()

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps({"units": M.UNITS, "rows": self.rows}, indent=2)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, text: str) -> "ResultsTable":
        """A table from the text :meth:`to_json` wrote."""
        return cls(json.loads(text)["rows"])

    @classmethod
    def load(cls, path: str | Path) -> "ResultsTable":
        """A table from a JSON file :meth:`to_json` wrote."""
        return cls.from_json(Path(path).read_text())

    def relative_to(self, baseline: str, name: str = "itae") -> dict[tuple[str, str], float]:
        """``name`` of every row divided by the baseline policy's on the same scenario."""
        base = {r["scenario"]: r[name] for r in self.rows if r["policy"] == baseline}
        return {(r["policy"], r["scenario"]): r[name] / base[r["scenario"]]
                for r in self.rows if r["scenario"] in base}


def _fmt(v: float) -> str:
    if isinstance(v, str):
        return v
    if not math.isfinite(v):
        return "nan"
    return f"{v:.4g}"


def run_scenarios(policy, scenarios: Sequence[Scenario], *, name: str | None = None,
                  batch: bool = True) -> tuple[ResultsTable, dict[str, EvaluationResult]]:
    """Evaluate ``policy`` on every scenario.

    With ``batch=True`` scenarios that share a control period and a duration run
    together as one native vector environment (one batched policy call per
    control period); otherwise each runs on its own scalar environment. Both
    give the same numbers.

    Returns the table and, per scenario name, its :class:`EvaluationResult`
    (scalar metrics and 1-D trajectory arrays).
    """
    from pam_gym.envs import PAMPositionEnv, PAMPositionVectorEnv

    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ValueError(f"scenario names must be unique, got {names}")
    label = name or repr(policy)
    table = ResultsTable()
    results: dict[str, EvaluationResult] = {}
    groups: dict[tuple[float, float], list[Scenario]] = {}
    for s in scenarios:
        groups.setdefault((s.dt, s.duration) if batch else (s.dt, s.duration, s.name), []).append(s)
    for group in groups.values():
        if batch:
            env = PAMPositionVectorEnv(num_envs=len(group), params=[s.params for s in group], dt=group[0].dt,
                                       episode_seconds=group[0].duration, reference="constant")
            options = {"per_env": [s.reset_options() for s in group]}
            # metrics per scenario below (each has its own warm-up): none from the batch itself
            batch_result = evaluate(policy, env, seed=[s.seed for s in group], options=options, metrics=())
            t = batch_result.trajectory["t"]
            for i, s in enumerate(group):
                traj = {"t": t, **{k: v[i] for k, v in batch_result.trajectory.items() if k != "t"}}
                results[s.name] = _single_metrics(traj, s, env.sim.references[i])
        else:
            s = group[0]
            env = PAMPositionEnv(params=s.params, dt=s.dt, episode_seconds=s.duration, reference=s.reference)
            results[s.name] = evaluate(policy, env, seed=s.seed, options=s.reset_options(), warmup=s.warmup,
                                       settle_band=s.settle_band)
        for s in group:
            table.add(label, s.name, results[s.name].metrics)
    return table, results


def _single_metrics(traj: dict[str, np.ndarray], scenario: Scenario, reference: Reference) -> EvaluationResult:
    t = traj["t"]
    a_max = scenario.params.max_valve_area * 1e6
    m = M.tracking_metrics(t, traj["reference"] - traj["position"], traj["action_applied"], a_max,
                           scenario.params.stroke, start=scenario.warmup)
    m.update(step_metrics(t, traj["position"], reference, scenario.settle_band))
    return EvaluationResult(metrics=m, trajectory=traj)
