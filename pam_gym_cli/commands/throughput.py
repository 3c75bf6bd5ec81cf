"""pam-gym throughput: the environments' steps per second against Gymnasium peers."""

from __future__ import annotations

import argparse

from pam_gym_cli.options import output_file


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("throughput", help="steps per second of the environments against Gymnasium peers "
                                               "(Pendulum-v1, CartPoleVectorEnv), side by side")
    parser.add_argument("--output", type=output_file, default="results/throughput.json",
                        help="JSON file for the table")
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    return parser


def run(args: argparse.Namespace) -> int:
    from pam_experiment.throughput import run as measure

    measure(args.output, quick=args.quick)
    return 0
