"""The PSO-PID tuning cost through the harness and through the compiled rollout, side by side.

On the bench preset (``controllers.tuning.fair_pid_problem``: the sine on
``PAMParams.bench`` at 3, 5 and 7 kg), 30 particles x 3 scenarios = 90 members at
dt = 1 ms, in one run and interleaved (so that a loaded machine slows all alike):

* the open-loop native vector env: zero action, Python ``step`` every period (the reference rate);
* the tuning cost's formula through the harness (``evaluate`` on the vector env, the path any
  policy can take);
* the same cost through :func:`controllers.rollout.rollout` (one compiled loop);
* the problem's own cost function (``SwarmCost``, which takes the rollout where it applies).

Reported: member-steps/s of each (best of ``--repeats``), the ratios to the open-loop env, and
the largest relative difference between the two costs (the rollout adds the sums in time order).

    python benchmarks/rollout_speed.py [--duration 5] [--repeats 3] [--quick] [--output results/rollout_speed.json]
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np

from controllers.rollout import rollout
from controllers.tuning import bench_scenarios, fair_pid_problem
from pam_gym.evaluation import evaluate


def open_loop_rate(env) -> float:
    """Member-steps/s of the vector env stepped with zero action, one Python step per period."""
    zero = np.zeros((env.num_envs, 1), dtype=np.float32)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(env.episode_steps):
        env.step(zero)
    return env.num_envs * env.episode_steps / (time.perf_counter() - start)


def harness_metrics(policy, env, *, names, **kwargs) -> dict[str, np.ndarray]:
    """The metrics ``names`` of one harness episode (as the rollout returns them)."""
    return evaluate(policy, env, metrics=names, **kwargs).metrics


def swarm_cost(problem, env, x: np.ndarray, evaluator=rollout) -> np.ndarray:
    """The problem's cost of the particles x (K, D) through ``evaluator`` (SwarmCost's formula)."""
    scen = problem.scenarios
    k = x.shape[0]
    policy = problem.factory(np.repeat(x, len(scen), axis=0))
    m = evaluator(policy, env, seed=[s.seed for _ in range(k) for s in scen],
                  options={"per_env": [s.reset_options() for _ in range(k) for s in scen]}, warmup=scen[0].warmup)
    per_scenario = m[problem.objective].reshape(k, len(scen))
    if problem.saturation_weight > 0:
        per_scenario = per_scenario + problem.saturation_weight * m["saturation_fraction"].reshape(k, len(scen))
    if problem.chattering_weight > 0:
        per_scenario = per_scenario + problem.chattering_weight * m["action_variation_per_second"].reshape(
            k, len(scen))
    return np.mean(per_scenario, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="episode length [s]")
    parser.add_argument("--particles", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="4 particles, 0.3 s episodes, one repeat (a smoke run)")
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args()
    if args.quick:
        args.duration, args.particles, args.repeats = 0.3, 4, 1

    problem = fair_pid_problem(bench_scenarios(duration=args.duration))
    rng = np.random.default_rng(0)
    x = np.exp(rng.uniform(np.log(problem.lower), np.log(problem.upper), (args.particles, len(problem.names))))
    members = args.particles * len(problem.scenarios)
    env = problem.scenarios[0].make_env([s.params for _ in range(args.particles) for s in problem.scenarios])
    steps = members * env.episode_steps
    cost = problem.cost_function()
    harness = functools.partial(harness_metrics,
                                names=(problem.objective, "saturation_fraction", "action_variation_per_second"))

    swarm_cost(problem, env, x)  # compile (or load the cache) outside the timing
    cost(x)
    rates = {"open_loop_vector_env": [], "tuning_cost_harness": [], "tuning_cost_rollout": [],
             "swarm_cost": []}
    for _ in range(args.repeats):
        rates["open_loop_vector_env"].append(open_loop_rate(env))
        start = time.perf_counter()
        want = swarm_cost(problem, env, x, harness)
        rates["tuning_cost_harness"].append(steps / (time.perf_counter() - start))
        start = time.perf_counter()
        got = swarm_cost(problem, env, x)
        rates["tuning_cost_rollout"].append(steps / (time.perf_counter() - start))
        start = time.perf_counter()
        tuned = cost(x)
        rates["swarm_cost"].append(steps / (time.perf_counter() - start))
    best = {k: max(v) for k, v in rates.items()}
    result = {"members": members, "duration_s": args.duration, "dt_s": env.dt,
              "member_steps_per_second": best,
              "ratio_to_open_loop": {k: v / best["open_loop_vector_env"] for k, v in best.items()},
              "cost_max_relative_difference": float(np.max(np.abs(got - want) / np.abs(want))),
              "swarm_cost_equals_rollout": bool(np.array_equal(tuned, got))}
    for name, rate in best.items():
        print(f"{name:24s} {rate / 1e6:7.3f} M member-steps/s  {result['ratio_to_open_loop'][name]:6.2f}x open loop")
    print(f"cost: rollout vs harness, largest relative difference {result['cost_max_relative_difference']:.1e}")
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
