"""Which sampling interval should the PID-DNN's network run at?

For each interval: train the network on the pipeline's APRBS recordings, report its validation
error, and measure the closed-loop ITAE on the bench sine and trapezoid at 3, 5, 7 kg with the
hand-tuned PID gains and with gains from a short PSO. The pipeline's default interval
(``controllers.pid_dnn.pipeline.DEFAULT_INTERVAL``) is the one this study picked.

    python benchmarks/interval_study.py            # 1-200 ms on results/pid_dnn/data (recorded if missing)
    python benchmarks/interval_study.py --quick    # 100 ms only, 20 epochs, 2 x 1 PSO, on a 60 s recording
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from controllers import HAND_TUNED_GAINS, PIDDNN
from controllers.pid_dnn.data import training_arrays
from controllers.pid_dnn.pipeline import RESULTS, record
from controllers.pid_dnn.training import train_dnn
from controllers.tuning import COST_WEIGHTS, bench_scenarios, piddnn_problem
from controllers.tuning import tune as pso_tune
from pam_gym import PAMParams, Sensing
from pam_gym.evaluation import Scenario, run_scenarios


def interval_study(recordings: Sequence[str | Path], intervals: Sequence[float] = (0.001, 0.005, 0.01, 0.02, 0.05,
                                                                                   0.1, 0.15, 0.2), *,
                   epochs: int = 10_000, seed: int = 0, tune_budget: tuple[int, int] = (12, 12),
                   tune_duration: float = 20.0, check_duration: float = 20.0,
                   output: str | Path | None = RESULTS / "interval_study.json"):
    """For each network interval [s]: train, report the validation error, and measure the
    closed-loop ITAE on the bench sine and trapezoid at 3, 5, 7 kg (``check_duration`` [s]) with the hand-tuned
    PID gains and with gains from a short PSO (``tune_budget`` = particles, iterations) on the
    tuning scenarios. Returns the rows (also written as JSON)."""
    files = [str(p) for p in recordings]
    check = [Scenario(f"{ref} {m:g} kg", ref, PAMParams.bench(mass=m), duration=check_duration,
                      sensing=Sensing.bench())
             for ref in ("sine", "trapezoid") for m in (3.0, 5.0, 7.0)]
    rows = []
    for interval in intervals:
        start = time.perf_counter()
        data = training_arrays(files, interval)
        res = train_dnn(data, epochs=epochs, seed=seed, progress=False)
        net = res.network
        row = {"interval_ms": interval * 1e3, "validation_rms_mm2": res.report["validation"]["rms_error_mm2"],
               "validation_max_mm2": res.report["validation"]["max_error_mm2"],
               "validation_variance_mm4": res.report["validation"]["error_variance_mm4"],
               "train_seconds": res.report["seconds"]}
        _, r = run_scenarios(PIDDNN(net, **HAND_TUNED_GAINS), check)
        itae = [r[s.name].metrics["itae"] for s in check]
        row["hand_gains_itae_sine"] = float(np.mean(itae[:3]))
        row["hand_gains_itae_trapezoid"] = float(np.mean(itae[3:]))
        problem = piddnn_problem(net, bench_scenarios(tune_duration), **COST_WEIGHTS)
        tuned = pso_tune(problem, swarm_size=tune_budget[0], iterations=tune_budget[1], seed=seed)
        _, r = run_scenarios(PIDDNN(net, **tuned.parameters), check)
        itae = [r[s.name].metrics["itae"] for s in check]
        row["tuned_gains"] = tuned.parameters
        row["tuned_cost"] = tuned.cost
        row["tuned_itae_sine"], row["tuned_itae_trapezoid"] = float(np.mean(itae[:3])), float(np.mean(itae[3:]))
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        print(f"  {interval * 1e3:6g} ms: validation RMS {row['validation_rms_mm2']:.3f} mm^2 (max "
             f"{row['validation_max_mm2']:.2f}); ITAE hand gains sine {row['hand_gains_itae_sine']:.2f} trap "
             f"{row['hand_gains_itae_trapezoid']:.2f}; short-PSO cost {tuned.cost:.2f}, ITAE sine "
             f"{row['tuned_itae_sine']:.2f} trap {row['tuned_itae_trapezoid']:.2f}  ({row['seconds']:.0f} s)",
              flush=True)
    if output is not None:
        Path(output).parent.mkdir(parents=True, exist_ok=True)
        Path(output).write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="the 100 ms interval only, 20 epochs, a 2 x 1 PSO on 1 s, checked on 2 s (a smoke run)")
    parser.add_argument("--data", type=Path, default=RESULTS / "data",
                        help="folder of the APRBS recordings aprbs_1..3.npz (recorded there when missing)")
    parser.add_argument("--output", type=Path, default=RESULTS / "interval_study.json", help="JSON file for the rows")
    args = parser.parse_args(argv)
    if args.quick:
        recordings = [args.data / "aprbs_1.npz"]
        if not recordings[0].exists():
            record(args.data, seeds=(1,), duration=60.0, eq21=False)
        interval_study(recordings, (0.1,), epochs=20, tune_budget=(2, 1), tune_duration=1.0, check_duration=2.0,
                       output=args.output)
        return
    recordings = [args.data / f"aprbs_{seed}.npz" for seed in (1, 2, 3)]
    if not all(path.exists() for path in recordings):
        record(args.data, eq21=False)
    interval_study(recordings, output=args.output)


if __name__ == "__main__":
    main()
