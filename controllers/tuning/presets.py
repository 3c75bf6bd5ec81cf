"""The concrete tuning problems: the paper's PSO-PID and the PID-DNN's PID gains, on one footing.

:func:`piddnn_problem` is :func:`pid_problem`'s twin: the same parameter names,
bounds and log scale for kp, ki, kd, the same scenarios, objective and penalty
weights; only the factory differs (it builds one batched :class:`PIDDNN` around
a fixed trained network). Tune both with :func:`~controllers.tuning.problem.tune`
and the same swarm size, iterations and seed and the comparison is fair.
:func:`bench_scenarios` and :data:`COST_WEIGHTS` are the shipped network's tuning set-up.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from controllers.pid import PID
from controllers.pid_dnn.controller import PIDDNN
from controllers.pid_dnn.model import DNN
from controllers.tuning.problem import TuningProblem, TuningResult, tune
from pam_gym.evaluation import Scenario
from pam_gym.physics.params import PAMParams
from pam_gym.task import Sensing

__all__ = ["default_scenarios", "bench_scenarios", "pid_problem", "tune_pid", "piddnn_problem", "fair_pid_problem",
           "COST_WEIGHTS", "PID_BOUNDS"]

#: ITAE [mm s^2] + 10 x saturation fraction + 0.01 x action variation [mm^2/s] (cost units).
COST_WEIGHTS = {"saturation_weight": 10.0, "chattering_weight": 0.01}
#: kp [mm^2/mm], ki [mm^2/(mm s)], kd [mm^2 s/mm]: two to three decades each, searched on a log scale.
PID_BOUNDS = {"lower": (0.1, 0.1, 0.001), "upper": (30.0, 300.0, 3.0)}


def default_scenarios(duration: float = 20.0) -> list[Scenario]:
    """The paper-style sine (0 to 80 mm at 0.05 Hz) on masses of 3, 5 and 7 kg."""
    return [Scenario(f"sine {m:g} kg", "sine", PAMParams(mass=m), duration=duration) for m in (3.0, 5.0, 7.0)]


def bench_scenarios(duration: float = 20.0, masses: Sequence[float] = (3.0, 5.0, 7.0),
                    reference: str = "sine", compensate_deadband: bool = False) -> list[Scenario]:
    """The built-in ``sine`` (0-80 mm at 0.05 Hz) on ``PAMParams.bench(mass=m)`` with ``Sensing.bench()`` for
    each mass [kg] (with the valve's dead band jumped: ``compensate_deadband``)."""
    return [Scenario(f"{reference} {m:g} kg", reference, PAMParams.bench(mass=float(m)), duration=duration,
                     compensate_deadband=compensate_deadband, sensing=Sensing.bench()) for m in masses]


def _pid_factory(x: np.ndarray) -> PID:
    return PID(kp=x[:, 0], ki=x[:, 1], kd=x[:, 2])


def pid_problem(scenarios: Sequence[Scenario] | None = None, lower=PID_BOUNDS["lower"], upper=PID_BOUNDS["upper"],
                **kwargs) -> TuningProblem:
    """The paper's "optimal PID": kp [mm^2/mm], ki [mm^2/(mm s)], kd [mm^2 s/mm] by ITAE over
    ``scenarios`` (default: :func:`default_scenarios`).

    The bounds span two to three decades each and are searched on a log scale
    (gains matter by their ratio); ``scale="linear"`` overrides it."""
    kwargs.setdefault("scale", "log")
    return TuningProblem("PID", _pid_factory, ("kp", "ki", "kd"), np.array(lower), np.array(upper),
                         scenarios=list(scenarios) if scenarios is not None else default_scenarios(), **kwargs)


def tune_pid(scenarios: Sequence[Scenario] | None = None, *, swarm_size: int = 30, iterations: int = 50,
             seed: int | None = 0, progress: bool = False, **kwargs) -> TuningResult:
    """The paper's "optimal PID": PSO on ITAE over ``scenarios`` (default: sine at 3, 5, 7 kg)."""
    problem_keys = {"lower", "upper", "objective", "saturation_weight", "chattering_weight", "scale"}
    problem = pid_problem(scenarios, **{k: v for k, v in kwargs.items() if k in problem_keys})
    return tune(problem, swarm_size=swarm_size, iterations=iterations, seed=seed, progress=progress,
                **{k: v for k, v in kwargs.items() if k not in problem_keys})


class _PIDDNNFactory:
    """(K, D) -> a PIDDNN holding K gain sets (D = 3: kp, ki, kd; D = 4: and eta)."""

    def __init__(self, network: DNN, fixed: dict[str, Any]) -> None:
        self.network = network
        self.fixed = dict(fixed)

    def __call__(self, x: np.ndarray) -> PIDDNN:
        x = np.atleast_2d(x)
        kwargs = dict(self.fixed)
        if x.shape[1] == 4:
            kwargs["eta"] = x[:, 3]
        return PIDDNN(self.network, kp=x[:, 0], ki=x[:, 1], kd=x[:, 2], **kwargs)


def piddnn_problem(network: DNN, scenarios: Sequence[Scenario] | None = None, *, tune_eta: bool = False,
                   eta_bounds: tuple[float, float] = (1e-6, 1e-2), fixed: dict[str, Any] | None = None,
                   lower=PID_BOUNDS["lower"], upper=PID_BOUNDS["upper"], **kwargs) -> TuningProblem:
    """kp, ki, kd (and eta with ``tune_eta``) of a PID-DNN around ``network``, over ``scenarios``
    (default: :func:`bench_scenarios`).

    ``fixed``: further PIDDNN keywords held constant (``u_history``, ``dnn_gain`` ...).
    Other keywords (objective, penalty weights, scale) as :class:`TuningProblem`.
    """
    names = ("kp", "ki", "kd") + (("eta",) if tune_eta else ())
    lo = tuple(lower) + ((eta_bounds[0],) if tune_eta else ())
    hi = tuple(upper) + ((eta_bounds[1],) if tune_eta else ())
    kwargs.setdefault("scale", "log")
    return TuningProblem("PID-DNN", _PIDDNNFactory(network, fixed or {}), names, np.array(lo), np.array(hi),
                         scenarios=list(scenarios) if scenarios is not None else bench_scenarios(), **kwargs)


def fair_pid_problem(scenarios: Sequence[Scenario] | None = None, **kwargs) -> TuningProblem:
    """The PSO-PID on the same scenarios, bounds and cost as :func:`piddnn_problem`'s defaults."""
    return pid_problem(list(scenarios) if scenarios is not None else bench_scenarios(), **PID_BOUNDS,
                       **{**COST_WEIGHTS, **kwargs})
