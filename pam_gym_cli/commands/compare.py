"""pam-gym compare: the classical controllers on the paper-style scenarios."""

from __future__ import annotations

import argparse

from pam_gym_cli.options import duration, output_file


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("compare", help="PID (hand-tuned, Table 2) and SMC on the paper-style scenarios")
    parser.add_argument("--duration", type=duration, default=20.0, help="seconds per scenario (>= 0.001)")
    parser.add_argument("--output", type=output_file, default="results/comparison",
                        help="path stem for the .csv and .json tables")
    return parser


def run(args: argparse.Namespace) -> int:
    from pam_experiment import comparison

    comparison.run_comparison(duration=args.duration, output=args.output)
    return 0
