"""The ``pam-gym`` command line: one subcommand per job, each a thin shell over a Python function."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _bench(args: argparse.Namespace) -> int:
    from pam_gym_cli.throughput import run
    from pam_gym_cli.comparison import run_comparison

    run(args.output / "throughput.json", quick=args.quick)
    print()
    run_comparison(duration=5.0 if args.quick else 20.0, output=args.output / "comparison")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from pam_gym_cli.comparison import run_comparison

    run_comparison(duration=args.duration, output=args.output)
    return 0


def _analyse(args: argparse.Namespace) -> int:
    import numpy as np

    from pam_gym.physics.analysis import check_feasible, max_sine_amplitude, speed_limits
    from pam_gym.physics.params import PAMParams
    from pam_gym.signals.named import REFERENCE_NAMES, named_reference
    from pam_gym.signals.references import RandomReference

    params = PAMParams.paper() if args.preset == "paper" else PAMParams()
    x = np.linspace(0.0, params.stroke, 5)
    limits = speed_limits(params, x)
    print(f"preset: {args.preset}")
    print(f"{'x [mm]':>8} {'hold [kPa g]':>13} {'rise [mm/s]':>12} {'descent [mm/s]':>15}")
    for xi, p, up, down in zip(x, params.holding_gauge_pressure(x), limits.rise, limits.descent):
        print(f"{xi * 1e3:8.1f} {p / 1e3:13.1f} {up * 1e3:12.1f} {down * 1e3:15.1f}")
    for f in (0.05, 0.1, 0.5, 1.0):
        print(f"largest feasible sine amplitude at {f:g} Hz around mid-stroke: "
              f"{max_sine_amplitude(params, f) * 1e3:.1f} mm")
    for name in REFERENCE_NAMES:
        ref = named_reference(name, params)
        if isinstance(ref, RandomReference):
            continue
        print(f"{name:>10}: {check_feasible(ref, params, 40.0).message}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    import torch

    from controllers import PID, pso
    from controllers.tuning import default_scenarios, save_tuned, tune_pid
    from controllers import HAND_TUNED_GAINS
    from pam_gym.evaluation import ResultsTable, run_scenarios

    torch.set_num_threads(1)
    scenarios = default_scenarios(args.duration)
    print(f"PSO tuning of the PID by ITAE: {args.swarm} particles x {args.iterations} iterations on "
          f"{len(scenarios)} scenarios of {args.duration:g} s ({', '.join(s.name for s in scenarios)})")
    result = tune_pid(scenarios, swarm_size=args.swarm, iterations=args.iterations, seed=args.seed,
                      progress=max(1, args.iterations // 10), checkpoint=args.checkpoint,
                      resume=args.checkpoint is not None and args.checkpoint.exists())
    gains = ", ".join(f"{k} = {v:.4g}" for k, v in result.parameters.items())
    print(f"tuned in {result.seconds:.1f} s ({result.nfev} evaluations): {gains}; mean ITAE {result.cost:.4g} mm s^2")
    save_tuned(result, args.output)
    print(f"saved {args.output}")
    if args.plot is not None:
        pso.plot_convergence(result.history(), path=args.plot)
        print(f"saved {args.plot}")
    table = ResultsTable()
    for name, policy in (("PID PSO-tuned", PID(**result.parameters)), ("PID hand-tuned", PID(**HAND_TUNED_GAINS))):
        table.extend(run_scenarios(policy, scenarios, name=name)[0])
    print(table.format(("itae", "iae", "rms_error_mm", "max_error_mm", "saturation_fraction")))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pam-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="the main benchmark: environment throughput against peers, "
                                         "then the classical controller comparison")
    bench.add_argument("--output", type=Path, default=Path("results"), help="folder for the tables")
    bench.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    bench.set_defaults(func=_bench)
    compare = sub.add_parser("compare", help="PID (hand-tuned, Table 2) and SMC on the paper-style scenarios")
    compare.add_argument("--duration", type=float, default=20.0, help="seconds per scenario")
    compare.add_argument("--output", type=Path, default=Path("results/comparison"),
                         help="path stem for the .csv and .json tables")
    compare.set_defaults(func=_compare)
    tune = sub.add_parser("tune", help="PSO-tune the PID by ITAE (the paper's optimal PID)")
    tune.add_argument("--swarm", type=int, default=30, help="particles")
    tune.add_argument("--iterations", type=int, default=50)
    tune.add_argument("--seed", type=int, default=0)
    tune.add_argument("--duration", type=float, default=20.0, help="seconds per scenario")
    tune.add_argument("--output", type=Path, default=Path("results/tuned_pid.json"))
    tune.add_argument("--plot", type=Path, default=Path("results/tuning_convergence.png"))
    tune.add_argument("--checkpoint", type=Path, default=None,
                      help="checkpoint file: written every iteration, resumed from when it exists")
    tune.set_defaults(func=_tune)
    analyse = sub.add_parser("analyse", help="static and dynamic limits of a preset and feasibility of the references")
    analyse.add_argument("--preset", choices=("default", "paper"), default="default")
    analyse.set_defaults(func=_analyse)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
