"""Steps per second of PAMPosition-v0 against Gymnasium's Pendulum-v1 (scalar, through
gym.make with its wrappers) and of the native vector env against CartPoleVectorEnv at
N = 1, 16, 256, 1024, all with random actions in one process; then the vector env at
N = 1024 on one thread, on all threads and as the thread chooser runs it
(pam_gym.physics.threads), on the machine as it is and with one core kept busy by a process
this script starts (and kills). Prints the ratios and the load averages seen.

    python benchmarks/env_throughput.py [--output results/throughput.json] [--quick] [--busy-cpu 0]
"""

import argparse
import json
from pathlib import Path

from pam_experiment.throughput import format_thread_report, run, thread_report

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, default=None, help="JSON file for the tables")
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke test, noisy ratios)")
    parser.add_argument("--busy-cpu", type=int, default=None, help="pin the busy process to this core (default: "
                                                                    "wherever the system puts it)")
    args = parser.parse_args()
    rows = run(None, quick=args.quick)
    threads = thread_report(vector_seconds=0.1 if args.quick else 1.0, rounds=1 if args.quick else 3,
                            busy_cpu=args.busy_cpu)
    print()
    print(format_thread_report(threads))
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps({"peers": [row.__dict__ for row in rows], "threads": threads}, indent=2))
        print(f"saved {args.output}")
