"""The training setup of the RL agents: control period, plants, references, hyper-parameters, validation set.

Everything here is data, written beside every trained agent (``hyperparameters.json``)
so that a run can be read, repeated and resumed from its folder alone.

Choices (measured on this plant, see ``docs/rl.md``):

* **Control period 1 ms** (physics at the same 1 ms RK4 step), the period of the
  harness, the PSO-PID and the bench's loop (``Sensing.bench()`` delays the
  command by one period). Credit assignment over the valve -> pressure -> force -> position
  chain (tens of ms) is handled by a discount of 0.995 (a horizon of about
  0.2 s) and, in the residual variant, by the PID, which already closes the loop.
* **Plants**: the training environments alternate between the nominal plant
  and the bench preset (valve lag, dead band, sensor noise, friction, command
  delay), each with the mass drawn from 3-7 kg at every reset, so one agent
  sees both and is robust to the bench's imperfections.
* **References**: :func:`pam_gym.signals.named.random_reference` of each plant
  (random multisines below that plant's speed limits: feasible), from a random
  rest position.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from controllers.pid import HAND_TUNED_GAINS
from pam_gym import jsonfile
from pam_gym.atomic import write_atomic
from pam_gym.evaluation import Scenario
from pam_gym.physics.params import PAMParams
from pam_gym.signals.named import random_reference
from pam_gym.signals.references import MultiSine, Reference, Sine, Trapezoid
from pam_gym.task import Sensing

__all__ = ["ALGORITHMS", "CONTROL_PERIOD", "DEFAULT_HYPERPARAMETERS", "ENVIRONMENT", "RESIDUAL_PID_GAINS",
           "RESIDUAL_LIMIT", "training_plants", "judged_scenarios", "validation_scenarios", "unseen_scenarios",
           "hyperparameters", "write_json", "read_json"]

#: The algorithms ``train`` offers (stable-baselines3 classes of the same names).
ALGORITHMS = ("sac", "td3", "ppo")

#: Control period [s] of every agent trained here (and of its environment).
CONTROL_PERIOD = 1e-3

#: The PID under the residual agent: the hand-tuned gains (error in mm -> mm^2). They track
#: about as well as the PSO-PID's on the validation set with 2-6x less chattering (action
#: variation), so the agent's corrections are measured against a calm base, and the PSO-PID
#: stays an independent peer to compare with.
RESIDUAL_PID_GAINS = dict(HAND_TUNED_GAINS)

#: Largest correction [mm^2] the residual agent adds to the PID (a third of the valve range:
#: enough to shape the transients, too little to undo the PID's hold on the plant).
RESIDUAL_LIMIT = 2.0

#: The training environments (``PAMPosition-v0`` keywords besides the plant and the reference).
ENVIRONMENT = {"dt": CONTROL_PERIOD, "physics_dt": CONTROL_PERIOD, "episode_seconds": 10.0,
               "mass_range": [3.0, 7.0], "start_position_fraction": [0.0, 0.85], "n_envs": 8,
               "plants": ["nominal", "bench"], "reference": "random_reference(plant)",
               "normalise_observation": True, "normalise_reward": True, "clip_observation": 10.0}

_OFF_POLICY = {"buffer_size": 300_000, "learning_starts": 5_000, "batch_size": 256, "tau": 0.005, "gamma": 0.995,
               "train_freq": 1, "gradient_steps": 1, "net_arch": [64, 64]}

#: Per algorithm: SB3 keyword arguments (``net_arch`` goes to ``policy_kwargs``; TD3's
#: ``action_noise_std`` is the std of its Gaussian exploration noise in the [-1, 1] action).
#: SAC explores with gSDE, its noise drawn afresh every 64 steps: white noise at 1 kHz is
#: filtered away by the valve and the pressure dynamics before it moves the mass, so it
#: explores little and costs chattering (measured: docs/rl.md).
DEFAULT_HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "sac": {**_OFF_POLICY, "learning_rate": 3e-4, "ent_coef": "auto", "use_sde": True, "sde_sample_freq": 64},
    "td3": {**_OFF_POLICY, "learning_rate": 1e-3, "policy_delay": 2, "action_noise_std": 0.1},
    "ppo": {"learning_rate": 3e-4, "n_steps": 2048, "batch_size": 512, "n_epochs": 10, "gamma": 0.995,
            "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0, "net_arch": [64, 64], "log_std_init": -1.0},
}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _type_error(name: str, value: Any, default: Any) -> str | None:
    """Why ``value`` cannot replace the hyper-parameter ``name`` whose default is ``default`` (None: it can)."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "must be true or false"
    if name == "ent_coef":  # SAC's: a number or "auto" (with "auto_<initial value>")
        return None if _is_number(value) or (isinstance(value, str) and value.startswith("auto")) else \
            'must be a number or "auto"'
    if isinstance(default, int):
        return None if isinstance(value, int) and not isinstance(value, bool) else "must be an integer"
    if isinstance(default, float):
        return None if _is_number(value) else "must be a finite number"
    if isinstance(default, list):  # net_arch: layer widths
        ok = isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                                                       for v in value)
        return None if ok else "must be a list of positive integers (layer widths)"
    return None if type(value) is type(default) else f"must be a {type(default).__name__}"


def hyperparameters(algorithm: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The default hyper-parameters of ``algorithm`` with ``overrides`` (names and types checked:
    a ``ValueError`` names the first wrong one)."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm = {algorithm!r} is not one of {list(ALGORITHMS)}")
    values = dict(DEFAULT_HYPERPARAMETERS[algorithm])
    unknown = sorted(set(overrides or {}) - set(values))
    if unknown:
        raise ValueError(f"unknown hyper-parameters {unknown} for {algorithm}; known: {sorted(values)}")
    for name, value in (overrides or {}).items():
        why = _type_error(name, value, values[name])
        if why is not None:
            raise ValueError(f"hyper-parameter {name} = {value!r} {why} (default {values[name]!r})")
    values.update(overrides or {})
    return values


def training_plants() -> dict[str, tuple[PAMParams, Sensing]]:
    """The plants, each with its loop's sensing, the training environments alternate between
    (``ENVIRONMENT['plants']``)."""
    return {"nominal": (PAMParams(), Sensing.ideal()), "bench": (PAMParams.bench(), Sensing.bench())}


def _random_signal(params: PAMParams, seed: int) -> MultiSine:
    return random_reference(params).sample(np.random.default_rng(seed))


def _at_rest_on(reference: Reference, params: PAMParams) -> tuple[float, float, float]:
    """The start state (x [m], v [m/s], P [Pa abs]) at rest where ``reference`` starts: these
    signals start inside the stroke, and a jump from the lower stop is not feasible."""
    x0 = float(reference.evaluate(np.array([0.0]))[0][0])
    return (x0, 0.0, float(params.holding_pressure(x0)))


def judged_scenarios(duration: float = 20.0) -> list[Scenario]:
    """The issue's judged cases: the sine and trapezoid (80 % of the stroke) on the nominal plant
    and on the bench preset at 3, 5 and 7 kg."""
    scenarios = []
    for ref in ("sine", "trapezoid"):
        scenarios.append(Scenario(f"{ref} nominal", ref, duration=duration, dt=CONTROL_PERIOD))
        for mass in (3.0, 5.0, 7.0):
            scenarios.append(Scenario(f"{ref} bench {mass:g} kg", ref, params=PAMParams.bench().replace(mass=mass),
                                      duration=duration, dt=CONTROL_PERIOD, sensing=Sensing.bench()))
    return scenarios


def validation_scenarios(duration: float = 20.0) -> list[Scenario]:
    """The fixed validation set: the judged cases (:func:`judged_scenarios`) and two random
    multisines (seeds 101, 102; never drawn in training, whose references come from the env's
    own seeds), starting at rest on their first value."""
    scenarios = judged_scenarios(duration)
    for seed, (params, sensing), label in ((101, training_plants()["nominal"], "nominal"),
                                           (102, training_plants()["bench"], "bench 5 kg")):
        signal = _random_signal(params, seed)
        scenarios.append(Scenario(f"random {seed} {label}", signal, params=params, duration=duration,
                                  dt=CONTROL_PERIOD, state=_at_rest_on(signal, params), sensing=sensing))
    return scenarios


def unseen_scenarios(duration: float = 30.0) -> list[Scenario]:
    """Signals neither training nor validation used, for the final report: a full-stroke slow
    sine, a 0.07 Hz sine over 50 %, a fast trapezoid (2 s rise) and a random multisine
    (seed 9001), each from rest on its first value, on the nominal plant and on the bench preset
    at 3 and 7 kg. All feasible on those plants (``pam_gym.physics.analysis.check_feasible``)."""
    signals = {
        "sine 0.07 Hz": Sine(amplitude=0.025, frequency=0.07, offset=0.045),
        "slow full sine": Sine(amplitude=0.048, frequency=0.025, offset=0.05),
        "fast trapezoid": Trapezoid(low=0.02, high=0.07, rise_time=2.0, high_dwell=4.0, fall_time=6.0,
                                    low_dwell=3.0),
        "random 9001": _random_signal(PAMParams.bench(), 9001),
    }
    plants = {"nominal": (PAMParams(), Sensing.ideal()), "bench 3 kg": (PAMParams.bench(mass=3.0), Sensing.bench()),
              "bench 7 kg": (PAMParams.bench(mass=7.0), Sensing.bench())}
    return [Scenario(f"{name} {label}", ref, params=params, duration=duration, dt=CONTROL_PERIOD,
                     state=_at_rest_on(ref, params), sensing=sensing)
            for name, ref in signals.items() for label, (params, sensing) in plants.items()]


def write_json(path: str | Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON, atomically (floats as Python's repr: they read back exactly)."""
    write_atomic(path, json.dumps(data, indent=2) + "\n")


def read_json(path: str | Path, kind: str) -> dict[str, Any]:
    """The JSON object in the file ``path`` written by :func:`write_json` (``kind`` names it in the
    ``ValueError`` about a file that is not one; a missing file is a ``FileNotFoundError`` naming it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: the {kind} is not there")
    data = jsonfile.read_json(path, kind)
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a {kind}: a JSON {type(data).__name__}, not an object")
    return data
