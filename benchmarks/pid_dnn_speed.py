"""Speed of the dynamic neural network: one forward pass (numpy) for one control step and for a
batch of 1,024 members, and the full offline training (10,000 epochs, torch, one thread).

    python benchmarks/pid_dnn_speed.py            # forward passes and the full training
    python benchmarks/pid_dnn_speed.py --quick    # forward passes and 1,000 epochs on short recordings

Targets of issue 8: single step under 20 us, batch of 1,024 under 100 us, training under 2 minutes.
The training data are the pipeline's recordings (``results/pid_dnn/data``), recorded first if missing.
Each forward figure is the median of 7 repeats of a timed loop.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from controllers.pid_dnn import PIDDNN


def _per_call(fn, calls: int, repeats: int = 7) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="1,000 training epochs on one 60 s recording instead of 10,000 on the pipeline's three of 120 s")
    args = parser.parse_args()

    net = PIDDNN.pretrained().network
    rng = np.random.default_rng(0)
    one = rng.normal(size=(1, 5)) * net.input_scale + net.input_offset
    batch = rng.normal(size=(1024, 5)) * net.input_scale + net.input_offset
    single = _per_call(lambda: net.forward(one), 20_000)
    vector = _per_call(lambda: net.forward(batch), 2_000)
    print(f"forward, one control step (1 x 5):  {single * 1e6:7.2f} us   (target < 20 us)")
    print(f"forward, batch of 1,024 (1024 x 5): {vector * 1e6:7.2f} us   (target < 100 us)")

    from pam_gym_cli.pid_dnn import DEFAULT_INTERVAL, record, train

    data = Path("results/pid_dnn/quick_data" if args.quick else "results/pid_dnn/data")
    seeds = (1,) if args.quick else (1, 2, 3)
    files = [data / f"aprbs_{s}.npz" for s in seeds]
    if not all(f.exists() for f in files):
        record(data, eq21=False, seeds=seeds, duration=60.0 if args.quick else 120.0)
    epochs = 1_000 if args.quick else 10_000
    start = time.perf_counter()
    result = train(files, Path("results/pid_dnn/benchmark_network.json"), interval=DEFAULT_INTERVAL, epochs=epochs,
                   progress=False)
    total = time.perf_counter() - start
    print(f"offline training, {epochs} epochs on {result.report['data']['train_samples']} samples: "
          f"{result.report['seconds']:.1f} s of epochs, {total:.1f} s with data preparation   (target < 120 s)")


if __name__ == "__main__":
    main()
