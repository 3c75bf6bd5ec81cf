"""Controller tuning by particle swarm on the evaluation harness (the paper's Section 4).

A :class:`TuningProblem` says which controller parameters to tune (names,
bounds, scale), how to build one batched policy from a whole swarm of
parameter vectors, and on which scenarios to judge it. Its cost evaluates
every particle on every scenario in ONE rollout of the native vector
environment (N = particles x scenarios members), and averages over the scenarios:

    cost = mean_scenarios( objective + saturation_weight * saturation_fraction
                           + chattering_weight * action_variation_per_second )

with the objective ITAE [mm s^2] by default, as in the paper. The rollout is the compiled
:func:`controllers.rollout.rollout` for the controllers it compiles (PID, SMC, PID-DNN without
online learning): the harness's metrics at the plant's speed (the same trajectory; sums in time
order, see its docstring); any other policy runs through :func:`pam_gym.evaluation.evaluate`. Any controller
whose parameters are a vector fits: give a ``factory`` that maps an array of
shape (K, D) to a policy holding K parameter sets (the PID does this with its
per-member gains). The concrete problems are in :mod:`~controllers.tuning.presets`.

The swarm's particles can be split over an executor
(:mod:`pam_gym.evaluation.executors`: local processes, Ray): ``tune(...,
executor=ProcessExecutor(4))``. Each worker rolls out its share of the swarm in
one vector environment; the costs are the same, bit for bit, as in one
process (each particle's plants, seeds and arithmetic do not depend on the
others in its batch). Without an executor, a compiled rollout is split the same way over
threads of this process (its loop releases the GIL) wherever that is measured faster than
one thread (:mod:`pam_gym.physics.threads`: never the slow path on a shared machine).
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numba
import numpy as np

from controllers.pid import PID
from controllers.rollout import compiles, rollout
from controllers.tuning.pso import CONSTRICTION, SwarmProgress, PSOHistory, minimize
from pam_gym.atomic import write_atomic
from pam_gym.evaluation import Scenario, evaluate
from pam_gym.jsonfile import check_header, read_json
from pam_gym.physics import threads

__all__ = ["TuningProblem", "SwarmCost", "TuningResult", "tune", "save_tuned", "load_tuned", "particle_metrics",
           "TUNED_FORMAT", "TUNED_VERSION"]

TUNED_FORMAT = "pam-gym tuned parameters"
TUNED_VERSION = 1


@dataclass
class TuningProblem:
    """What to tune and how to judge it.

    Args:
        name: the controller's name (stored with the result).
        factory: (K, D) parameters -> a policy holding K parameter sets.
        names: the D parameter names. lower, upper: bounds (D,). scale: "linear"/"log" per dimension.
        scenarios: evaluation scenarios (one control period and duration for all), at least one.
        objective: a metric of ``pam_gym.evaluation.metrics.tracking_metrics`` (default "itae").
        saturation_weight, chattering_weight: penalty weights (cost units per unit of
            saturation fraction, and per mm^2/s of action variation).
    """

    name: str
    factory: Callable[[np.ndarray], Any]
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    scenarios: list[Scenario]
    scale: tuple[str, ...] | str = "linear"
    objective: str = "itae"
    saturation_weight: float = 0.0
    chattering_weight: float = 0.0

    def __post_init__(self) -> None:
        self.lower = np.asarray(self.lower, dtype=float)
        self.upper = np.asarray(self.upper, dtype=float)
        if self.lower.shape != (len(self.names),) or self.upper.shape != (len(self.names),):
            raise ValueError(f"lower {self.lower.shape} and upper {self.upper.shape} must have one bound per "
                             f"parameter {self.names}")
        if not self.scenarios:
            raise ValueError("a tuning problem needs at least one scenario")
        timing = {(s.dt, s.duration, s.compensate_deadband) for s in self.scenarios}
        if len(timing) != 1:
            raise ValueError("all tuning scenarios must share dt, duration and compensate_deadband (one batched "
                             f"rollout), got {timing}")
        for name, w in (("saturation_weight", self.saturation_weight), ("chattering_weight", self.chattering_weight)):
            if not (math.isfinite(w) and w >= 0):
                raise ValueError(f"{name} = {w!r} must be >= 0")

    def cost_function(self, executor: Any = None) -> "SwarmCost":
        """The batched cost; ``executor`` (a :class:`pam_gym.evaluation.executors.Executor`)
        splits each swarm over its workers."""
        return SwarmCost(self, executor)

    def describe(self) -> dict[str, Any]:
        """What defines the cost besides the bounds and scale, as JSON data: a tuning checkpoint
        resumes only under the same description (:func:`~controllers.tuning.pso.minimize` checks the
        bounds and scale itself). The factory is code: the controller's name stands for it."""
        return {"controller": self.name, "parameters": list(self.names), "objective": self.objective,
                "saturation_weight": float(self.saturation_weight), "chattering_weight": float(self.chattering_weight),
                "scenarios": [s.describe() for s in self.scenarios]}


class SwarmCost:
    """The batched cost of a problem: (K, D) parameters -> (K,) costs, one rollout per call.

    With an ``executor`` of more than one worker, the particles are split into one
    consecutive share per worker (at least two members each: a one-member rollout
    sums its metrics in another order) and rolled out there.

    Attributes: ``evaluations`` (particles evaluated), ``plant_steps`` (member-steps simulated).
    """

    def __init__(self, problem: TuningProblem, executor: Any = None) -> None:
        self.problem = problem
        self.executor = executor
        self._env = None
        self._size = 0
        self._shares: list[SwarmCost] = []  # one per thread of a split rollout, each with its env
        self.evaluations = 0
        self.plant_steps = 0

    def _env_for(self, k: int):
        s = self.problem.scenarios
        if self._env is None or self._size != k:
            self._env = s[0].make_env([sc.params for _ in range(k) for sc in s],
                                      sensing=[sc.sensing for _ in range(k) for sc in s])
            self._size = k
        return self._env

    def metrics(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics of every (particle, scenario): arrays of shape (K, S)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        k, scen = x.shape[0], self.problem.scenarios
        shares = 1 if self.executor is None else _shares(k, len(scen), int(self.executor.workers))
        if shares > 1:
            parts = self.executor.map(particle_metrics, [(self.problem, part) for part in np.array_split(x, shares)])
            self.evaluations += k
            self.plant_steps += sum(steps for _, steps in parts)
            return {key: np.concatenate([m[key] for m, _ in parts]) for key in parts[0][0]}
        policy = self.problem.factory(np.repeat(x, len(scen), axis=0))
        found: list[tuple[dict[str, np.ndarray], int]] = []
        if self.executor is None and _shares(k, len(scen), numba.get_num_threads()) > 1 and compiles(policy):
            threads.chooser("swarm rollout", k * len(scen)).run(
                lambda: found.append(self.rollout_metrics(x, policy)), lambda: found.append(self._split_rollout(x)))
        else:
            found.append(self.rollout_metrics(x, policy))
        metrics, member_steps = found[0]
        self.evaluations += k
        self.plant_steps += member_steps
        return metrics

    def _split_rollout(self, x: np.ndarray) -> tuple[dict[str, np.ndarray], int]:
        """The swarm in one consecutive share per thread (numba's thread count: the chooser sets it)."""
        parts = np.array_split(x, _shares(x.shape[0], len(self.problem.scenarios), numba.get_num_threads()))
        while len(self._shares) < len(parts):
            self._shares.append(SwarmCost(self.problem))
        with ThreadPoolExecutor(len(parts), thread_name_prefix="swarm-rollout") as pool:
            found = list(pool.map(lambda share, part: share.rollout_metrics(part), self._shares, parts))
        return ({key: np.concatenate([m[key] for m, _ in found]) for key in found[0][0]},
                sum(steps for _, steps in found))

    def rollout_metrics(self, x: np.ndarray, policy: Any = None) -> tuple[dict[str, np.ndarray], int]:
        """Metrics (K, S) of particles ``x`` in one rollout of this cost's env, and its member-steps."""
        k, scen = x.shape[0], self.problem.scenarios
        env = self._env_for(k)
        if policy is None:
            policy = self.problem.factory(np.repeat(x, len(scen), axis=0))
        options = {"per_env": [sc.reset_options() for _ in range(k) for sc in scen]}
        seeds = [sc.seed for _ in range(k) for sc in scen]
        warmup = scen[0].warmup
        p = self.problem
        names = [p.objective] + [name for name, w in (("saturation_fraction", p.saturation_weight),
                                                      ("action_variation_per_second", p.chattering_weight)) if w > 0]
        try:
            metrics = rollout(policy, env, seed=seeds, options=options, warmup=warmup)
        except TypeError:  # a policy the rollout does not compile: the harness runs it
            metrics = evaluate(policy, env, seed=seeds, options=options, warmup=warmup, metrics=names).metrics
        return ({key: np.asarray(metrics[key]).reshape(k, len(scen)) for key in names},
                env.num_members * env.episode_steps)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        m = self.metrics(x)
        p = self.problem
        per_scenario = m[p.objective]
        if p.saturation_weight > 0:
            per_scenario = per_scenario + p.saturation_weight * m["saturation_fraction"]
        if p.chattering_weight > 0:
            per_scenario = per_scenario + p.chattering_weight * m["action_variation_per_second"]
        return np.mean(per_scenario, axis=1)


def _shares(particles: int, scenarios: int, workers: int) -> int:
    """How many consecutive shares a swarm splits into: at most one per worker, with two members
    each at least (a one-member rollout sums its metrics in another order)."""
    return max(1, min(workers, particles if scenarios > 1 else particles // 2))


#: A worker's cost of the problem it was last given, so that its vector environment (slow to build
#: for many plants) is built once per tuning, not once per swarm.
_WORKER_COST: dict[str, SwarmCost] = {}


def particle_metrics(job: tuple[TuningProblem, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    """The metrics of a share ``x`` of a swarm, ``job = (problem, x)``, in one process, and the
    member-steps it simulated: what an executor's worker runs."""
    problem, x = job
    key = json.dumps(problem.describe(), sort_keys=True)
    cost = _WORKER_COST.get(key)
    if cost is None:
        _WORKER_COST.clear()
        cost = _WORKER_COST[key] = SwarmCost(problem)
    cost.problem = problem  # the same description; the factory came with this job
    before = cost.plant_steps
    return cost.metrics(x), cost.plant_steps - before


@dataclass
class TuningResult:
    """Tuned parameters with what they came from."""

    controller: str
    parameters: dict[str, float]
    cost: float
    objective: str
    scenarios: list[dict[str, Any]]
    seed: int | None
    swarm_size: int
    iterations: int
    nfev: int
    seconds: float  # wall time of this run [s]
    history_best: list[float]
    history_mean: list[float]
    history_nfev: list[int]
    total_seconds: float  # wall time of this run and of the runs it resumed from a checkpoint [s]

    def history(self) -> PSOHistory:
        """The convergence record as :class:`~controllers.tuning.pso.PSOHistory` (for ``plot_convergence``)."""
        return PSOHistory(iteration=np.arange(len(self.history_best)), best=np.array(self.history_best),
                              mean=np.array(self.history_mean), nfev=np.array(self.history_nfev))

    def policy(self):
        """The tuned controller (PID only; other controllers build theirs from ``parameters``)."""
        if self.controller != "PID":
            raise ValueError(f"no built-in constructor for {self.controller!r}; use .parameters")
        return PID(**self.parameters)


def tune(problem: TuningProblem, *, swarm_size: int = 30, iterations: int = 50, seed: int | None = 0,
         progress: bool = False, checkpoint: str | Path | None = None, executor: Any = None,
         **pso_options) -> TuningResult:
    """Minimise the problem's cost with :func:`~controllers.tuning.pso.minimize`.

    ``progress``: draw a progress bar (:class:`~controllers.tuning.pso.SwarmProgress`). Other keywords go
    to :func:`~controllers.tuning.pso.minimize` (``resume``, ``stall_iterations``, ``callback`` ...).
    A checkpoint carries :meth:`TuningProblem.describe`: resuming it under other scenarios,
    objective or penalty weights raises :class:`~controllers.tuning.checkpoint.CheckpointError`.
    ``executor``: split each swarm's rollout over its workers (same result, bit for bit).
    The swarm's options default to :data:`~controllers.tuning.pso.CONSTRICTION` rather than
    ``minimize``'s: the setting every shipped tuned file was made with, so that each reproduces.
    """
    cost = problem.cost_function(executor)
    callback = pso_options.pop("callback", None)
    if progress and callback is None:
        callback = SwarmProgress()
    res = minimize(cost, problem.lower, problem.upper, swarm_size=swarm_size, iterations=iterations, seed=seed,
                   scale=problem.scale, callback=callback, checkpoint=checkpoint, problem=problem.describe(),
                   **{**CONSTRICTION, **pso_options})
    return TuningResult(controller=problem.name, parameters=dict(zip(problem.names, map(float, res.x))),
                        cost=float(res.cost), objective=problem.objective,
                        scenarios=[s.describe() for s in problem.scenarios], seed=res.seed, swarm_size=swarm_size,
                        iterations=int(res.nit), nfev=int(res.nfev), seconds=res.elapsed,
                        history_best=[float(v) for v in res.history.best],
                        history_mean=[float(v) for v in res.history.mean],
                        history_nfev=[int(v) for v in res.history.nfev], total_seconds=res.total_elapsed)


def save_tuned(result: TuningResult, path: str | Path) -> None:
    """Write the tuned parameters and their provenance as JSON (human readable)."""
    write_atomic(path, json.dumps({"format": TUNED_FORMAT, "version": TUNED_VERSION, **result.__dict__},
                                  indent=2) + "\n")


def load_tuned(path: str | Path) -> TuningResult:
    """Read what :func:`save_tuned` wrote."""
    data = read_json(path, "pam-gym tuned-parameters file")
    check_header(data, str(path), "pam-gym tuned-parameters file", TUNED_FORMAT, TUNED_VERSION, "tuned-parameters")
    del data["format"], data["version"]
    data.setdefault("total_seconds", data.get("seconds"))  # files from before resumed runs were timed: one run
    return TuningResult(**data)
