"""Our PSO (controllers.tuning.pso) against pyswarms' GlobalBestPSO and nevergrad's PSO on the
10-dimensional Rastrigin, Rosenbrock and Ackley functions, at the same evaluation budget.

Each optimiser gets ``--budget`` cost evaluations (default 3030: a swarm of 30 over the
initial swarm and 100 iterations) on each of ``--seeds`` seeds (default 30); the table shows
the median, the quartiles and the min/max of the best value reached (the lowest cost among
the points each optimiser evaluated; every optimum is 0).

* ours: ``controllers.tuning.minimize`` with its defaults (constriction form, w = 0.7298,
  c1 = c2 = 1.49618, global best, velocity clamp 0.5 of the range, absorbing bounds),
  swarm 30, ``budget // 30 - 1`` iterations;
* pyswarms: ``GlobalBestPSO(n_particles=30, options={c1, c2: 1.49618, w: 0.7298})`` with its
  default bound and velocity handling, ``budget // 30`` iterations (it evaluates the swarm
  at the start of each iteration), seeded through ``numpy.random.seed``;
* nevergrad: ``ng.optimizers.PSO`` (its defaults: a swarm of 40, arctan transform) on
  ``ng.p.Array(shape=(10,)).set_bounds``, ``budget`` evaluations, seeded through the
  parametrization's ``random_state``.

Two more rows give context: ``ours-sched``, our PSO with ``inertia=(0.7298, 0.4)`` and
``max_velocity=0.2`` (options of the same algorithm), and ``ng-ident``, nevergrad's
``ConfPSO(transform="identity")``, its PSO without the arctan transform.

pyswarms and nevergrad are benchmark-only dependencies (``pip install pyswarms nevergrad``);
a peer that does not import is skipped with a message.

    python benchmarks/pso_vs_libraries.py [--seeds 30] [--budget 3030] [--quick]
                                          [--output results/pso_vs_libraries.json]
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from controllers.tuning import C_CONSTRICTION, W_CONSTRICTION, minimize  # noqa: E402

DIM = 10
SWARM = 30

Batch = Callable[[np.ndarray], np.ndarray]


# ----------------------------------------------------------------------------- test functions


def rastrigin(x: np.ndarray) -> np.ndarray:
    """(N, D) -> (N,); minimum 0 at x = 0."""
    return 10.0 * x.shape[1] + np.sum(x * x - 10.0 * np.cos(2.0 * np.pi * x), axis=1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    """(N, D) -> (N,); minimum 0 at x = 1."""
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


def ackley(x: np.ndarray) -> np.ndarray:
    """(N, D) -> (N,); minimum 0 at x = 0."""
    return (-20.0 * np.exp(-0.2 * np.sqrt(np.mean(x * x, axis=1))) - np.exp(np.mean(np.cos(2.0 * np.pi * x), axis=1))
            + 20.0 + math.e)


#: name -> (function, lower bound, upper bound), the same bound in every dimension.
FUNCTIONS: dict[str, tuple[Batch, float, float]] = {
    "rastrigin": (rastrigin, -5.12, 5.12),
    "rosenbrock": (rosenbrock, -5.0, 10.0),
    "ackley": (ackley, -32.768, 32.768),
}


@dataclass
class Recorder:
    """Wraps a batched function: counts evaluations and keeps the lowest value seen."""

    function: Batch
    nfev: int = 0
    best: float = math.inf

    def __call__(self, x: np.ndarray) -> np.ndarray:
        f = self.function(np.atleast_2d(np.asarray(x, dtype=np.float64)))
        self.nfev += f.size
        self.best = min(self.best, float(np.min(f)))
        return f


# ----------------------------------------------------------------------------- the optimisers


def run_ours(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int) -> None:
    minimize(rec, lower, upper, swarm_size=SWARM, iterations=budget // SWARM - 1, seed=seed)


def run_ours_scheduled(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int) -> None:
    minimize(rec, lower, upper, swarm_size=SWARM, iterations=budget // SWARM - 1, seed=seed,
             inertia=(W_CONSTRICTION, 0.4), max_velocity=0.2)


def run_pyswarms(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int) -> None:
    import pyswarms

    np.random.seed(seed)
    optimizer = pyswarms.single.GlobalBestPSO(
        n_particles=SWARM, dimensions=lower.size, bounds=(lower, upper),
        options={"c1": C_CONSTRICTION, "c2": C_CONSTRICTION, "w": W_CONSTRICTION})
    optimizer.optimize(rec, iters=budget // SWARM, verbose=False)


def run_nevergrad(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int,
                  transform: str = "arctan") -> None:
    import nevergrad as ng

    parametrization = ng.p.Array(shape=(lower.size,)).set_bounds(lower, upper)
    parametrization.random_state = np.random.RandomState(seed)
    family = ng.optimizers.PSO if transform == "arctan" else ng.families.ConfPSO(transform=transform)
    optimizer = family(parametrization=parametrization, budget=budget)
    optimizer.minimize(lambda x: float(rec(x)[0]))


def run_nevergrad_identity(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int) -> None:
    run_nevergrad(rec, lower, upper, budget, seed, transform="identity")


#: name -> (module it needs or None, runner). The first three are the comparison; the last
#: two are context: our PSO with options instead of defaults, and nevergrad's PSO without
#: its default arctan transform (SPSO-2011-like, asynchronous updates, swarm of 40).
OPTIMIZERS: dict[str, tuple[str | None, Callable[..., None]]] = {
    "ours": (None, run_ours),
    "pyswarms": ("pyswarms", run_pyswarms),
    "nevergrad": ("nevergrad", run_nevergrad),
    "ours-sched": (None, run_ours_scheduled),
    "ng-ident": ("nevergrad", run_nevergrad_identity),
}


def available() -> dict[str, Callable[..., None]]:
    """The runners whose library imports; a message on stderr for each that does not."""
    out = {}
    for name, (module, runner) in OPTIMIZERS.items():
        if module is not None:
            try:
                importlib.import_module(module)
            except ImportError as err:
                print(f"skipping {name}: cannot import {module} ({err}); pip install {module}", file=sys.stderr)
                continue
        out[name] = runner
    logging.getLogger("pyswarms").setLevel(logging.WARNING)
    return out


# ----------------------------------------------------------------------------- the benchmark


def summary(values: list[float]) -> dict[str, float]:
    """Median, quartiles and extremes of the best values of the seeds."""
    v = np.asarray(values)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {"median": float(med), "q1": float(q1), "q3": float(q3), "min": float(v.min()), "max": float(v.max())}


def run(seeds: int, budget: int, output: Path | None) -> dict:
    """Run every available optimiser on every function and seed; print the table; write JSON."""
    runners = available()
    table: dict = {"dimension": DIM, "swarm_size": SWARM, "budget": budget, "seeds": seeds, "results": {}}
    started = time.perf_counter()
    for fname, (function, lo, hi) in FUNCTIONS.items():
        lower, upper = np.full(DIM, lo), np.full(DIM, hi)
        table["results"][fname] = {}
        for oname, runner in runners.items():
            best, evaluations, seconds = [], set(), time.perf_counter()
            for seed in range(seeds):
                rec = Recorder(function)
                runner(rec, lower, upper, budget, seed)
                if rec.nfev > budget:
                    raise RuntimeError(f"{oname} used {rec.nfev} evaluations on {fname}, over the budget {budget}")
                best.append(rec.best)
                evaluations.add(rec.nfev)
            table["results"][fname][oname] = {**summary(best), "evaluations": sorted(evaluations),
                                              "seconds": time.perf_counter() - seconds, "best": best}
    table["seconds"] = time.perf_counter() - started
    print(format_table(table))
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(table, indent=1))
        print(f"wrote {output}")
    return table


def format_table(table: dict) -> str:
    lines = [f"{DIM}-D, swarm {SWARM}, {table['budget']} evaluations, {table['seeds']} seeds: best value reached",
             f"{'function':<11} {'optimiser':<10} {'median':>11} {'q1':>11} {'q3':>11} {'min':>11} {'max':>11} "
             f"{'evals':>6} {'s':>7}"]
    for fname, rows in table["results"].items():
        for oname, r in rows.items():
            lines.append(f"{fname:<11} {oname:<10} {r['median']:>11.4g} {r['q1']:>11.4g} {r['q3']:>11.4g} "
                         f"{r['min']:>11.4g} {r['max']:>11.4g} {max(r['evaluations']):>6} {r['seconds']:>7.1f}")
    lines.append(f"total {table['seconds']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=30, help="seeds per optimiser and function (default 30)")
    parser.add_argument("--budget", type=int, default=30 * 101,
                        help="cost evaluations per run (default 3030 = 30 x (1 + 100 iterations))")
    parser.add_argument("--quick", action="store_true", help="3 seeds (a smoke test)")
    parser.add_argument("--output", type=Path, default=Path("results/pso_vs_libraries.json"), help="JSON file")
    args = parser.parse_args()
    if args.budget < 2 * SWARM:
        parser.error(f"--budget {args.budget} must be >= {2 * SWARM} (the initial swarm and one iteration)")
    run(3 if args.quick else args.seeds, args.budget, args.output)
