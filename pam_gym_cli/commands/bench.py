"""pam-gym bench: the controller benchmark of pam_experiment."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pam_gym_cli.options import integer, output_folder


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("bench", help="the main benchmark: PSO-PID, PID + linear feedforward, SMC and PID-DNN "
                                          "tuned alike, judged on a disjoint set with intervals; docs/benchmark.md")
    parser.add_argument("--out", type=output_folder, default="results/bench",
                        help="folder for table.txt, bench.csv, bench.json, report.md and figures/")
    parser.add_argument("--quick", action="store_true", help="6 s episodes, 3 a case, one judged mass (smoke run); "
                                                              "with --retune also a tiny PSO budget")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0,
                        help="shifts the judged episodes' seeds (1000 + seed on) and seeds --retune's PSO (>= 0)")
    parser.add_argument("--retune", action="store_true",
                        help="train the PID-DNN's network, fit the linear feedforward and PSO-tune every controller "
                             "afresh (20 particles x 30 iterations each, per plant; about 20 min on 2 busy cores) "
                             "into OUT/tuned")
    parser.add_argument("--ship", action="store_true", help="with --retune: copy the new parameter files into the "
                                                            "package (pam_experiment/tuned)")
    parser.add_argument("--tuned", type=Path, default=None,
                        help="folder of tuned parameter files to use (default: the shipped ones)")
    parser.add_argument("--no-rl", action="store_true", help="leave the RL agent out")
    parser.add_argument("--no-figures", action="store_true", help="tables only (no matplotlib needed)")
    return parser


def needs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """The optional modules this run needs: (module, what for, how to do without), checked before it starts."""
    wanted = [] if args.no_figures else [("matplotlib", "drawing the figures", "pass --no-figures")]
    if args.retune:
        wanted.append(("torch", "training the PID-DNN's network (--retune)", None))
    return wanted


def run(args: argparse.Namespace) -> int:
    from pam_experiment import run_benchmark

    if args.ship and not args.retune:
        print("pam-gym bench: error: --ship copies what --retune made: pass --retune too", file=sys.stderr)
        return 2
    if args.retune and args.tuned is not None:
        print("pam-gym bench: error: --retune makes its own tuned parameters; drop --tuned", file=sys.stderr)
        return 2
    if args.tuned is not None:
        from pam_experiment.tuning import read_tuned_folder

        try:
            read_tuned_folder(args.tuned)
        except (OSError, ValueError) as exc:  # checked before the benchmark's minutes of work
            print(f"pam-gym bench: error: --tuned {exc}", file=sys.stderr)
            return 2
    run_benchmark(args.out, quick=args.quick, seed=args.seed, retune_now=args.retune, ship_tuned=args.ship,
                  tuned_folder=args.tuned, include_rl=not args.no_rl, figures=not args.no_figures)
    return 0
