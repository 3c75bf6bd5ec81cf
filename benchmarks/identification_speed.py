"""System identification: time to fit six plant fields to 60 s of APRBS data at 1 ms, and what it recovers.

The truth is the bench preset (``PAMParams.bench()``, with its sensor noise and one period of
command delay) with the six fitted fields moved by up to 30 % (drawn from ``--seed``):
discharge coefficient, damping, Coulomb friction, valve lag, dead band and mass. One APRBS
recording of ``--seconds`` (seed 1) is fitted by ``pam_gym.identification.identify`` from the
unmoved bench preset; a second one (seed 2) is held out. Reported per field: the true and
fitted values, the relative error, the standard error, and whether the truth lies inside the
95 % interval; the fit's wall time; the NRMSE on the fitting and the held-out recording.
``--quick`` (a smoke test, seconds): 5 s of data.

    python benchmarks/identification_speed.py [--quick] [--output results/identification_speed.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from controllers.pid_dnn.data import record_excitation
from pam_gym.identification import identify
from pam_gym.physics.params import UNITS, PAMParams
from pam_gym.signals.excitations import APRBS

FIELDS = ("discharge_coefficient", "damping", "coulomb_friction", "valve_time_constant", "valve_deadband", "mass")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 s of data instead of --seconds (a smoke test)")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the fitting recording [s]")
    parser.add_argument("--seed", type=int, default=0, help="seed of the moves of the true fields (>= 0)")
    parser.add_argument("--output", type=Path, default=Path("results/identification_speed.json"),
                        help="JSON report to write")
    args = parser.parse_args()
    seconds = 5.0 if args.quick else args.seconds
    rng = np.random.default_rng(args.seed)
    start = PAMParams.bench()
    truth = start.replace(**{name: getattr(start, name) * float(rng.uniform(0.7, 1.3)) for name in FIELDS})
    env = gym.make("PAMPosition-v0", params=truth, episode_seconds=seconds)
    fitting = record_excitation(APRBS(seconds, seed=1), env, seed=1)
    held_out = record_excitation(APRBS(seconds, seed=2), env, seed=2)

    began = time.perf_counter()
    result = identify(fitting, FIELDS, start)
    fit_seconds = time.perf_counter() - began
    quality = result.nrmse(held_out)
    print(f"fit of {len(FIELDS)} fields to {seconds:g} s at {fitting.dt * 1e3:.3g} ms "
          f"({fitting.num_samples} samples): {fit_seconds:.1f} s, {result.njev} Jacobians, {result.nfev} evaluations")
    print(f"{'field':<22} {'true':>11} {'fitted':>11} {'rel. error':>11} {'std error':>10} {'in 95 %':>8}  unit")
    fields = {}
    inside = result.contains(truth)
    for name in FIELDS:
        true, fitted, se = getattr(truth, name), result.values[name], result.standard_errors[name]
        rel = (fitted - true) / true
        print(f"{name:<22} {true:>11.5g} {fitted:>11.5g} {100 * rel:>10.3f}% {se:>10.3g} {str(inside[name]):>8}  "
              f"{UNITS[name]}")
        fields[name] = {"true": true, "fitted": fitted, "relative_error": rel, "standard_error": se,
                        "interval_95": list(result.intervals[name]), "inside": inside[name], "unit": UNITS[name]}
    print(f"NRMSE on the fitting recording: position {100 * result.fit_nrmse[0]['position']:.3f} %, "
          f"pressure {100 * result.fit_nrmse[0]['pressure']:.3f} %; held out (another APRBS seed, free run): "
          f"position {100 * quality['position']:.3f} %, pressure {100 * quality['pressure']:.3f} %")
    report = {"seconds_of_data": seconds, "dt_s": fitting.dt, "fit_seconds": fit_seconds, "njev": result.njev,
              "nfev": result.nfev, "fields": fields, "fit_nrmse": result.fit_nrmse[0], "held_out_nrmse": quality,
              "residual_std": result.residual_std, "warnings": list(result.warnings)}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"saved {args.output}")


if __name__ == "__main__":
    main()
