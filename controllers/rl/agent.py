"""A trained stable-baselines3 agent as a policy like every other controller.

:class:`RLAgent` takes the raw observation of a PAM environment ((8,) or (N, 8)),
normalises it with the statistics saved at training, asks the SB3 model for its
action in [-1, 1] and maps it to mm^2 of valve opening (plain agent: times the
valve limit; residual agent: the PID's opening plus the correction, see
:mod:`controllers.rl.residual`). It runs through ``pam_gym.evaluation`` on the
scalar, the vector and the hardware environment; ``attach`` refuses an
environment whose control period is not the one the agent learned at.

An agent folder (written by :func:`save_agent`, read by :func:`load_agent`) holds
``model.zip`` (SB3), ``normaliser.json`` (the observation statistics),
``metadata.json`` (algorithm, control period, action scaling, residual PID,
provenance), ``hyperparameters.json`` and ``learning_curve.csv``.
stable-baselines3 is imported only when a model is loaded.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from controllers.base import Policy
from controllers.rl.config import read_json, write_json
from controllers.rl.residual import make_pid, residual_opening
from pam_gym.atomic import atomic_path
from pam_gym.jsonfile import check_header
from pam_gym.envs.interface import pam_interface
from pam_gym.extras import require
from pam_gym.task import OBSERVATION
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["ObservationNormaliser", "RLAgent", "load_agent", "save_agent", "pretrained", "ship", "PRETRAINED_DIR",
           "AGENT_FORMAT", "read_metadata"]

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
AGENT_FORMAT = "pam-gym RL agent"
_SB3_CLASSES = {"SAC": "SAC", "TD3": "TD3", "PPO": "PPO"}


class ObservationNormaliser:
    """``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``: SB3 ``VecNormalize``'s formula, saved as JSON.

    Args:
        mean, var: per observation entry (in the environment's scaled units).
        clip: bound of the normalised values.
        epsilon: added to the variance.
        count: samples the statistics were estimated from (kept for resumed training).
    """

    def __init__(self, mean: np.ndarray, var: np.ndarray, clip: float = 10.0, epsilon: float = 1e-8,
                 count: float = 0.0) -> None:
        self.mean = np.asarray(mean, dtype=np.float64).copy()
        self.var = np.asarray(var, dtype=np.float64).copy()
        if self.mean.shape != self.var.shape or self.mean.ndim != 1:
            raise ValueError(f"mean {self.mean.shape} and var {self.var.shape} must be 1-D of the same length")
        if not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.var)) and np.all(self.var >= 0)):
            raise ValueError("normaliser statistics must be finite with var >= 0")
        if not (clip > 0 and epsilon > 0):
            raise ValueError(f"clip = {clip!r} and epsilon = {epsilon!r} must be positive")
        self.clip, self.epsilon, self.count = float(clip), float(epsilon), float(count)

    @classmethod
    def from_vec_normalize(cls, venv: Any) -> "ObservationNormaliser":
        """A snapshot of a ``VecNormalize``'s observation statistics."""
        rms = venv.obs_rms
        return cls(rms.mean, rms.var, clip=venv.clip_obs, epsilon=venv.epsilon, count=rms.count)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "clip": self.clip, "epsilon": self.epsilon,
                "count": self.count}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> "ObservationNormaliser":
        """What :meth:`to_dict` gave; a ``ValueError`` naming ``source`` and the fault otherwise."""
        missing = [k for k in ("mean", "var", "clip", "epsilon", "count") if k not in data]
        if missing:
            raise ValueError(f"{source} is not an observation normaliser: it lacks {missing}")
        try:
            return cls(data["mean"], data["var"], clip=data["clip"], epsilon=data["epsilon"], count=data["count"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None


class RLAgent(Policy):
    """An SB3 model as a PAM policy: raw observation in, valve opening [mm^2] out.

    Args:
        model: a stable-baselines3 model (SAC, TD3, PPO) trained on actions in [-1, 1].
        dt: the control period it was trained at [s].
        algorithm: ``"SAC"``, ``"TD3"`` or ``"PPO"``.
        normaliser: the observation statistics (None: the observation as it is).
        action_limit: the opening [mm^2] at action 1: the valve limit (plain) or the residual limit.
        residual_gains: the fixed PID's gains (mm -> mm^2) of a residual agent; None for a plain one.
        valve_limit: saturation of the output [mm^2] until ``attach`` takes the environment's.
        metadata: provenance (training steps, seed, validation score ...), kept as given.
    """

    def __init__(self, model: Any, *, dt: float, algorithm: str, normaliser: ObservationNormaliser | None,
                 action_limit: float, residual_gains: dict[str, float] | None = None,
                 valve_limit: float = PAPER_MAX_VALVE_AREA * 1e6, metadata: dict[str, Any] | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} s must be positive and finite")
        if not (math.isfinite(action_limit) and action_limit > 0):
            raise ValueError(f"action_limit = {action_limit!r} mm^2 is outside the allowed range (0, inf)")
        if normaliser is not None and normaliser.mean.size != OBSERVATION.size:
            raise ValueError(f"the normaliser has {normaliser.mean.size} entries; the observation has "
                             f"{OBSERVATION.size}: {list(OBSERVATION.names)}")
        super().__init__(dt=dt, valve_limit=valve_limit)
        self.model = model
        self.algorithm = algorithm.upper()
        self.normaliser = normaliser
        self.action_limit = float(action_limit)
        self.residual_gains = None if residual_gains is None else dict(residual_gains)
        self.metadata = dict(metadata or {})
        self.pid = None if residual_gains is None else make_pid(residual_gains, dt, valve_limit)
        self._deterministic = True

    @property
    def residual(self) -> bool:
        return self.pid is not None

    @property
    def name(self) -> str:
        return f"RL ({self.algorithm}{', residual' if self.residual else ''})"

    def __repr__(self) -> str:
        base = f", residual on PID{tuple(self.residual_gains.values())}" if self.residual else ""
        return f"RLAgent({self.algorithm}, dt={self.dt:g} s, action_limit={self.action_limit:g} mm^2{base})"

    # ------------------------------------------------------------ environment
    def attach(self, env: Any) -> "RLAgent":
        """As :meth:`Policy.attach`, after checking the control period and the observation layout:
        an agent acts at the period it learned at (``ValueError`` naming both periods otherwise)."""
        iface = pam_interface(env)
        env_dt = float(iface.dt)
        if abs(env_dt - self.dt) > 1e-9 * self.dt:
            raise ValueError(f"{self.name} was trained at a control period dt = {self.dt:g} s; the environment "
                             f"runs at dt = {env_dt:g} s: make the environment with dt={self.dt:g}")
        layout = iface.observation_layout
        if tuple(layout.names) != tuple(OBSERVATION.names) or not np.array_equal(layout.scales, OBSERVATION.scales):
            raise ValueError(f"{self.name} was trained on the observation {list(OBSERVATION.names)} with scales "
                             f"{list(OBSERVATION.scales)}; the environment has {list(layout.names)} with scales "
                             f"{list(layout.scales)}")
        super().attach(env)
        if self.pid is not None:
            self.pid = make_pid(self.residual_gains, self.dt, self.valve_limit)
            self._batch = None  # the new PID allocates its memory on the next call
        return self

    # ----------------------------------------------------------------- memory
    def _allocate(self, n: int) -> None:
        if self.pid is not None:
            self.pid.reset()

    def _reset_members(self, mask: np.ndarray) -> None:
        if self.pid is not None:
            self.pid.reset(mask)

    # ---------------------------------------------------------------- predict
    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Valve opening [mm^2] for a raw observation (8,) -> (1,) or a batch (N, 8) -> (N, 1);
        ``deterministic=False`` samples the trained policy's exploration instead."""
        self._deterministic = bool(deterministic)
        return super().predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def unit_action(self, obs: np.ndarray) -> np.ndarray:
        """The model's action in [-1, 1], (N,), for raw observations (N, 8)."""
        x = obs if self.normaliser is None else self.normaliser(obs)
        action, _ = self.model.predict(x, deterministic=self._deterministic)
        return np.asarray(action, dtype=np.float64).reshape(obs.shape[0])

    def _act(self, obs: np.ndarray) -> np.ndarray:
        a = self.unit_action(obs)
        if self.pid is None:
            return self.action_limit * a
        return residual_opening(self.pid, obs, a.astype(np.float32), self.action_limit)


# ------------------------------------------------------------------ agent files
def save_agent(folder: str | Path, model: Any, normaliser: ObservationNormaliser | None,
               metadata: dict[str, Any]) -> Path:
    """Write an agent folder: ``model.zip``, ``normaliser.json``, ``metadata.json``.

    ``metadata`` must hold ``algorithm``, ``dt`` [s], ``action_limit`` [mm^2],
    ``residual_gains`` (or None) and ``valve_limit`` [mm^2]; the rest is provenance."""
    missing = [k for k in ("algorithm", "dt", "action_limit", "residual_gains", "valve_limit") if k not in metadata]
    if missing:
        raise ValueError(f"agent metadata lacks {missing}")
    folder = Path(folder)
    with atomic_path(folder / "model.zip") as tmp:
        model.save(tmp)
    if normaliser is not None:
        write_json(folder / "normaliser.json", normaliser.to_dict())
    elif (folder / "normaliser.json").exists():
        (folder / "normaliser.json").unlink()
    write_json(folder / "metadata.json", {"format": AGENT_FORMAT, "version": 1, **metadata,
                                          "normalised_observation": normaliser is not None})
    return folder


def load_agent(folder: str | Path) -> RLAgent:
    """The agent saved in ``folder`` (by :func:`save_agent` / ``pam-gym train-rl``)."""
    from controllers.rl.training import torch_one_thread

    stable_baselines3 = require("stable_baselines3", "loading an RL agent")

    torch_one_thread()
    folder = Path(folder)
    meta_path = folder / "metadata.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{folder} is not an agent folder: it has no metadata.json")
    meta = read_metadata(meta_path)
    algorithm = meta["algorithm"].upper()
    model_path, norm_path = folder / "model.zip", folder / "normaliser.json"
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path} is missing: the agent's network is not there")
    if meta["normalised_observation"] and not norm_path.is_file():  # acting on raw observations would be nonsense
        raise FileNotFoundError(f"{norm_path} is missing: {meta_path} says the agent was trained on normalised "
                                "observations")
    normaliser = (ObservationNormaliser.from_dict(read_json(norm_path, "observation normaliser"), str(norm_path))
                  if meta["normalised_observation"] else None)
    try:
        model = getattr(stable_baselines3, _SB3_CLASSES[algorithm]).load(model_path, device="cpu")
    except Exception as exc:  # SB3 raises what its zip and pickle readers raise (BadZipFile, KeyError, EOFError ...)
        raise ValueError(f"{model_path} is not a stable-baselines3 {algorithm} model: {type(exc).__name__}: {exc}") \
            from None
    return RLAgent(model, dt=float(meta["dt"]), algorithm=algorithm, normaliser=normaliser,
                   action_limit=float(meta["action_limit"]), residual_gains=meta["residual_gains"],
                   valve_limit=float(meta["valve_limit"]), metadata=meta)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """An agent folder's ``metadata.json``, its fields checked (``ValueError`` naming the file and the
    field otherwise). ``normalised_observation`` is filled in for agents saved before it was written:
    from the training environment's setting, else whether a ``normaliser.json`` lies beside it."""
    meta = read_json(path, "RL agent metadata file")
    check_header(meta, str(path), "RL agent metadata file", AGENT_FORMAT, 1, "agent metadata")
    algorithm = meta.get("algorithm")
    if not isinstance(algorithm, str) or algorithm.upper() not in _SB3_CLASSES:
        raise ValueError(f"{path}: algorithm {algorithm!r} is not one of {list(_SB3_CLASSES)}")
    for key in ("dt", "action_limit", "valve_limit"):
        value = meta.get(key)
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                and value > 0):
            raise ValueError(f"{path}: {key} = {value!r} must be a positive number ({'s' if key == 'dt' else 'mm^2'})")
    gains = meta.get("residual_gains", "missing")
    if gains is not None and not (isinstance(gains, dict) and set(gains) == {"kp", "ki", "kd"}
                                  and all(isinstance(v, (int, float)) for v in gains.values())):
        raise ValueError(f"{path}: residual_gains = {gains!r} must be null (a plain agent) or "
                         '{"kp": ..., "ki": ..., "kd": ...}')
    if "normalised_observation" not in meta:
        environment = meta.get("environment")
        meta["normalised_observation"] = (bool(environment["normalise_observation"])
                                          if isinstance(environment, dict) and "normalise_observation" in environment
                                          else (Path(path).parent / "normaliser.json").is_file())
    elif not isinstance(meta["normalised_observation"], bool):
        raise ValueError(f"{path}: normalised_observation = {meta['normalised_observation']!r} must be true or false")
    return meta


def pretrained() -> RLAgent:
    """The agent shipped with the package (``controllers/rl/pretrained``; see ``docs/rl.md``)."""
    if not (PRETRAINED_DIR / "metadata.json").is_file():
        raise FileNotFoundError(f"no shipped agent in {PRETRAINED_DIR}; train one with pam-gym train-rl --ship")
    return load_agent(PRETRAINED_DIR)


def ship(folder: str | Path, destination: str | Path = PRETRAINED_DIR) -> Path:
    """Copy an agent folder's files into ``destination`` (default: the package's pretrained agent)."""
    source, destination = Path(folder), Path(destination)
    destination.mkdir(parents=True, exist_ok=True)
    for name in ("model.zip", "normaliser.json", "metadata.json", "hyperparameters.json", "learning_curve.csv"):
        if (source / name).is_file():
            shutil.copyfile(source / name, destination / name)
    return destination
