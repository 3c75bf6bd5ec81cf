"""PID tuning by ITAE: our batched path against a naive path, side by side.

* batched: ``controllers.tuning.tune_pid`` — our PSO, the whole swarm on every
  scenario in one native vector environment per iteration;
* naive: pyswarms' ``GlobalBestPSO`` (same swarm size and coefficients) whose cost
  loops over the particles and runs one ``gym.make("PAMPosition-v0")`` episode per
  particle and scenario through the same harness (``pam_gym.evaluation.evaluate``).

Reported: the wall time of the full batched run (30 particles x 50 iterations on
3 scenarios of 20 s by default), the evaluation throughput of both paths on the
same particles, and the wall time of each path to reach a target ITAE (the best
cost the batched run had after ``--target-iteration`` iterations). The naive
time to target needs pyswarms (``pip install pyswarms``): without it that row
is skipped with a message. ``--quick`` (a smoke test, seconds): 6 particles x
3 iterations on scenarios of 1 s, the target after 2 iterations.

    python benchmarks/tuning_speed.py [--quick] [--output results/tuning_speed.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import pam_gym  # noqa: F401
from controllers import PID
from controllers.tuning import default_scenarios, pid_problem, tune_pid
from pam_gym.evaluation import evaluate


class _Reached(Exception):
    pass


def naive_cost(scenarios):
    """Per particle, per scenario: a fresh gym.make environment and one scalar episode."""
    def cost(x: np.ndarray) -> np.ndarray:
        out = np.empty(len(x))
        for k, gains in enumerate(x):
            itae = []
            for s in scenarios:
                env = gym.make("PAMPosition-v0", params=s.params, dt=s.dt, episode_seconds=s.duration)
                r = evaluate(PID(*gains), env, seed=s.seed, options=s.reset_options(), metrics=["itae"])
                itae.append(r.metrics["itae"])
                env.close()
            out[k] = np.mean(itae)
        return out
    return cost


def naive_time_to_target(scenarios, target, swarm, lower, upper, seed, max_seconds):
    """Wall time [s] until pyswarms' best cost <= target (inf if not within max_seconds)."""
    import pyswarms as ps

    inner = naive_cost(scenarios)
    start = time.perf_counter()
    best = [np.inf]

    def cost(x):
        c = inner(x)
        best[0] = min(best[0], float(np.min(c)))
        if best[0] <= target:
            raise _Reached
        if time.perf_counter() - start > max_seconds:
            raise TimeoutError
        return c

    np.random.seed(seed)  # pyswarms draws from numpy's global generator
    optimizer = ps.single.GlobalBestPSO(n_particles=swarm, dimensions=len(lower),
                                        options={"c1": 1.49618, "c2": 1.49618, "w": 0.7298},
                                        bounds=(np.asarray(lower), np.asarray(upper)))
    try:
        optimizer.optimize(cost, iters=1000, verbose=False)
    except _Reached:
        return time.perf_counter() - start, best[0]
    except TimeoutError:
        return float("inf"), best[0]
    return float("inf"), best[0]


#: The runs of the full benchmark and of --quick (a smoke test): scenario duration [s], swarm size,
#: iterations, the iteration whose best cost is the target, and the naive path's time limit [s].
FULL = {"duration": 20.0, "swarm": 30, "iterations": 50, "target_iteration": 3, "max_naive_seconds": 1200.0}
QUICK = {"duration": 1.0, "swarm": 6, "iterations": 3, "target_iteration": 2, "max_naive_seconds": 3.0}


def parse_args() -> argparse.Namespace:
    """The options, those not given taken from FULL or, with --quick, from QUICK."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="6 particles x 3 iterations on 1 s scenarios")
    parser.add_argument("--swarm", type=int, help="particles (default 30)")
    parser.add_argument("--iterations", type=int, help="iterations of the batched run (default 50)")
    parser.add_argument("--target-iteration", type=int,
                        help="the target ITAE is the batched run's best after this many iterations (default 3)")
    parser.add_argument("--max-naive-seconds", type=float, help="time limit of the naive path [s] (default 1200)")
    parser.add_argument("--output", type=Path, default=Path("results/tuning_speed.json"), help="JSON file")
    args = parser.parse_args()
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    if not 0 <= args.target_iteration <= args.iterations:
        parser.error(f"--target-iteration {args.target_iteration} is outside the allowed range "
                     f"[0, {args.iterations}] (the iterations of the batched run)")
    return args


def swarm_evaluation_times(problem, scenarios, swarm: int) -> dict[str, float]:
    """Wall time [s] of one evaluation of the same random swarm by each path (same costs to 1e-9)."""
    rng = np.random.default_rng(1)
    particles = rng.uniform(problem.lower, problem.upper, (swarm, 3))
    batched = problem.cost_function()
    batched(particles[:2])  # warm-up (compilation, allocation)
    t0 = time.perf_counter()
    c_batched = batched(particles)
    t_batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    c_naive = naive_cost(scenarios)(particles)
    t_naive = time.perf_counter() - t0
    if not np.allclose(c_batched, c_naive, rtol=1e-9):
        raise RuntimeError(f"the two paths must compute the same costs: batched {c_batched}, naive {c_naive}")
    print(f"one swarm evaluation ({swarm} particles): batched {t_batched:.2f} s, naive {t_naive:.2f} s, "
          f"ratio {t_naive / t_batched:.1f}x (same costs to 1e-9)")
    return {"batched": t_batched, "naive": t_naive}


def times_to_target(result, elapsed: list[float], scenarios, problem, args) -> dict[str, float | None]:
    """Wall time [s] of each path to the target ITAE; the naive one None without pyswarms."""
    target = result.history_best[args.target_iteration]
    reached = int(np.flatnonzero(np.array(result.history_best) <= target)[0])
    times: dict[str, float | None] = {"batched": elapsed[reached], "naive": None}
    if importlib.util.find_spec("pyswarms") is None:
        print(f"skipping the naive time to ITAE <= {target:.4g} mm s^2: it needs pyswarms (pip install pyswarms)",
              file=sys.stderr)
        return times
    naive_time, naive_best = naive_time_to_target(scenarios, target, args.swarm, problem.lower, problem.upper,
                                                  seed=0, max_seconds=args.max_naive_seconds)
    times["naive"] = naive_time
    print(f"time to ITAE <= {target:.4g} mm s^2: batched {times['batched']:.1f} s, naive {naive_time:.1f} s "
          f"(naive best {naive_best:.4g}); ratio {naive_time / times['batched']:.1f}x")
    return times


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    scenarios = default_scenarios(args.duration)
    problem = pid_problem(scenarios)

    print(f"batched: {args.swarm} particles x {args.iterations} iterations, {len(scenarios)} scenarios of "
          f"{args.duration:g} s")
    elapsed = []  # wall time [s] after each iteration (0: the initial swarm)
    result = tune_pid(scenarios, swarm_size=args.swarm, iterations=args.iterations, seed=0,
                      callback=lambda state: elapsed.append(state.elapsed))
    print(f"  {result.seconds:.1f} s, best mean ITAE {result.cost:.4g} mm s^2, gains {result.parameters}")
    evaluation = swarm_evaluation_times(problem, scenarios, args.swarm)
    to_target = times_to_target(result, elapsed, scenarios, problem, args)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({
        "scenarios": [s.name for s in scenarios], "duration_s": args.duration, "swarm": args.swarm,
        "iterations": args.iterations, "batched_full_run_s": result.seconds, "batched_best_itae": result.cost,
        "tuned_gains": result.parameters, "swarm_evaluation_s": evaluation,
        "throughput_ratio": evaluation["naive"] / evaluation["batched"],
        "target_itae": result.history_best[args.target_iteration], "time_to_target_s": to_target,
    }, indent=2))
    print(f"saved {args.output}")


if __name__ == "__main__":
    main()
