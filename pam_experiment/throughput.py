"""Throughput of the environments against Gymnasium peers, measured side by side.

Timings are only meaningful as ratios against a peer run in the same process
on the same machine (``benchmarks/env_throughput.py``, ``pam-gym throughput``).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numba
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from pam_gym.physics.params import PAPER_MAX_VALVE_AREA
from pam_gym.physics import threads

__all__ = ["scalar_steps_per_second", "vector_steps_per_second", "throughput_report", "ThroughputRow",
           "thread_report", "busy_process"]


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


#: The kernels the thread report compares: the serial one, the threaded one on all of numba's
#: threads, and the chooser's pick (pam_gym.physics.threads).
THREAD_CASES = ("serial", "all threads", "chooser")


def busy_process(seconds: float, cpu: int | None = None) -> subprocess.Popen:
    """A Python process that spins on one core for ``seconds`` (then exits by itself), pinned to
    ``cpu`` if given: the other engineer's job of the loaded case. Kill it when done."""
    code = f"import time\nend = time.perf_counter() + {float(seconds)!r}\nwhile time.perf_counter() < end: pass\n"
    process = subprocess.Popen([sys.executable, "-c", code])
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(process.pid, {cpu})
    return process


def _thread_rates(n: int, steps: int) -> dict[str, float]:
    """Env-steps/s of the native vector env at N = n for each of :data:`THREAD_CASES`, in turn."""
    rates = {}
    for case in THREAD_CASES:
        if case == "chooser":
            rates[case] = vector_steps_per_second(_make_pam_vec, n, steps, _pam_actions)
        else:
            count = 1 if case == "serial" else threads.thread_options(numba.config.NUMBA_NUM_THREADS)[-1]
            with threads.fixed_threads(count):
                rates[case] = vector_steps_per_second(_make_pam_vec, n, steps, _pam_actions)
    return rates


def thread_report(n: int = 1024, vector_seconds: float = 1.0, rounds: int = 3,
                  busy_cpu: int | None = None) -> dict[str, object]:
    """The vector env at N = ``n`` on one thread, on all threads and as the chooser runs it, on the
    machine as it is ("idle") and with one core kept busy by :func:`busy_process` ("loaded"),
    the conditions interleaved ``rounds`` times; medians, their ratios to the serial rate, the
    load averages (``os.getloadavg``: 1 min) seen at each measurement and numba's threading layer."""
    probe = vector_steps_per_second(_make_pam_vec, n, 50, _pam_actions)
    steps = max(50, int(vector_seconds * probe / n))
    measured: dict[str, dict[str, list[float]]] = {"idle": {}, "loaded": {}}
    load: dict[str, list[float]] = {"idle": [], "loaded": []}
    for _ in range(rounds):
        for condition in ("idle", "loaded"):
            busy = busy_process(10.0 * vector_seconds + 30.0, busy_cpu) if condition == "loaded" else None
            try:
                if busy is not None:
                    time.sleep(0.2)  # let it start spinning
                load[condition].append(os.getloadavg()[0])
                for case, rate in _thread_rates(n, steps).items():
                    measured[condition].setdefault(case, []).append(rate)
            finally:
                if busy is not None:
                    busy.kill()
                    busy.wait()
    medians = {c: {case: statistics.median(v) for case, v in m.items()} for c, m in measured.items()}
    return {"num_envs": n, "cores": os.cpu_count(), "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "threading_layer": numba.threading_layer(), "steps_per_second": medians,
            "ratio_to_serial": {c: {case: r / m["serial"] for case, r in m.items()} for c, m in medians.items()},
            "load_average_1min": load, "rounds": rounds}


def format_thread_report(report: dict[str, object]) -> str:
    lines = [f"native vector env at N={report['num_envs']}: serial, threaded on all {report['numba_threads']} "
             f"threads ({report['threading_layer']} layer) and the chooser's pick; loaded = one busy process"]
    lines.append(f"{'condition':<10} {'load (1 min)':>12} " + "".join(f"{c + ' steps/s':>22}" for c in THREAD_CASES)
                 + "".join(f"{c + ' / serial':>22}" for c in THREAD_CASES[1:]))
    for condition, rates in report["steps_per_second"].items():
        loads = report["load_average_1min"][condition]
        lines.append(f"{condition:<10} {min(loads):>5.2f}-{max(loads):<6.2f} "
                     + "".join(f"{rates[c]:>22,.0f}" for c in THREAD_CASES)
                     + "".join(f"{report['ratio_to_serial'][condition][c]:>22.2f}" for c in THREAD_CASES[1:]))
    return "\n".join(lines)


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
