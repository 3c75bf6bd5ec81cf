"""Training of the SB3 agents on ``PAMPosition-v0``: one call (``pam-gym train-rl`` runs it).

:func:`train` builds the training environments of :mod:`controllers.rl.config`
(one native PAM vector env behind :class:`pam_gym.envs.sb3.SB3VecEnv`, its members
alternating nominal and bench plants, random feasible references and masses; actions in
[-1, 1] through Gymnasium's vector ``RescaleAction`` or, for the residual agent,
:class:`ResidualPIDVectorWrapper`;
observations and rewards normalised by ``VecNormalize``), trains the chosen
algorithm with torch on one thread, and every ``eval_every`` steps:

* evaluates the current agent, as an :class:`~controllers.rl.agent.RLAgent`,
  on the fixed validation set through ``pam_gym.evaluation.run_scenarios``
  (the harness every controller goes through; score: mean RMS error, mm);
* keeps the best agent in ``OUT/best`` (an agent folder);
* writes a checkpoint to ``OUT/checkpoint`` (model, replay buffer and normaliser in a folder of
  their own, then ``state.json`` naming it), from which ``resume=True`` continues;
* appends a row to ``OUT/learning_curve.csv``.

One seed gives the same agent bit for bit on one machine (single-threaded
torch, seeded environments; evaluation draws nothing from training's random
streams). A resumed run continues with fresh environment episodes, so it is a
valid continuation but not bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import csv
import logging
import math
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controllers.rl.agent import ObservationNormaliser, RLAgent, save_agent
from controllers.rl.config import (CONTROL_PERIOD, ENVIRONMENT, RESIDUAL_LIMIT, RESIDUAL_PID_GAINS, hyperparameters,
                                   read_json, training_plants, validation_scenarios, write_json)
from controllers.rl.residual import ResidualPIDVectorWrapper
from pam_gym import __version__
from pam_gym.atomic import atomic_path
from pam_gym.evaluation import run_scenarios
from pam_gym.extras import require
from pam_gym.signals.named import random_reference

__all__ = ["train", "make_training_env", "validate", "torch_one_thread", "HYPERPARAMETERS_FILE", "TrainingSetupError",
           "CHECKPOINT_DIR", "has_checkpoint"]

HYPERPARAMETERS_FILE = "hyperparameters.json"
_CURVE_FILE = "learning_curve.csv"
_log = logging.getLogger(__name__)
_SB3_NAMES = {"sac": "SAC", "td3": "TD3", "ppo": "PPO"}
#: The run folder's checkpoint (model, replay buffer, normaliser, ``state.json`` written last).
CHECKPOINT_DIR = "checkpoint"


class TrainingSetupError(ValueError):
    """A run that cannot start as asked (a resume under other settings, no checkpoint to resume, a
    folder that already holds a run): refused before any training."""


def has_checkpoint(out: str | Path) -> bool:
    """Whether the run folder ``out`` holds a checkpoint that ``resume=True`` continues."""
    return (Path(out) / CHECKPOINT_DIR / "state.json").is_file()


def _run_file(path: Path, kind: str) -> dict[str, Any]:
    """A JSON file of the run being resumed; one that is not what it should be refuses the resume."""
    try:
        return read_json(path, kind)
    except ValueError as exc:
        raise TrainingSetupError(f"resume: {exc}") from None


def _differences(saved: Any, asked: Any, where: str) -> list[str]:
    """The entries where a run's saved setting and this call's differ, as 'key: saved -> asked'."""
    if isinstance(saved, dict) and isinstance(asked, dict):
        return [d for key in sorted(set(saved) | set(asked), key=str)
                for d in _differences(saved.get(key), asked.get(key), f"{where}.{key}")]
    return [] if saved == asked else [f"{where}: {saved!r} -> {asked!r}"]


def torch_one_thread() -> None:
    """torch on one thread: several times faster here for these small networks, and reproducible."""
    require("torch", "an RL agent").set_num_threads(1)


def make_training_env(*, residual: bool, seed: int, gamma: float, environment: dict[str, Any] | None = None):
    """The SB3 training environments, seeded with ``seed``: ``VecNormalize(VecMonitor(SB3VecEnv(...)))`` over
    one native vector env of ``n_envs`` members (each member as the scalar env it replaces, bit for bit)."""
    require("stable_baselines3", "training an RL agent")
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from pam_gym.envs import PAMPositionVectorEnv
    from pam_gym.envs.sb3 import SB3VecEnv

    setup = dict(ENVIRONMENT if environment is None else environment)
    plants = training_plants()
    names = list(setup["plants"])
    members = [names[i % len(names)] for i in range(int(setup["n_envs"]))]
    references = {name: random_reference(plants[name][0]) for name in names}
    strokes = sorted({plants[name][0].stroke for name in names})
    if len(strokes) != 1:  # the start positions are drawn from one range for all members
        raise ValueError(f"the training plants {names} have strokes {strokes} m; start_position_fraction needs one")
    low, high = setup["start_position_fraction"]
    env = PAMPositionVectorEnv(len(members), params=[plants[m][0] for m in members],
                               sensing=[plants[m][1] for m in members], dt=setup["dt"], physics_dt=setup["physics_dt"],
                               reference=[references[m] for m in members], episode_seconds=setup["episode_seconds"],
                               mass_range=tuple(setup["mass_range"]),
                               start_position_range=(low * strokes[0], high * strokes[0]),
                               autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    env = (ResidualPIDVectorWrapper(env, RESIDUAL_PID_GAINS, RESIDUAL_LIMIT) if residual
           else gym.wrappers.vector.RescaleAction(env, np.float32(-1.0), np.float32(1.0)))
    venv = VecMonitor(SB3VecEnv(env))
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=setup["normalise_observation"], norm_reward=setup["normalise_reward"],
                        clip_obs=setup["clip_observation"], gamma=gamma)


def _agent_metadata(algorithm: str, residual: bool) -> dict[str, Any]:
    from pam_gym.physics.params import PAMParams

    return {"algorithm": _SB3_NAMES[algorithm], "dt": CONTROL_PERIOD, "residual": residual,
            "action_limit": RESIDUAL_LIMIT if residual else PAMParams().max_valve_area * 1e6,
            "residual_gains": dict(RESIDUAL_PID_GAINS) if residual else None,
            "valve_limit": PAMParams().max_valve_area * 1e6}


def validate(agent: RLAgent, scenarios=None) -> dict[str, Any]:
    """The agent on the validation set through the harness: score (mean RMS error, mm) and per-scenario figures."""
    scenarios = validation_scenarios() if scenarios is None else scenarios
    _, results = run_scenarios(agent, scenarios, name=agent.name)
    rms = {name: float(r.metrics["rms_error_mm"]) for name, r in results.items()}
    chattering = {name: float(r.metrics["action_variation_per_second"]) for name, r in results.items()}
    saturation = {name: float(r.metrics["saturation_fraction"]) for name, r in results.items()}
    return {"score_mm": float(np.mean(list(rms.values()))), "rms_error_mm": rms,
            "action_variation_per_second": chattering, "saturation_fraction": saturation}


def _build_model(algorithm: str, venv, params: dict[str, Any], seed: int, tensorboard: str | None):
    import stable_baselines3
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = dict(params)
    policy_kwargs = {"net_arch": list(kwargs.pop("net_arch"))}
    if "log_std_init" in kwargs:
        policy_kwargs["log_std_init"] = kwargs.pop("log_std_init")
    if "action_noise_std" in kwargs:
        std = kwargs.pop("action_noise_std")
        kwargs["action_noise"] = NormalActionNoise(np.zeros(1), std * np.ones(1))  # SB3 vectorises it per env
    cls = getattr(stable_baselines3, _SB3_NAMES[algorithm])
    return cls("MlpPolicy", venv, seed=seed, device="cpu", policy_kwargs=policy_kwargs, tensorboard_log=tensorboard,
               verbose=0, **kwargs)


def _check_tensorboard(tensorboard: str | None) -> None:
    if tensorboard is None:
        return
    try:
        import tensorboard as _  # noqa: F401
    except ImportError:
        raise ModuleNotFoundError(f"--tensorboard {tensorboard}: TensorBoard logging needs the tensorboard package, "
                                  "which pam-gym does not install (pip install tensorboard), or leave the option "
                                  "out") from None


class _Curve:
    """The learning curve: one row per evaluation, mirrored to a CSV file."""

    def __init__(self, path: Path, scenario_names: list[str], rows: list[dict[str, float]] | None = None) -> None:
        self.path, self.names = path, scenario_names
        self.columns = ["timesteps", "wall_seconds", "score_mm", "mean_action_variation_per_second",
                        *[f"rms_mm {n}" for n in scenario_names]]
        self.rows = list(rows or [])

    @classmethod
    def read(cls, path: Path, scenario_names: list[str]) -> "_Curve":
        try:
            with path.open(newline="") as f:
                rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
        except (OSError, ValueError, TypeError) as exc:  # missing, or a row cut short (None) or not numbers
            raise TrainingSetupError(f"{path} is not a learning curve of this run ({exc})") from None
        return cls(path, scenario_names, rows)

    def add(self, timesteps: int, wall: float, result: dict[str, Any]) -> None:
        row = {"timesteps": float(timesteps), "wall_seconds": wall, "score_mm": result["score_mm"],
               "mean_action_variation_per_second": float(np.mean(list(result["action_variation_per_second"].values())))}
        row.update({f"rms_mm {n}": result["rms_error_mm"][n] for n in self.names})
        self.rows.append(row)
        self.write(self.path)

    def write(self, path: Path) -> None:
        with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            writer.writeheader()
            for row in self.rows:
                writer.writerow({k: repr(row[k]) for k in self.columns})


def train(out: str | Path, *, algorithm: str = "sac", residual: bool = True, steps: int = 300_000, seed: int = 0,
          eval_every: int = 50_000, resume: bool = False, tensorboard: str | None = None,
          overrides: dict[str, Any] | None = None, environment: dict[str, Any] | None = None,
          validation=None, log: Callable[[str], None] | None = None, progress_seconds: float = 30.0) -> dict[str, Any]:
    """Train an agent into the folder ``out``; return the summary (also in ``OUT/best/metadata.json``).

    Args:
        out: run folder (``best/``, ``checkpoint/``, ``hyperparameters.json``, ``learning_curve.csv``).
        algorithm: ``"sac"``, ``"td3"`` or ``"ppo"``.
        residual: learn a correction on top of the fixed PID (:mod:`controllers.rl.residual`).
        steps: total environment steps (transitions over all training envs), >= 1.
        seed: seeds SB3 (torch, numpy) and the training environments.
        eval_every: environment steps between validations and checkpoints, >= 1.
        resume: continue from ``OUT/checkpoint`` (same algorithm and variant).
        tensorboard: folder for TensorBoard logs, or None (``ModuleNotFoundError`` without the tensorboard package).
        overrides: hyper-parameters replacing the defaults of :data:`DEFAULT_HYPERPARAMETERS`.
        environment: replaces :data:`~controllers.rl.config.ENVIRONMENT` (tests use short runs).
        validation: replaces the validation scenarios (tests use short ones).
        log: where progress lines go (default: this module's logger, at INFO).
        progress_seconds: wall time between progress lines [s].
    """
    stable_baselines3 = require("stable_baselines3", "training an RL agent")
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    log = log or _log.info
    if algorithm not in _SB3_NAMES:
        raise ValueError(f"algorithm = {algorithm!r} is not one of {list(_SB3_NAMES)}")
    for name, value, low in (("steps", steps, 1), ("eval_every", eval_every, 1), ("seed", seed, 0)):
        if not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} = {value!r} must be an integer >= {low}")
    _check_tensorboard(tensorboard)
    torch_one_thread()
    out = Path(out)
    checkpoint = out / CHECKPOINT_DIR
    setup = dict(ENVIRONMENT if environment is None else environment)
    scenarios = validation_scenarios() if validation is None else list(validation)
    names = [s.name for s in scenarios]
    params = hyperparameters(algorithm, overrides)
    config = {"format": "pam-gym RL hyper-parameters", "version": 1, "algorithm": algorithm, "residual": residual,
              "seed": seed, "steps": steps, "eval_every": eval_every, "hyperparameters": params,
              "environment": setup, "residual_pid_gains": RESIDUAL_PID_GAINS if residual else None,
              "residual_limit_mm2": RESIDUAL_LIMIT if residual else None,
              "validation": [s.describe() for s in scenarios]}

    if resume:
        if not has_checkpoint(out):
            raise TrainingSetupError(f"resume: {checkpoint} holds no checkpoint (state.json); start without resume")
        saved = _run_file(out / HYPERPARAMETERS_FILE, "run's hyper-parameter file")
        differ = [d for key in ("algorithm", "residual", "hyperparameters", "environment")
                  for d in _differences(saved.get(key), config[key], key)]
        if differ:
            raise TrainingSetupError(f"resume: the run in {out} was made with other settings ({'; '.join(differ)}): "
                                     "resume it with its own, or start a new run in another --out")
        state = _run_file(checkpoint / "state.json", "training checkpoint state")
        files = checkpoint / state.get("files", ".")  # a checkpoint written before generations: its files beside
        for name in ("model.zip", "vecnormalize.pkl"):
            if not (files / name).is_file():
                raise TrainingSetupError(f"resume: {files / name} is missing; the checkpoint cannot be resumed")
        config["seed"] = saved["seed"]
        venv = VecNormalize.load(str(files / "vecnormalize.pkl"),
                                 make_training_env(residual=residual, seed=saved["seed"] + state["timesteps"],
                                                   gamma=params["gamma"], environment=setup).venv)
        model = getattr(stable_baselines3, _SB3_NAMES[algorithm]).load(files / "model.zip", env=venv,
                                                                       device="cpu", tensorboard_log=tensorboard)
        if (files / "replay_buffer.pkl").is_file():
            model.load_replay_buffer(files / "replay_buffer.pkl")
        curve = _Curve.read(out / _CURVE_FILE, names)
        log(f"[train-rl] resuming {out} at {state['timesteps']} of {steps} steps")
    else:
        if has_checkpoint(out):
            raise TrainingSetupError(f"{out} already holds a run (checkpoint/state.json): pass resume=True "
                                  "(--resume) to continue it, or choose another folder")
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / HYPERPARAMETERS_FILE, config)
        state = {"timesteps": 0, "wall_seconds": 0.0, "best_score_mm": math.inf, "best_timesteps": None}
        venv = make_training_env(residual=residual, seed=seed, gamma=params["gamma"], environment=setup)
        model = _build_model(algorithm, venv, params, seed, tensorboard)
        curve = _Curve(out / _CURVE_FILE, names)

    base = _agent_metadata(algorithm, residual)
    started = time.perf_counter() - state["wall_seconds"]

    def evaluate_and_checkpoint(timesteps: int) -> None:
        normaliser = ObservationNormaliser.from_vec_normalize(venv) if venv.norm_obs else None
        agent = RLAgent(model, dt=base["dt"], algorithm=base["algorithm"], normaliser=normaliser,
                        action_limit=base["action_limit"], residual_gains=base["residual_gains"],
                        valve_limit=base["valve_limit"])
        result = validate(agent, scenarios)
        wall = time.perf_counter() - started
        curve.add(timesteps, wall, result)
        if result["score_mm"] < state["best_score_mm"]:
            state.update(best_score_mm=result["score_mm"], best_timesteps=timesteps)
            meta = {**base, "seed": config["seed"], "training_steps": timesteps, "planned_steps": steps,
                    "wall_seconds": wall, "validation_score_mm": result["score_mm"], "validation": result,
                    "hyperparameters": params, "environment": setup, "package_version": __version__,
                    "stable_baselines3_version": stable_baselines3.__version__, "name": agent.name}
            save_agent(out / "best", model, normaliser, meta)
            write_json(out / "best" / HYPERPARAMETERS_FILE, config)
        # A generation's files in a folder of their own, then state.json naming it (one atomic write):
        # a Ctrl-C before that leaves state.json naming the previous generation, whole and consistent.
        generation = f"step-{timesteps:012d}"
        files = checkpoint / generation
        with atomic_path(files / "model.zip") as tmp:
            model.save(tmp)
        if hasattr(model, "replay_buffer"):
            with atomic_path(files / "replay_buffer.pkl") as tmp:
                model.save_replay_buffer(tmp)
        with atomic_path(files / "vecnormalize.pkl") as tmp:
            venv.save(str(tmp))
        state.update(timesteps=timesteps, wall_seconds=wall, files=generation)
        write_json(checkpoint / "state.json", state)
        for old in checkpoint.iterdir():
            if old.is_dir() and old.name != generation:
                shutil.rmtree(old)
            elif old.name in ("model.zip", "replay_buffer.pkl", "vecnormalize.pkl"):  # a pre-generation layout
                old.unlink()
        log(f"[train-rl] {timesteps} steps: validation RMS {result['score_mm']:.3f} mm "
            f"(best {state['best_score_mm']:.3f} mm at {state['best_timesteps']})")

    class Progress(BaseCallback):
        """Validation, checkpoints and the progress line."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = (state["timesteps"] // eval_every + 1) * eval_every
            self.next_line = time.perf_counter() + progress_seconds
            self.rate_mark = (time.perf_counter(), state["timesteps"])

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if n >= self.next_eval:
                evaluate_and_checkpoint(n)
                self.next_eval = (n // eval_every + 1) * eval_every
            now = time.perf_counter()
            if now >= self.next_line:
                t0, n0 = self.rate_mark
                rate = (n - n0) / max(now - t0, 1e-9)
                eta = (steps - n) / rate if rate > 0 else math.inf
                log(f"[train-rl] {n}/{steps} steps ({100 * n / steps:.0f} %), {rate:.0f} steps/s, "
                    f"ETA {eta / 60:.1f} min, best validation RMS {state['best_score_mm']:.3f} mm")
                self.next_line = now + progress_seconds
            return True

    remaining = steps - state["timesteps"]
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Progress(), reset_num_timesteps=not resume,
                    tb_log_name=f"{_SB3_NAMES[algorithm]}{'_residual' if residual else ''}")
    if state["timesteps"] < model.num_timesteps or not curve.rows:
        evaluate_and_checkpoint(model.num_timesteps)
    curve.write(out / "best" / _CURVE_FILE)
    summary = read_json(out / "best" / "metadata.json", "agent metadata file")
    summary["total_wall_seconds"] = state["wall_seconds"]
    summary["total_steps"] = state["timesteps"]
    write_json(out / "best" / "metadata.json", summary)
    log(f"[train-rl] done: {state['timesteps']} steps in {state['wall_seconds'] / 60:.1f} min; best validation RMS "
        f"{state['best_score_mm']:.3f} mm at {state['best_timesteps']} steps -> {out / 'best'}")
    return summary
