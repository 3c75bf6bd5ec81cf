"""Training throughput of ``pam-gym train-rl``'s environments: SB3VecEnv over one native vector env
against the DummyVecEnv of scalar envs it replaced, side by side in one run.

Both are built from :mod:`controllers.rl.config` (8 members alternating the nominal and the
bench plant, random references, the residual PID, ``VecNormalize``; the same seed, so the same
transitions bit for bit) and run with the same algorithm and settings, in turn, the order swapped
at each repeat. Rates are environment steps (transitions over all members) per second of wall time
and of CPU time (the best of the repeats), torch on one thread:

* **env only**: ``step`` with random actions, no learning;
* **SAC collecting**: ``learn`` before ``learning_starts`` (acting, storing, no gradient step);
* **SAC learning**: ``learn`` after it (one gradient step per vector step, the default);
* **PPO**: ``learn`` with ``n_steps`` cut to 256 (a rollout of 2048 transitions, then its epochs).

``--quick`` is a smoke run whose rates mean nothing.

    python benchmarks/rl_throughput.py [--steps 2000] [--repeat 2] [--output rl_throughput.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.rl.config import ENVIRONMENT, RESIDUAL_LIMIT, RESIDUAL_PID_GAINS, hyperparameters, training_plants
from controllers.rl.residual import ResidualPIDWrapper
from controllers.rl.training import make_training_env, torch_one_thread
from pam_gym.envs import PAMPositionEnv
from pam_gym.signals.named import random_reference


def dummy_training_env(*, residual: bool, seed: int, gamma: float, environment: dict[str, Any] | None = None):
    """What ``make_training_env`` built before SB3VecEnv: ``VecNormalize(DummyVecEnv([...]))`` of
    scalar envs, each behind ``Monitor`` and the residual PID (or ``RescaleAction``)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    setup = dict(ENVIRONMENT if environment is None else environment)
    plants, names = training_plants(), list(setup["plants"])
    low, high = setup["start_position_fraction"]

    def make(i: int) -> gym.Env:
        params, sensing = plants[names[i % len(names)]]
        env = PAMPositionEnv(params=params, sensing=sensing, dt=setup["dt"], physics_dt=setup["physics_dt"],
                             reference=random_reference(params), episode_seconds=setup["episode_seconds"],
                             mass_range=tuple(setup["mass_range"]),
                             start_position_range=(low * params.stroke, high * params.stroke))
        env = (ResidualPIDWrapper(env, RESIDUAL_PID_GAINS, RESIDUAL_LIMIT) if residual
               else gym.wrappers.RescaleAction(env, -1.0, 1.0))
        return Monitor(env)

    venv = DummyVecEnv([lambda i=i: make(i) for i in range(int(setup["n_envs"]))])
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=setup["normalise_observation"], norm_reward=setup["normalise_reward"],
                        clip_obs=setup["clip_observation"], gamma=gamma)


PATHS = {"DummyVecEnv": dummy_training_env, "SB3VecEnv": make_training_env}


def _model(algorithm: str, venv, overrides: dict[str, Any]):
    import stable_baselines3

    kwargs = hyperparameters(algorithm, overrides)
    policy_kwargs = {"net_arch": list(kwargs.pop("net_arch"))}
    if "log_std_init" in kwargs:
        policy_kwargs["log_std_init"] = kwargs.pop("log_std_init")
    return getattr(stable_baselines3, algorithm.upper())("MlpPolicy", venv, seed=0, device="cpu",
                                                         policy_kwargs=policy_kwargs, verbose=0, **kwargs)


class Clock:
    """Wall and CPU time of a stretch (everything here runs on one thread: its CPU time is what the
    load of a shared machine does not change much)."""

    def __enter__(self) -> "Clock":
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu


def env_only(make, steps: int) -> tuple[int, Clock]:
    venv = make(residual=True, seed=0, gamma=0.995)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps // venv.num_envs, venv.num_envs, 1))
    actions = actions.astype(np.float32)
    with Clock() as clock:
        for a in actions:
            venv.step(a)
    return len(actions) * venv.num_envs, clock


def learning(make, algorithm: str, steps: int, overrides: dict[str, Any], warm: int = 0) -> tuple[int, Clock]:
    """Environment steps of ``learn`` and their time, after ``warm`` steps not counted."""
    model = _model(algorithm, make(residual=True, seed=0, gamma=0.995), overrides)
    if warm:
        model.learn(total_timesteps=warm)
    done = model.num_timesteps
    with Clock() as clock:
        model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return model.num_timesteps - done, clock


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="environment steps timed per case, path and repeat")
    parser.add_argument("--repeat", type=int, default=2, help="runs of each case and path (best rate kept)")
    parser.add_argument("--output", default="rl_throughput.json", help="JSON report")
    parser.add_argument("--quick", action="store_true", help="smoke run: 64 steps, small networks, one run")
    args = parser.parse_args(argv)
    torch_one_thread()
    steps, repeat = (64, 1) if args.quick else (args.steps, args.repeat)
    small = {"net_arch": [8, 8]} if args.quick else {}
    rollout = {"n_steps": 8, "batch_size": 64} if args.quick else {"n_steps": 256, "batch_size": 512}
    cases = {
        "env only": lambda make: env_only(make, steps),
        "SAC collecting": lambda make: learning(make, "sac", steps, {**small, "learning_starts": steps + 64}),
        "SAC learning": lambda make: learning(make, "sac", steps, {**small, "learning_starts": 64}, warm=64),
        "PPO": lambda make: learning(make, "ppo", steps, {**small, **rollout}),
    }
    rows = []
    print(f"environment steps per second of wall time | of CPU time, {ENVIRONMENT['n_envs']} members, best of "
          f"{repeat} runs of {steps} steps (load average {os.getloadavg()[0]:.1f})")
    print(f"{'case':<16}{'DummyVecEnv':>13}{'SB3VecEnv':>12}{'ratio':>8} |{'DummyVecEnv':>13}{'SB3VecEnv':>12}"
          f"{'ratio':>8}")
    for case, run in cases.items():
        rates = {clock: dict.fromkeys(PATHS, 0.0) for clock in ("wall", "cpu")}
        for run_index in range(repeat):  # the paths in turn, the order swapped each time; the best rate
            for path in (list(PATHS) if run_index % 2 == 0 else list(PATHS)[::-1]):
                n, clock = run(PATHS[path])
                for name in rates:
                    rates[name][path] = max(rates[name][path], n / getattr(clock, name))
        row = {"case": case}
        for name, rate in rates.items():
            row[name] = {**rate, "ratio": rate["SB3VecEnv"] / rate["DummyVecEnv"]}
        rows.append(row)
        print(f"{case:<16}" + " |".join(f"{row[name]['DummyVecEnv']:>13.0f}{row[name]['SB3VecEnv']:>12.0f}"
                                        f"{row[name]['ratio']:>7.2f}x" for name in rates))
    report = {"steps": steps, "repeat": repeat, "n_envs": ENVIRONMENT["n_envs"],
              "load_average_1min": os.getloadavg()[0], "env_steps_per_second": rows}
    with open(args.output, "w") as f:
        json.dump(report, f, indent=1)
        f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
