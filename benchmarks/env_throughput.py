"""Steps per second of PAMPosition-v0 against Gymnasium's Pendulum-v1 (scalar, through
gym.make with its wrappers) and of the native vector env against CartPoleVectorEnv at
N = 1, 16, 256, 1024, all with random actions in one process. Prints the ratios.

    python benchmarks/env_throughput.py [--output results/throughput.json] [--quick]
"""

import argparse
from pathlib import Path

from pam_experiment.throughput import run

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, default=None, help="JSON file for the table")
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke test, noisy ratios)")
    args = parser.parse_args()
    run(args.output, quick=args.quick)
