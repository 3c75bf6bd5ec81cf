"""The evaluation harness: run any policy on any PAM environment, record, compute the metrics.

Every comparison in pam-gym (tests, tuning, the benchmark) goes through
:func:`evaluate` (one environment: scalar, native vector or hardware) or
:func:`run_scenarios` (a grid of simulated scenarios, run as one batch per
control period and duration on the vector environment).

:func:`evaluate` talks to the environment only through Gymnasium's API and the
PAM interface of :mod:`pam_gym.envs.interface` (control period, episode length,
stroke, valve limit, observation layout, current references, description), so
an environment with no simulator behind it runs the same way.

A policy is anything with stable-baselines3's
``predict(observation, state=None, episode_start=None, deterministic=True)``:
the controllers of ``controllers/`` and trained SB3 models alike. Policies
that have ``attach(env)`` get the control period, valve limit and action
scaling from the environment first.

The episode is a :class:`pam_gym.recording.Recording` with one sample per
control instant ``t_k = k dt``, k = 0 (the reset) to T (the last step).
``action`` / ``action_applied`` at index k is what acts on ``[t_k, t_k+1)``;
the entry at k = T repeats k = T-1 (held); so does ``disturbance`` (the external force [N],
simulation only). The metrics are
:func:`recording_metrics` of that recording: exactly
``pam_gym.evaluation.metrics.tracking_metrics(t, reference - position,
action_applied, valve_limit, stroke, start=warmup)``, plus the step metrics for
step and trapezoid references, so they can be recomputed from a saved file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from pam_gym.envs.interface import action_map, pam_interface
from pam_gym.evaluation import metrics as tracking
from pam_gym.physics import plant
from pam_gym.physics.params import PAMParams
from pam_gym.recording import Recording
from pam_gym import task
from pam_gym.signals.disturbances import Disturbance, as_disturbance
from pam_gym.signals.references import Reference, Step, Trapezoid

__all__ = ["Scenario", "EvaluationResult", "evaluate", "run_scenarios", "recording_metrics", "step_transition",
           "step_metrics", "METRICS_ALONE"]


@dataclass(frozen=True)
class Scenario:
    """One evaluation case on the simulated plant: data, not code; it builds its env (:meth:`make_env`).

    Args:
        name: label in result tables.
        reference: a built-in name or a ``Reference``.
        params: the plant (mass uncertainty, lag, dead band ...).
        sensing: the loop's command delay [control periods] and sensor noise (``Sensing.bench()``:
            the paper's bench); default ``Sensing.ideal()``.
        seed: reset seed (noise and any randomisation).
        duration: episode length [s].
        dt: control period [s].
        warmup: metrics skip ``[0, warmup)`` [s].
        state: start state (x [m], v [m/s], P [Pa abs]) or None for the paper's start.
        settle_band: band [m] of the settling time (step and trapezoid references).
        compensate_deadband: the environment's option of that name (the valve's dead band jumped
            in the command path).
        disturbance: the external force on the mass [N, positive lifting] as a function of the time
            since reset [s] (:mod:`pam_gym.signals.disturbances`, or a callable of a float), or None.
            A random one draws its realisation from the reset seed ``seed``. Process executors (the
            sweep's) pickle scenarios: give them built-ins, not lambdas.

    Every field is checked when the scenario is made (a bad one raises naming the value and the
    allowed range), so a grid fails where it is written, not halfway through a run.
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
    compensate_deadband: bool = False
    sensing: task.Sensing = field(default_factory=task.Sensing.ideal)
    disturbance: Disturbance | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"Scenario name = {task.short_repr(self.name)} must be a str")
        if not isinstance(self.params, PAMParams):
            raise TypeError(f"scenario {self.name!r}: params = {task.short_repr(self.params)} must be a PAMParams")
        if not isinstance(self.sensing, task.Sensing):
            raise TypeError(f"scenario {self.name!r}: sensing = {task.short_repr(self.sensing)} must be a "
                            "pam_gym.Sensing")
        where = f"scenario {self.name!r}: "
        if isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"{where}seed = {self.seed!r} is outside the allowed range [0, inf) (an integer)")
        dt = task.as_real("dt", self.dt, "s")
        if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"{where}dt = {self.dt!r} s is outside the allowed range (0, 1] s")
        duration = task.as_real("duration", self.duration, "s")
        if not (math.isfinite(duration) and duration >= dt):
            raise ValueError(f"{where}duration = {self.duration!r} s is outside the allowed range [dt = {dt:g}, inf) s")
        warmup = task.as_real("warmup", self.warmup, "s")
        if not (0.0 <= warmup < duration):
            raise ValueError(f"{where}warmup = {self.warmup!r} s is outside the allowed range "
                             f"[0, duration = {duration:g}) s")
        settle_band = task.as_real("settle_band", self.settle_band, "m")
        if not (math.isfinite(settle_band) and settle_band > 0.0):
            raise ValueError(f"{where}settle_band = {self.settle_band!r} m is outside the allowed range (0, inf) m")
        task.check_flag("compensate_deadband", self.compensate_deadband)
        try:
            object.__setattr__(self, "disturbance", as_disturbance(self.disturbance))
            plant.check_step_stability(self.params, dt)  # the lightest mass the RK4 step holds at this dt
            task.resolve_reference(self.reference, self.params)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{where}{exc}") from None
        if self.state is not None:
            task.check_start_state(self.state, self.params, f"{where}state")

    def make_env(self, params: Sequence[PAMParams] | None = None, *, dt: float | None = None,
                 sensing: Sequence[task.Sensing] | None = None):
        """The scenario's environment: its control period, duration, reference, dead-band compensation, sensing
        and disturbance (every member's; :meth:`reset_options` carries it too, for a batch of scenarios).

        ``params`` None: a scalar ``PAMPosition-v0`` on the scenario's plant; a sequence of plants: a
        native vector env of one member per plant (a batch of scenarios, a swarm's particles, a
        sweep's variations; each reset may give a member its own reference), with ``sensing`` one per
        plant (None: the scenario's for all). ``dt`` [s]: another control period (a policy with its
        own, as an RL agent); the command delay stays the same number of periods."""
        from pam_gym.envs import PAMPositionEnv, PAMPositionVectorEnv

        options = {"dt": self.dt if dt is None else dt, "episode_seconds": self.duration,
                   "reference": self.reference, "compensate_deadband": self.compensate_deadband,
                   "disturbance": self.disturbance}
        if params is None:
            if sensing is not None:
                raise ValueError("sensing is given per plant: pass it with a sequence of params")
            return PAMPositionEnv(params=self.params, sensing=self.sensing, **options)
        params = list(params)
        sensing = self.sensing if sensing is None else list(sensing)
        return PAMPositionVectorEnv(num_envs=len(params), params=params, sensing=sensing, **options)

    def reset_options(self) -> dict[str, Any]:
        """The reset options of this scenario's member in a batch: reference, start state, disturbance."""
        options: dict[str, Any] = {"reference": self.reference}
        if self.state is not None:
            options["state"] = self.state
        options["disturbance"] = self.disturbance  # None too: a batch's env has the first scenario's as default
        return options

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description (for recordings and tuning results)."""
        nominal = PAMParams().to_dict()
        changed = {f: v for f, v in self.params.to_dict().items() if v != nominal[f]}
        return {"name": self.name,
                "reference": self.reference if isinstance(self.reference, str) else repr(self.reference),
                "params_changed": changed, "seed": self.seed, "duration": self.duration, "dt": self.dt,
                "warmup": self.warmup, "state": None if self.state is None else list(self.state),
                "settle_band": self.settle_band, "compensate_deadband": self.compensate_deadband,
                "sensing": self.sensing.to_dict(),
                # only with one, so that the descriptions of older scenarios (checkpoints, tuned files) stay
                **({} if self.disturbance is None else {"disturbance": repr(self.disturbance)})}


@dataclass
class EvaluationResult:
    """Metrics (floats, or arrays of shape (N,) for N members) and the episode's recording."""

    metrics: dict[str, Any]
    recording: Recording
    units: dict[str, str] = field(default_factory=lambda: dict(tracking.UNITS))


# ---------------------------------------------------------------- step metrics
def step_transition(reference: Reference) -> dict[str, float] | None:
    """The first transition of a Step (from its jump) or a Trapezoid (from the start of
    its first ramp to the end of its high dwell; ``end`` None: the record's end), as JSON
    numbers; None for other references."""
    if isinstance(reference, Step):
        return {"start": reference.time, "end": None, "initial": reference.initial, "final": reference.final}
    if isinstance(reference, Trapezoid):
        return {"start": reference.low_dwell, "end": reference.low_dwell + reference.rise_time + reference.high_dwell,
                "initial": reference.low, "final": reference.high}
    return None


def step_metrics(t: np.ndarray, position: np.ndarray, transition: dict[str, float] | None,
                 band: float) -> dict[str, Any]:
    """Rise time [s], settling time [s] (to ``band`` m) and overshoot [%] of a
    :func:`step_transition`; empty without one."""
    if transition is None:
        return {}
    t0 = transition["start"]
    t1 = t[-1] if transition["end"] is None else min(t[-1], transition["end"])
    y0, y1 = transition["initial"], transition["final"]
    keep = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    if keep.sum() < 2 or y1 == y0:
        return {}
    tau, y = t[keep] - t0, position[..., keep]
    return {"rise_time": tracking.rise_time(tau, y, y0, y1),
            "settling_time": tracking.settling_time(tau, y, y1, band),
            "overshoot_percent": tracking.overshoot_percent(y, y0, y1)}


# ----------------------------------------------------------------- the metrics
_ERROR_METRICS = {"itae": tracking.itae, "ise": tracking.ise, "iae": tracking.iae,
                  "rms_error_mm": tracking.rms_error_mm, "max_error_mm": tracking.max_error_mm}
#: Metrics :func:`recording_metrics` can compute alone (the lean path of tuning).
METRICS_ALONE = (*_ERROR_METRICS, "saturation_fraction", "action_variation_per_second", "rms_action")


def _shared(value: Any, n: int, name: str) -> float | None:
    """One value for all n members, or None if they differ."""
    values = np.broadcast_to(np.asarray(value, dtype=float), (n,))
    return float(values[0]) if np.all(values == values[0]) else None


def recording_metrics(recording: Recording, names: Sequence[str] | None = None) -> dict[str, Any]:
    """The metrics of a recording made by :func:`evaluate` (from memory or a file).

    The window (``warmup``), the valve limit, the stroke, the settling band and the
    step transition come from ``recording.metadata``. ``names``: compute only these
    of :data:`METRICS_ALONE`; default: all of ``tracking_metrics`` and the step metrics.
    """
    meta = recording.metadata
    n = recording.num_members
    t, error, applied = recording.t, recording.tracking_error(), recording.action_applied
    warmup = float(meta["warmup"])
    a_max, stroke = _shared(meta["valve_limit_mm2"], n, "valve_limit"), _shared(meta["stroke_m"], n, "stroke")
    if a_max is None or stroke is None:  # members with other limits: one at a time, stacked
        rows = [recording_metrics(recording.member(i), names) for i in range(n)]
        return {k: np.array([r[k] for r in rows]) if np.ndim(rows[0][k]) == 0 and k not in
                ("window_start", "window_end") else rows[0][k] for k in rows[0]}
    if names is not None:
        out: dict[str, Any] = {}
        keep = t >= t[0] + warmup - 1e-12
        for name in names:
            if name in _ERROR_METRICS:
                out[name] = _ERROR_METRICS[name](t, error, start=warmup)
            elif name == "saturation_fraction":
                out[name] = tracking.saturation_fraction(applied[..., keep], a_max)
            elif name == "action_variation_per_second":
                out[name] = tracking.action_variation_per_second(t[keep], applied[..., keep])
            elif name == "rms_action":
                out[name] = tracking.rms_action(applied[..., keep])
            else:
                raise ValueError(f"metric {name!r} cannot be computed alone; choose from {list(METRICS_ALONE)}")
        return out
    result = tracking.tracking_metrics(t, error, applied, a_max, stroke, start=warmup)
    position = recording.position if recording.has_true_state else recording.position_measured
    result.update(step_metrics(t, position, meta.get("transition"), float(meta["settle_band"])))
    return result


# ------------------------------------------------------------------- evaluate
def _check_action(action: Any, n: int, policy: Any) -> np.ndarray:
    if isinstance(action, np.ndarray) and action.size == n and action.ndim <= 2 and action.dtype.kind == "f":
        return action.reshape(n)  # the usual case, without a conversion
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"policy {policy!r} returned {action!r}, not an array of valve openings") from None
    if a.size != n or a.ndim > 2:
        expected = "(1,)" if n == 1 else f"({n}, 1)"
        raise ValueError(f"policy {policy!r} returned an action of shape {a.shape}; the environment has {n} "
                         f"member(s) and needs shape {expected}: the policy is at fault")
    return a.reshape(n)


def _ended(flags) -> bool:
    """Whether an env's ``terminated`` or ``truncated`` (a bool, or an array of them) says ended."""
    return np.count_nonzero(flags) > 0 if isinstance(flags, np.ndarray) else bool(flags)


def evaluate(policy, env, *, seed: int | list[int] | None = None, options: dict | None = None,
             warmup: float = 0.0, settle_band: float = 0.001, deterministic: bool = True,
             metrics: Sequence[str] | None = None, policy_name: str | None = None,
             scenario: dict[str, Any] | None = None) -> EvaluationResult:
    """Run ``policy`` on ``env`` for one episode (until truncation), record it and measure it.

    Args:
        policy: anything with SB3's ``predict``.
        env: any PAM environment (:mod:`pam_gym.envs.interface`), wrapped or not.
        seed, options: passed to ``env.reset``.
        warmup: the metrics skip ``[0, warmup)`` [s]; must be shorter than the episode.
        settle_band: band [m] for the settling time of step and trapezoid references.
        metrics: compute only these of :data:`METRICS_ALONE` (tuning needs one to three);
            default: all, plus the step metrics.
        policy_name, scenario: stored in the recording's metadata (default name: ``repr(policy)``).
    """
    iface = pam_interface(env)
    n, steps, dt = int(iface.num_members), int(iface.episode_steps), float(iface.dt)
    duration = steps * dt
    if not (math.isfinite(warmup) and 0.0 <= warmup < duration):
        raise ValueError(f"warmup = {warmup!r} s is outside the allowed range [0, {duration:g}) s "
                         f"(the episode lasts {duration:g} s)")
    if not (math.isfinite(settle_band) and settle_band > 0.0):
        raise ValueError(f"settle_band = {settle_band!r} m must be positive and finite")
    mapping = action_map(env)
    if hasattr(policy, "attach"):
        policy.attach(env)
    if hasattr(policy, "reset"):
        policy.reset()
    obs, info = env.reset(seed=seed, options=options)
    # time-major while recording (one contiguous row a step), member-major in the recording
    observations = np.empty((steps + 1, n, iface.observation_layout.size))
    info_keys = ("reference", "x", "v", "p", "action_applied") + (("disturbance",) if iface.has_true_state else ())
    logged = {k: np.empty((steps + 1, n)) for k in info_keys}
    commanded = np.empty((steps + 1, n))

    def record(k: int, obs, info) -> None:
        observations[k] = obs  # (N, obs_dim), or (obs_dim,) into the one member's row
        for key in info_keys:
            logged[key][k] = info[key]

    record(0, obs, info)
    # SB3's convention: True where an episode starts (here only at the first step; None afterwards)
    episode_start: np.ndarray | None = np.ones(n, dtype=bool)
    state = None
    for k in range(steps):
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        episode_start = None
        commanded[k] = _check_action(action, n, policy)
        obs, _, terminated, truncated, info = env.step(action)
        record(k + 1, obs, info)
        if k + 1 < steps and (_ended(terminated) or _ended(truncated)):
            raise RuntimeError(f"the episode ended early at step {k + 1} of {steps}; "
                               "evaluate expects episodes that run until truncation")
    commanded[steps] = commanded[steps - 1]
    if not mapping.identity:  # the policy's output in the outer space, back to mm^2
        commanded = mapping.to_mm2(commanded)
    held = [logged["action_applied"]] + ([logged["disturbance"]] if iface.has_true_state else [])
    for values in held:
        values[:-1] = values[1:].copy()  # index k: what acted on [t_k, t_k+1) (the reset reports none)
    applied = logged["action_applied"]

    layout = iface.observation_layout
    references = iface.current_references()
    transitions = [step_transition(r) for r in references]
    shared = len({id(r) for r in references}) == 1 or all(tr == transitions[0] for tr in transitions)
    columns = (lambda a: a[:, 0]) if n == 1 and np.ndim(iface.stroke) == 0 else (lambda a: a.T)
    true = {"position": columns(logged["x"]), "velocity": columns(logged["v"]), "pressure": columns(logged["p"]),
            "disturbance": columns(logged["disturbance"]) if iface.has_true_state else None}
    recording = Recording(
        t=np.arange(steps + 1) * dt,
        reference=columns(logged["reference"]),
        position_measured=columns(layout.si(observations, "position")),
        velocity_measured=columns(layout.si(observations, "velocity")),
        pressure_measured=columns(layout.si(observations, "pressure")),
        action=columns(commanded),
        action_applied=columns(applied),
        **(true if iface.has_true_state else {"position": None, "velocity": None, "pressure": None,
                                              "disturbance": None}),
        metadata={
            "policy": policy_name or repr(policy), "seed": _json_seed(seed), "scenario": scenario,
            "environment": iface.describe(),
            "dt": dt, "stroke_m": _json_number(iface.stroke), "valve_limit_mm2": _json_number(iface.valve_limit),
            "warmup": float(warmup), "settle_band": float(settle_band),
            "transition": transitions[0] if shared else None,
            "references": [repr(r) for r in references],
        })
    return EvaluationResult(metrics=recording_metrics(recording, metrics), recording=recording)


def _json_seed(seed: Any) -> int | list[int | None] | None:
    if seed is None:
        return None
    if np.ndim(seed) == 0:
        return int(seed)
    return [None if s is None else int(s) for s in seed]


def _json_number(value: Any) -> float | list[float]:
    return float(value) if np.ndim(value) == 0 else [float(v) for v in np.asarray(value)]


# ------------------------------------------------------------- scenario grids
def run_scenarios(policy, scenarios: Sequence[Scenario], *, name: str | None = None,
                  batch: bool = True):
    """Evaluate ``policy`` on every scenario.

    With ``batch=True`` scenarios that share a control period, a duration and the
    dead-band compensation run together as one native vector environment (one
    batched policy call per control period); otherwise each runs on its own
    scalar environment. Both give the same numbers.

    Returns ``(table, results)``: a :class:`~pam_gym.evaluation.tables.ResultsTable`
    and, per scenario name, its :class:`EvaluationResult` (a one-member recording).
    """
    from pam_gym.evaluation.tables import ResultsTable

    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise ValueError(f"scenario names must be unique, got {names}")
    label = name or repr(policy)
    table = ResultsTable()
    results: dict[str, EvaluationResult] = {}
    groups: dict[tuple, list[Scenario]] = {}
    for s in scenarios:
        shared = (s.dt, s.duration, s.compensate_deadband)
        groups.setdefault(shared if batch else (*shared, s.name), []).append(s)
    for group in groups.values():
        if batch:
            env = group[0].make_env([s.params for s in group], sensing=[s.sensing for s in group])
            options = {"per_env": [s.reset_options() for s in group]}
            # metrics per scenario below (each has its own warm-up): none from the batch itself
            recording = evaluate(policy, env, seed=[s.seed for s in group], options=options, metrics=(),
                                 policy_name=label).recording
            references = env.current_references()
            for i, s in enumerate(group):
                member = recording.member(i)
                member.metadata.update(scenario=s.describe(), seed=s.seed, warmup=float(s.warmup),
                                       settle_band=float(s.settle_band), stroke_m=float(s.params.stroke),
                                       valve_limit_mm2=float(env.valve_limit[i]),
                                       transition=step_transition(references[i]), references=[repr(references[i])])
                results[s.name] = EvaluationResult(metrics=recording_metrics(member), recording=member)
        else:
            s = group[0]
            env = s.make_env()
            results[s.name] = evaluate(policy, env, seed=s.seed, options=s.reset_options(), warmup=s.warmup,
                                       settle_band=s.settle_band, policy_name=label, scenario=s.describe())
        for s in group:
            table.add(label, s.name, results[s.name].metrics)
    return table, results
