"""Speed of the PID-DNN: one forward pass of its network (numpy) for one control step and for a
batch of 1,024 members, the full offline training (10,000 epochs, torch, one thread), and the PSO
tuning of its gains (30 particles x 50 iterations on the 3 bench sines of 20 s) in this process, on one
thread and with the swarm split over threads where the chooser measures it faster, side by side.

    python benchmarks/pid_dnn_speed.py                   # all three, full size
    python benchmarks/pid_dnn_speed.py --parts tuning    # only the tuning
    python benchmarks/pid_dnn_speed.py --parts tuning --workers 2   # the swarm split over 2 processes
    python benchmarks/pid_dnn_speed.py --quick           # 200 epochs on a 30 s recording; 4 x 2 on 1 s

Targets: single step under 20 us, batch of 1,024 under 100 us, training under 2 minutes, tuning
under 1 minute. The full tuning also checks that it reproduces the shipped gains.
The training data are the pipeline's recordings (``results/pid_dnn/data``), recorded first if missing.
Each forward figure is the median of 7 repeats of a timed loop.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import numpy as np
import torch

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
                        help="200 training epochs on one 30 s recording instead of 10,000 on the pipeline's "
                             "three of 120 s")
    parser.add_argument("--parts", default="forward,training,tuning",
                        help="comma-separated parts to run: forward, training, tuning (default: all)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes the tuning splits each swarm over (default 1: this process)")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"forward", "training", "tuning"}:
        parser.error(f"--parts {args.parts!r}: allowed parts are forward, training, tuning")
    torch.set_num_threads(1)

    shipped = PIDDNN.pretrained()
    net = shipped.network
    if "forward" in parts:
        forward(net)
    if "training" in parts:
        training(args.quick)
    if "tuning" in parts:
        tuning(shipped, args.quick, args.workers)


def forward(net) -> None:
    rng = np.random.default_rng(0)
    one = rng.normal(size=(1, 5)) * net.input_scale + net.input_offset
    batch = rng.normal(size=(1024, 5)) * net.input_scale + net.input_offset
    single = _per_call(lambda: net.forward(one), 20_000)
    vector = _per_call(lambda: net.forward(batch), 2_000)
    print(f"forward, one control step (1 x 5):  {single * 1e6:7.2f} us   (target < 20 us)")
    print(f"forward, batch of 1,024 (1024 x 5): {vector * 1e6:7.2f} us   (target < 100 us)")


def training(quick: bool) -> None:
    from controllers.pid_dnn.pipeline import DEFAULT_INTERVAL, record, train

    data = Path("results/pid_dnn/quick_data" if quick else "results/pid_dnn/data")
    seeds = (1,) if quick else (1, 2, 3)
    files = [data / f"aprbs_{s}.npz" for s in seeds]
    if not all(f.exists() for f in files):
        record(data, eq21=False, seeds=seeds, duration=30.0 if quick else 120.0)
    epochs = 200 if quick else 10_000
    start = time.perf_counter()
    result = train(files, Path("results/pid_dnn/benchmark_network.json"), interval=DEFAULT_INTERVAL, epochs=epochs,
                   progress=False)
    total = time.perf_counter() - start
    print(f"offline training, {epochs} epochs on {result.report['data']['train_samples']} samples: "
          f"{result.report['seconds']:.1f} s of epochs, {total:.1f} s with data preparation   (target < 120 s)")


def tuning(shipped: PIDDNN, quick: bool, workers: int) -> None:
    """The tuning in this process on one thread and with the swarm split over threads as the
    chooser finds faster (or over ``workers`` processes), side by side, the same gains from each."""
    import numba

    from controllers.tuning import COST_WEIGHTS, bench_scenarios, piddnn_problem, tune
    from pam_gym.evaluation.executors import ProcessExecutor
    from pam_gym.physics.threads import fixed_threads

    swarm, iterations, duration = (4, 2, 1.0) if quick else (30, 50, 20.0)
    problem = piddnn_problem(shipped.network, bench_scenarios(duration), **COST_WEIGHTS)
    if workers > 1:
        paths = {f"{workers} processes": lambda: ProcessExecutor(workers)}
    else:
        paths = {"one thread": lambda: fixed_threads(1), f"threads as chosen (of {numba.get_num_threads()})":
                 contextlib.nullcontext}
    found = {}
    for label, context in paths.items():
        start = time.perf_counter()  # the workers' start-up included
        with context() as executor:
            result = tune(problem, swarm_size=swarm, iterations=iterations, seed=0,
                          executor=executor if workers > 1 else None)
        seconds = time.perf_counter() - start
        steps = result.nfev * len(problem.scenarios) * round(duration / problem.scenarios[0].dt)
        found[label] = (seconds, result.parameters)
        print(f"PSO tuning, {swarm} particles x {iterations} iterations on 3 scenarios of {duration:g} s, {label}: "
              f"{seconds:.1f} s, {seconds / steps * 1e6:.2f} us a member-step   (target < 60 s)")
        if not quick:
            same = all(result.parameters[k] == getattr(shipped, k)[0] for k in ("kp", "ki", "kd"))
            print(f"  gains {result.parameters}: {'the shipped ones, bit for bit' if same else 'NOT the shipped ones'}")
    if len(found) == 2:
        (serial, gains), (chosen, chosen_gains) = found.values()
        print(f"  one thread / as chosen: {serial / chosen:.2f}x; the same gains: {gains == chosen_gains}")


if __name__ == "__main__":
    main()
