"""Monte-Carlo sweep speed: 1,000 plant variations x every shipped controller x 20 s, per controller and executor.

The sweep of ``pam-gym sweep`` (:func:`pam_gym.evaluation.sweep.run_sweep` on
:class:`~pam_gym.evaluation.sweep.PlantVariations` around ``PAMParams.bench()``,
the paper's 0.05 Hz sine), timed once per executor: in this process, on local
worker processes, and on a local Ray instance (when ray is installed; ``pip
install "pam-gym[ray]"``). Each controller is timed on its own; the executor's
start-up (worker processes importing pam-gym, a Ray instance starting) is
reported apart. The issue's target: the whole sweep in under 2 minutes on
this machine. Every executor's numbers are checked against the first one's,
bit for bit. The load average before and after is reported: on a shared
machine the wall time varies with it, the CPU time hardly, so the CPU seconds
are reported too (this process's per controller in process; the workers'
in all, read when the pool has ended; Ray's workers are not this process's
children and are not counted): CPU seconds / cores is the wall time on an
idle machine.

``--quick`` (a smoke test): 4 variations of 0.5 s in batches of 2, in process and
on 1 worker process, without the RL agent (loading torch and stable-baselines3 in every
worker costs more than the rest of the smoke test; tests/test_sweep.py covers it).

    python benchmarks/sweep_speed.py [--quick] [--variations 1000] [--duration 20]
        [--executors inprocess,processes,ray] [--workers N] [--batch-size B]
        [--output results/sweep_speed.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pam_gym.evaluation import Scenario
from pam_gym.evaluation.executors import make_executor
from pam_gym.evaluation.sweep import PlantVariations, auto_batch_size, run_sweep
from pam_experiment.sweep import shipped_factories


def identical(a: dict, b: dict) -> bool:
    """The same metrics, bit for bit (NaN equal to NaN)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def children_cpu_seconds() -> float:
    """CPU time [s] of this process's ended (and waited for) children so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke test: 4 variations of 0.5 s")
    parser.add_argument("--variations", type=int, default=None, help="plant variations (default 1000)")
    parser.add_argument("--duration", type=float, default=None, help="seconds per run (default 20)")
    parser.add_argument("--executors", default=None, help="comma-separated: inprocess, processes, ray")
    parser.add_argument("--workers", type=int, default=None, help="processes / Ray CPUs (default: all CPUs)")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="variations per vector env (default: the variations over the workers, at most 500)")
    parser.add_argument("--output", type=Path, default=Path("results/sweep_speed.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    count = args.variations or (4 if args.quick else 1000)
    duration = args.duration or (0.5 if args.quick else 20.0)
    batch_size = args.batch_size or (2 if args.quick else None)
    workers = args.workers or (1 if args.quick else None)
    names = (args.executors or ("inprocess,processes" if args.quick else "inprocess,processes,ray")).split(",")
    if "ray" in names and importlib.util.find_spec("ray") is None:
        print('skipping the ray executor: cannot import ray (pip install "pam-gym[ray]")', file=sys.stderr)
        names.remove("ray")
    factories, notes = shipped_factories(rl=not args.quick)
    for note in notes:
        print(note, file=sys.stderr)
    plants = PlantVariations(count, seed=0)
    scenario = Scenario("sweep", "sine", duration=duration, seed=0)
    load_before = os.getloadavg()
    print(f"sweep of {count} plant variations x {len(factories)} controllers x {duration:g} s, batches of "
          f"{batch_size or 'auto'}, on {os.cpu_count()} CPUs (load average {load_before[0]:.2f} over the last minute)")
    report = {"variations": count, "duration_s": duration, "batch_size": batch_size, "cpus": os.cpu_count(),
              "load_average_before": load_before, "executors": {}}
    reference: dict[str, dict] = {}
    for name in names:
        clock, children = time.perf_counter(), children_cpu_seconds()
        with make_executor(name, workers=workers if name != "inprocess" else None) as executor:
            executor.map(abs, range(executor.workers))  # the workers start on their first jobs
            startup = time.perf_counter() - clock
            seconds, cpu, same = {}, {}, True
            for label, factory in factories.items():
                clock, own = time.perf_counter(), time.process_time()
                result = run_sweep({label: factory}, plants, scenario, executor=executor, batch_size=batch_size)
                seconds[label] = time.perf_counter() - clock
                cpu[label] = time.process_time() - own
                metrics = result.metrics[label]
                same = same and identical(reference.setdefault(label, metrics), metrics)
            n_workers = executor.workers
        total = sum(seconds.values())
        entry = {"workers": n_workers, "batch_size": batch_size or auto_batch_size(count, n_workers),
                 "startup_s": startup, "seconds": seconds, "total_s": total, "identical_to_first": same}
        if name == "inprocess":
            entry["cpu_seconds"] = cpu
        elif name == "processes":  # the pool has ended: its workers' CPU time is now counted
            entry["workers_cpu_s"] = children_cpu_seconds() - children
        report["executors"][name] = entry
        print(f"{name:>10} ({n_workers} worker(s), batches of {entry['batch_size']}, start-up {startup:.1f} s): "
              f"total {total:.1f} s; "
              + ", ".join(f"{label} {s:.1f} s" for label, s in seconds.items())
              + f"; results {'identical to' if same else 'DIFFER from'} {names[0]}'s")
        if name == "inprocess":
            print(f"{'':>10} CPU time: {sum(cpu.values()):.1f} s; "
                  + ", ".join(f"{label} {s:.1f} s" for label, s in cpu.items()))
        elif name == "processes":
            print(f"{'':>10} CPU time of the workers (start-up included): {entry['workers_cpu_s']:.1f} s")
    report["load_average_after"] = os.getloadavg()
    best = min(report["executors"].items(), key=lambda kv: kv[1]["total_s"] + kv[1]["startup_s"])
    print(f"fastest: {best[0]}, {best[1]['total_s'] + best[1]['startup_s']:.1f} s with start-up "
          f"(target: under 120 s for 1,000 x 20 s); load average after {report['load_average_after'][0]:.2f}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=1) + "\n")
    print(f"saved {args.output}")
    return 0 if all(e["identical_to_first"] for e in report["executors"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
