"""The ``pam-gym`` command line: one subcommand per job, each a thin shell over a Python function."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _bench(args: argparse.Namespace) -> int:
    from pam_gym.benchmarking import run
    from pam_gym.comparison import run_comparison

    run(args.output / "throughput.json", quick=args.quick)
    print()
    run_comparison(duration=5.0 if args.quick else 20.0, output=args.output / "comparison")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from pam_gym.comparison import run_comparison

    run_comparison(duration=args.duration, output=args.output)
    return 0


def _analyse(args: argparse.Namespace) -> int:
    import numpy as np

    from pam_gym.analysis import check_feasible, equilibrium_pressure, max_sine_amplitude, speed_limits
    from pam_gym.params import PAMParams
    from pam_gym.references import REFERENCE_NAMES, RandomReference, named_reference

    params = PAMParams.paper() if args.preset == "paper" else PAMParams()
    x = np.linspace(0.0, params.stroke, 5)
    limits = speed_limits(params, x)
    print(f"preset: {args.preset}")
    print(f"{'x [mm]':>8} {'hold [kPa g]':>13} {'rise [mm/s]':>12} {'descent [mm/s]':>15}")
    for xi, p, up, down in zip(x, equilibrium_pressure(params, x), limits.rise, limits.descent):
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
    analyse = sub.add_parser("analyse", help="static and dynamic limits of a preset and feasibility of the references")
    analyse.add_argument("--preset", choices=("default", "paper"), default="default")
    analyse.set_defaults(func=_analyse)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
