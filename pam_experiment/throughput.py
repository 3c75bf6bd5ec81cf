"""Throughput of the environments against Gymnasium peers, measured side by side.

Timings are only meaningful as ratios against a peer run in the same process
on the same machine (``benchmarks/env_throughput.py``, ``pam-gym throughput``).
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA

__all__ = ["scalar_steps_per_second", "vector_steps_per_second", "throughput_report", "ThroughputRow"]


def scalar_steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    """Env steps per second of ``gym.make(env_id)`` with random actions (pre-drawn)."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]
    for k in range(100):  # warm-up (the passive checker's first step, compilation)
        env.step(actions[k])
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def vector_steps_per_second(make, num_envs: int, steps: int, sample, seed: int = 0) -> float:
    """Env-steps per second (N x vector steps / s) of a native vector env with random actions."""
    env = make(num_envs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = [sample(rng, num_envs) for _ in range(64)]
    for k in range(20):
        env.step(actions[k % 64])
    start = time.perf_counter()
    for k in range(steps):
        env.step(actions[k % 64])
    elapsed = time.perf_counter() - start
    env.close()
    return num_envs * steps / elapsed


@dataclass
class ThroughputRow:
    case: str
    pam_gym: float  # steps/s, median over the rounds
    peer: str
    peer_rate: float  # steps/s, median over the rounds
    ratio: float  # median over the rounds of (ours / peer) measured back to back


def _make_pam_vec(n: int):
    return gym.make_vec("PAMPosition-v0", num_envs=n, vectorization_mode="vector_entry_point")


def _pam_actions(rng, n):
    limit = PAPER_MAX_VALVE_AREA * 1e6  # [mm^2], the action space's bound
    return rng.uniform(-limit, limit, (n, 1)).astype(np.float32)


def _cartpole_actions(rng, n):
    return rng.integers(0, 2, n)


def _paired(ours, peer, rounds: int) -> tuple[float, float, float]:
    """Median rates and median paired ratio; the order alternates so that a slow
    drift of the machine's speed does not favour either side."""
    a, b, ratios = [], [], []
    for r in range(rounds):
        if r % 2 == 0:
            x, y = ours(), peer()
        else:
            y, x = peer(), ours()
        a.append(x)
        b.append(y)
        ratios.append(x / y)
    return statistics.median(a), statistics.median(b), statistics.median(ratios)


def throughput_report(scalar_steps: int = 20000, vector_seconds: float = 0.4, rounds: int = 5,
                      sizes: tuple[int, ...] = (1, 16, 256, 1024)) -> list[ThroughputRow]:
    """Steps per second of ours and of the peer, measured back to back ``rounds`` times."""
    rows = [ThroughputRow("scalar gym.make", *_unpack_peer("Pendulum-v1", _paired(
        lambda: scalar_steps_per_second("PAMPosition-v0", scalar_steps),
        lambda: scalar_steps_per_second("Pendulum-v1", scalar_steps), rounds)))]
    for n in sizes:
        # size the run from a short probe so each measurement takes about vector_seconds
        probe = vector_steps_per_second(_make_pam_vec, n, 50, _pam_actions)
        steps = max(50, int(vector_seconds * probe / n))
        rows.append(ThroughputRow(f"vector N={n}", *_unpack_peer("CartPoleVectorEnv", _paired(
            lambda n=n, steps=steps: vector_steps_per_second(_make_pam_vec, n, steps, _pam_actions),
            lambda n=n, steps=steps: vector_steps_per_second(lambda k: CartPoleVectorEnv(num_envs=k), n, steps,
                                                             _cartpole_actions),
            rounds))))
    return rows


def _unpack_peer(name: str, measured: tuple[float, float, float]) -> tuple[float, str, float, float]:
    ours, peer, ratio = measured
    return ours, name, peer, ratio


def format_report(rows: list[ThroughputRow]) -> str:
    lines = [f"{'case':<18} {'pam-gym steps/s':>16} {'peer':<18} {'peer steps/s':>14} {'ratio':>7}"]
    for r in rows:
        lines.append(f"{r.case:<18} {r.pam_gym:>16,.0f} {r.peer:<18} {r.peer_rate:>14,.0f} {r.ratio:>7.2f}")
    return "\n".join(lines)


def run(output: Path | None = None, quick: bool = False) -> list[ThroughputRow]:
    """Measure, print and optionally save (JSON) the throughput table."""
    rows = (throughput_report(scalar_steps=3000, vector_seconds=0.1, rounds=1) if quick
            else throughput_report())
    print("Environment throughput, random actions, same process (ratio = median of pam-gym / peer "
          "measured back to back)")
    print(format_report(rows))
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps([asdict(r) for r in rows], indent=2))
        print(f"saved {output}")
    return rows
