r"""Our PSO (controllers.tuning.minimize) against pyswarms and nevergrad on nine standard test
functions at 10 and 30 dimensions, equal evaluation budgets, and the grid that chose its defaults.

The functions (Surjanovic & Bingham's Virtual Library of Simulation Experiments, each on its
standard domain, the same bounds in every coordinate; f* the minimum, x* where it lies)::

    sphere           sum x_i^2                                            [-5.12, 5.12]    f* = 0 at x* = 0
    rosenbrock       sum_{i<D} 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2      [-5, 10]         f* = 0 at x* = 1
    rastrigin        10 D + sum x_i^2 - 10 cos(2 pi x_i)                  [-5.12, 5.12]    f* = 0 at x* = 0
    ackley           -20 exp(-0.2 sqrt(mean x_i^2)) - exp(mean cos(2 pi x_i)) + 20 + e
                                                                          [-32.768, 32.768] f* = 0 at x* = 0
    griewank         1 + sum x_i^2 / 4000 - prod cos(x_i / sqrt(i))       [-600, 600]      f* = 0 at x* = 0
    schwefel         418.9828872724338 D - sum x_i sin(sqrt|x_i|)         [-500, 500]      f* = 0 at x* = 420.9687463
    levy             sin^2(pi w_1) + sum_{i<D} (w_i - 1)^2 (1 + 10 sin^2(pi w_i + 1))
                     + (w_D - 1)^2 (1 + sin^2(2 pi w_D)),  w_i = 1 + (x_i - 1) / 4
                                                                          [-10, 10]        f* = 0 at x* = 1
    styblinski_tang  sum (x_i^4 - 16 x_i^2 + 5 x_i) / 2                   [-5, 5]          f* = -39.16616570377142 D
                                                                                           at x* = -2.903534018185960
    zakharov         sum x_i^2 + s^2 + s^4,  s = sum i x_i / 2            [-5, 10]         f* = 0 at x* = 0

(i counts coordinates from 1). The score of a run is its error: the lowest value among the
points it evaluated minus f*, floored at 1e-8 (the CEC convention: an error below 1e-8 counts as
having found the optimum, which also hides the rounding of f* and of 418.98...).

Budgets: 3030 evaluations at 10-D, 4530 at 30-D (a swarm of 30 over the initial swarm and 100 or
150 iterations), the same for every optimiser.

1. Choosing (seeds 1000-1004 at each dimension): every setting of :data:`CANDIDATES`, our PSO
   with swarm 30, on the 18 (function, dimension) cases. Per case the candidates are ranked by
   their median error; the candidate with the lowest mean rank over the 18 cases is chosen. The
   script says whether ``minimize``'s defaults are that candidate.
2. Judging (seeds 0-9 at 10-D and 0-4 at 30-D, none of them a tuning seed): ``minimize`` with its
   defaults (``ours``) and with the constriction settings the shipped tuned files were made with
   (``ours-constriction``, when they differ), against
   * pyswarms: ``GlobalBestPSO(n_particles=30, options={c1, c2: 1.49618, w: 0.7298})`` with its
     default bound and velocity handling, ``budget // 30`` iterations (it evaluates the swarm at
     the start of each iteration), seeded through ``numpy.random.seed``;
   * nevergrad: ``ng.optimizers.PSO`` (its defaults: a swarm of 40, arctan transform) on
     ``ng.p.Array(shape=(D,)).set_bounds``, ``budget`` evaluations, seeded through the
     parametrization's ``random_state``;
   * ng-ident: nevergrad's ``ConfPSO(transform="identity")``, its PSO without the arctan
     transform (SPSO-2011-like, asynchronous updates), otherwise the same.
   Per case: median and quartiles of the error over the seeds; the best peer is the peer with
   the lowest median (then mean); ours against it by a two-sided Mann-Whitney U test (the runs
   of two optimisers share no random numbers, so seeds do not pair them): a win or a loss when
   p < 0.05, by the side of the rank sum, else a tie.

pyswarms and nevergrad are benchmark-only dependencies (``pip install -e ".[bench]"``); a peer
that does not import is skipped with a message. The whole run takes about 10 minutes of CPU,
nine tenths of it in nevergrad's per-evaluation overhead.

    python benchmarks/pso_vs_libraries.py [--quick] [--output results/pso_vs_libraries.json]
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.stats import mannwhitneyu, rankdata

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from controllers.tuning import C_CONSTRICTION, CONSTRICTION, W_CONSTRICTION, minimize  # noqa: E402

SWARM = 30
#: Evaluations per run at each dimension.
BUDGET = {10: SWARM * 101, 30: SWARM * 151}
TUNING_SEEDS = {10: range(1000, 1005), 30: range(1000, 1005)}
JUDGING_SEEDS = {10: range(10), 30: range(5)}
#: --quick: every function, both dimensions, 4 swarm evaluations, a few seeds, two candidates.
QUICK_BUDGET = {10: SWARM * 4, 30: SWARM * 4}
QUICK_TUNING_SEEDS = {10: range(1000, 1002), 30: range(1000, 1002)}
QUICK_JUDGING_SEEDS = {10: range(2), 30: range(2)}
#: Errors below this count as the optimum found (CEC convention).
ERROR_FLOOR = 1e-8
#: Significance level of the Mann-Whitney U test.
ALPHA = 0.05

Batch = Callable[[np.ndarray], np.ndarray]


# ----------------------------------------------------------------------------- test functions


def sphere(x: np.ndarray) -> np.ndarray:
    return np.sum(x * x, axis=1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


def rastrigin(x: np.ndarray) -> np.ndarray:
    return 10.0 * x.shape[1] + np.sum(x * x - 10.0 * np.cos(2.0 * np.pi * x), axis=1)


def ackley(x: np.ndarray) -> np.ndarray:
    return (-20.0 * np.exp(-0.2 * np.sqrt(np.mean(x * x, axis=1))) - np.exp(np.mean(np.cos(2.0 * np.pi * x), axis=1))
            + 20.0 + math.e)


def griewank(x: np.ndarray) -> np.ndarray:
    i = np.arange(1, x.shape[1] + 1)
    return 1.0 + np.sum(x * x, axis=1) / 4000.0 - np.prod(np.cos(x / np.sqrt(i)), axis=1)


def schwefel(x: np.ndarray) -> np.ndarray:
    return 418.9828872724338 * x.shape[1] - np.sum(x * np.sin(np.sqrt(np.abs(x))), axis=1)


def levy(x: np.ndarray) -> np.ndarray:
    w = 1.0 + (x - 1.0) / 4.0
    body = np.sum((w[:, :-1] - 1.0) ** 2 * (1.0 + 10.0 * np.sin(np.pi * w[:, :-1] + 1.0) ** 2), axis=1)
    return (np.sin(np.pi * w[:, 0]) ** 2 + body
            + (w[:, -1] - 1.0) ** 2 * (1.0 + np.sin(2.0 * np.pi * w[:, -1]) ** 2))


def styblinski_tang(x: np.ndarray) -> np.ndarray:
    return 0.5 * np.sum(x ** 4 - 16.0 * x * x + 5.0 * x, axis=1)


def zakharov(x: np.ndarray) -> np.ndarray:
    s = np.sum(0.5 * np.arange(1, x.shape[1] + 1) * x, axis=1)
    return np.sum(x * x, axis=1) + s ** 2 + s ** 4


@dataclass(frozen=True)
class TestFunction:
    """A batched function (N, D) -> (N,) on the box [lower, upper]^D, its minimum f* = minimum_per_dimension * D
    at x* = (argmin, ..., argmin)."""

    function: Batch
    lower: float
    upper: float
    argmin: float
    minimum_per_dimension: float = 0.0

    def minimum(self, dim: int) -> float:
        return self.minimum_per_dimension * dim


FUNCTIONS: dict[str, TestFunction] = {
    "sphere": TestFunction(sphere, -5.12, 5.12, 0.0),
    "rosenbrock": TestFunction(rosenbrock, -5.0, 10.0, 1.0),
    "rastrigin": TestFunction(rastrigin, -5.12, 5.12, 0.0),
    "ackley": TestFunction(ackley, -32.768, 32.768, 0.0),
    "griewank": TestFunction(griewank, -600.0, 600.0, 0.0),
    "schwefel": TestFunction(schwefel, -500.0, 500.0, 420.9687463),
    "levy": TestFunction(levy, -10.0, 10.0, 1.0),
    "styblinski_tang": TestFunction(styblinski_tang, -5.0, 5.0, -2.903534018185960, -39.16616570377142),
    "zakharov": TestFunction(zakharov, -5.0, 10.0, 0.0),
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

Runner = Callable[[Recorder, np.ndarray, np.ndarray, int, int], None]


def ours(**options) -> Runner:
    """Our PSO, swarm 30, ``budget // 30 - 1`` iterations, with ``options`` (none: ``minimize``'s defaults)."""
    def run(rec: Recorder, lower: np.ndarray, upper: np.ndarray, budget: int, seed: int) -> None:
        minimize(rec, lower, upper, swarm_size=SWARM, iterations=budget // SWARM - 1, seed=seed, **options)
    return run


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


#: The options of ``minimize`` that make a candidate setting (the rest: swarm 30, the budget's iterations).
SETTING_KEYS = ("inertia", "c1", "c2", "max_velocity", "topology")


def setting(inertia, c=C_CONSTRICTION, max_velocity=0.5, topology="global") -> dict:
    return {"inertia": inertia, "c1": c, "c2": c, "max_velocity": max_velocity, "topology": topology}


#: The grid the defaults were chosen from: the constriction form (the previous defaults) and its
#: variants, linearly decreasing inertia (Shi & Eberhart's 0.9 -> 0.4, and from the constriction
#: weight), SPSO 2011's constants (nevergrad's), tighter velocity clamps, the ring topology.
CANDIDATES: dict[str, dict] = {
    "constriction": setting(W_CONSTRICTION),
    "constriction vmax 0.2": setting(W_CONSTRICTION, max_velocity=0.2),
    "constriction vmax 0.1": setting(W_CONSTRICTION, max_velocity=0.1),
    "constriction ring": setting(W_CONSTRICTION, topology="ring"),
    "spso2011 vmax 0.2": setting(0.5 / math.log(2.0), c=0.5 + math.log(2.0), max_velocity=0.2),
    "w 0.9->0.4 c 2": setting((0.9, 0.4), c=2.0, max_velocity=0.2),
    "w 0.9->0.4 vmax 0.2": setting((0.9, 0.4), max_velocity=0.2),
    "w 0.9->0.4 vmax 0.1": setting((0.9, 0.4), max_velocity=0.1),
    "w 0.9->0.4 ring": setting((0.9, 0.4), max_velocity=0.2, topology="ring"),
    "w 0.73->0.4 vmax 0.5": setting((W_CONSTRICTION, 0.4)),
    "w 0.73->0.4 vmax 0.2": setting((W_CONSTRICTION, 0.4), max_velocity=0.2),
    "w 0.73->0.4 vmax 0.1": setting((W_CONSTRICTION, 0.4), max_velocity=0.1),
}

#: Peers: name -> (module it needs, runner).
PEERS: dict[str, tuple[str, Runner]] = {
    "pyswarms": ("pyswarms", run_pyswarms),
    "nevergrad": ("nevergrad", run_nevergrad),
    "ng-ident": ("nevergrad", run_nevergrad_identity),
}


def defaults_of_minimize() -> dict:
    """The candidate setting ``minimize`` uses when none is given."""
    parameters = inspect.signature(minimize).parameters
    return {k: parameters[k].default for k in SETTING_KEYS}


def same_setting(a: dict, b: dict) -> bool:
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in SETTING_KEYS)


def available_peers() -> dict[str, Runner]:
    """The peers whose library imports; a message on stderr for each that does not."""
    out = {}
    for name, (module, runner) in PEERS.items():
        try:
            importlib.import_module(module)
        except ImportError as err:
            print(f"skipping {name}: cannot import {module} ({err}); pip install {module}", file=sys.stderr)
            continue
        out[name] = runner
    logging.getLogger("pyswarms").setLevel(logging.WARNING)
    return out


# ----------------------------------------------------------------------------- the benchmark


def errors(runner: Runner, name: str, fname: str, dim: int, budget: int, seeds: range) -> list[float]:
    """The floored error of each seed's run of ``runner`` on function ``fname`` at ``dim``."""
    test = FUNCTIONS[fname]
    lower, upper = np.full(dim, test.lower), np.full(dim, test.upper)
    out = []
    for seed in seeds:
        rec = Recorder(test.function)
        runner(rec, lower, upper, budget, seed)
        if rec.nfev > budget:
            raise RuntimeError(f"{name} used {rec.nfev} evaluations on {fname} at {dim}-D, over the budget {budget}")
        out.append(max(rec.best - test.minimum(dim), ERROR_FLOOR))
    return out


def summary(values: list[float]) -> dict[str, float]:
    """Median and quartiles of the errors of the seeds."""
    q1, med, q3 = np.percentile(np.asarray(values), [25, 50, 75])
    return {"median": float(med), "q1": float(q1), "q3": float(q3)}


def verdict(ours_errors: list[float], peer_errors: list[float]) -> tuple[str, float]:
    """("win" | "tie" | "loss", p) of ours against a peer by a two-sided Mann-Whitney U test at ALPHA."""
    if len(set(ours_errors) | set(peer_errors)) == 1:  # every run at the same error: no ranks to compare
        return "tie", 1.0
    test = mannwhitneyu(ours_errors, peer_errors, alternative="two-sided")
    p = float(test.pvalue)
    if p >= ALPHA:
        return "tie", p
    return ("win" if test.statistic < len(ours_errors) * len(peer_errors) / 2 else "loss"), p


def cases(dimensions: tuple[int, ...]) -> list[tuple[str, int]]:
    return [(fname, dim) for dim in dimensions for fname in FUNCTIONS]


def choose(budget: dict[int, int], seeds: dict[int, range], candidates: dict[str, dict]) -> dict:
    """Median error of every candidate on every case over the tuning seeds; ranks; the chosen candidate."""
    medians = {name: {f"{fname} {dim}": float(np.median(errors(ours(**options), name, fname, dim, budget[dim],
                                                                 seeds[dim])))
                      for fname, dim in cases(tuple(budget))}
               for name, options in candidates.items()}
    names = list(candidates)
    table = np.array([list(medians[name].values()) for name in names])  # (candidates, cases)
    ranks = np.apply_along_axis(rankdata, 0, table)
    mean_rank = ranks.mean(axis=1)
    chosen = names[int(np.argmin(mean_rank))]
    defaults = next((n for n in names if same_setting(candidates[n], defaults_of_minimize())), None)
    return {"seeds": {dim: list(s) for dim, s in seeds.items()}, "medians": medians,
            "mean_rank": dict(zip(names, map(float, mean_rank))), "worst_rank": dict(zip(names, map(float,
                                                                                                   ranks.max(1)))),
            "chosen": chosen, "defaults": defaults}


def judge(budget: dict[int, int], seeds: dict[int, range], peers: dict[str, Runner]) -> dict:
    """Every optimiser on every case over the judging seeds; ours against the best peer."""
    optimisers: dict[str, Runner] = {"ours": ours()}
    if not same_setting(CONSTRICTION, defaults_of_minimize()):
        optimisers["ours-constriction"] = ours(**CONSTRICTION)
    optimisers.update(peers)
    results: dict = {}
    for fname, dim in cases(tuple(budget)):
        rows = {}
        for name, runner in optimisers.items():
            started = time.process_time()
            values = errors(runner, name, fname, dim, budget[dim], seeds[dim])
            rows[name] = {**summary(values), "errors": values, "cpu_seconds": time.process_time() - started}
        case = {"optimisers": rows}
        if peers:
            best = min(peers, key=lambda n: (rows[n]["median"], float(np.mean(rows[n]["errors"]))))
            outcome, p = verdict(rows["ours"]["errors"], rows[best]["errors"])
            case.update(best_peer=best, p=p, verdict=outcome)
        results[f"{fname} {dim}"] = case
    return {"seeds": {dim: list(s) for dim, s in seeds.items()}, "cases": results}


def run(quick: bool, output: Path | None) -> dict:
    """Choose, judge, print both tables, write JSON."""
    budget = QUICK_BUDGET if quick else BUDGET
    candidates = dict(list(CANDIDATES.items())[:2]) if quick else CANDIDATES
    started = time.process_time()
    peers = available_peers()
    report = {"swarm_size": SWARM, "budget": budget, "error_floor": ERROR_FLOOR, "alpha": ALPHA,
              "candidates": candidates, "defaults": defaults_of_minimize(), "constriction": dict(CONSTRICTION),
              "choosing": choose(budget, QUICK_TUNING_SEEDS if quick else TUNING_SEEDS, candidates),
              "judging": judge(budget, QUICK_JUDGING_SEEDS if quick else JUDGING_SEEDS, peers)}
    report["cpu_seconds"] = time.process_time() - started
    print(format_choosing(report["choosing"]))
    print()
    print(format_judging(report))
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(report, indent=1))
        print(f"wrote {output}")
    return report


def format_choosing(choosing: dict) -> str:
    seeds = ", ".join(f"{dim}-D seeds {s[0]}-{s[-1]}" for dim, s in choosing["seeds"].items())
    lines = [f"choosing ({seeds}): mean and worst rank of each candidate's median error over the cases",
             f"{'candidate':<24} {'mean rank':>9} {'worst':>6}"]
    for name in sorted(choosing["mean_rank"], key=choosing["mean_rank"].get):
        mark = "  <- chosen" if name == choosing["chosen"] else ""
        mark += "  (minimize's defaults)" if name == choosing["defaults"] else ""
        lines.append(f"{name:<24} {choosing['mean_rank'][name]:>9.2f} {choosing['worst_rank'][name]:>6.0f}{mark}")
    if choosing["defaults"] is None:
        lines.append("minimize's defaults are none of the candidates")
    return "\n".join(lines)


def format_judging(report: dict) -> str:
    judging = report["judging"]
    seeds = ", ".join(f"{dim}-D: seeds {s[0]}-{s[-1]}, {report['budget'][dim]} evaluations"
                      for dim, s in judging["seeds"].items())
    lines = [f"judging ({seeds}): error (best value - f*, floored at {report['error_floor']:g}), "
             "median [q1, q3] over the seeds",
             f"{'case':<19} {'optimiser':<18} {'median':>9} {'q1':>9} {'q3':>9} {'cpu s':>6}"]
    tally = {"win": 0, "tie": 0, "loss": 0}
    for case, result in judging["cases"].items():
        for name, row in result["optimisers"].items():
            lines.append(f"{case:<19} {name:<18} {row['median']:>9.3g} {row['q1']:>9.3g} {row['q3']:>9.3g} "
                         f"{row['cpu_seconds']:>6.1f}")
        if "verdict" in result:
            tally[result["verdict"]] += 1
            lines.append(f"{case:<19} ours vs {result['best_peer']}: {result['verdict']} "
                         f"(Mann-Whitney U, p = {result['p']:.3g})")
    if any(tally.values()):
        lines.append(f"ours against the best peer: {tally['win']} wins, {tally['tie']} ties, {tally['loss']} losses "
                     f"(two-sided Mann-Whitney U at {report['alpha']:g})")
    lines.append(f"total {report['cpu_seconds']:.0f} s of CPU")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="4 swarm evaluations, 2 seeds, 2 candidates (a smoke test)")
    parser.add_argument("--output", type=Path, default=Path("results/pso_vs_libraries.json"), help="JSON file")
    args = parser.parse_args(argv)
    run(args.quick, args.output)


if __name__ == "__main__":
    main()
