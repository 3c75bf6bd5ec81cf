"""System identification: time to fit six plant fields to 60 s of APRBS data, and what it recovers.

Two cases, the same truth: the bench preset (``PAMParams.bench()``, with the bench's loop
``Sensing.bench()``: its sensor noise and one period of command delay) with the six fitted fields
moved by up to 30 % (drawn from ``--seed``): discharge coefficient, damping, Coulomb friction, valve
lag, dead band and mass.

* **simulation**: ``PAMPosition-v0`` at 1 ms. One APRBS recording of ``--seconds`` (seed 1) is
  fitted by ``pam_gym.identification.identify`` from the unmoved bench preset; a second one
  (seed 2) is held out.
* **emulated bench**: the same plant in an ``EmulatedBench`` (virtual clock, sensor noise through
  16-bit converters, the latency one 5 ms period), calibrated by ``calibrate``, recorded by
  ``PAMPositionHardware-v0`` at its 5 ms control period (``compensate_deadband=False``, so the
  bench's dead band in volts is the plant's fraction of the opening; the safety's neutral-shift
  threshold at the full opening, as ``pam-gym record --hardware`` sets it) into Recording files, reloaded
  and fitted with the command delay (a profile over whole periods) beside the six fields.

Reported per case and field: the true and fitted values, the relative error, the standard error,
and whether the truth lies inside the 95 % interval; the fit's wall time; the NRMSE on the fitting
and the held-out recording. ``--quick`` (a smoke test, seconds): 5 s of data.

    python benchmarks/identification_speed.py [--quick] [--output results/identification_speed.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import pam_gym  # noqa: F401  (registers PAMPosition-v0 and PAMPositionHardware-v0)
from controllers.pid_dnn.data import record_excitation
from pam_gym.hardware.calibration import calibrate
from pam_gym.hardware.emulated import EmulatedBench
from pam_gym.hardware.safety import SafetyConfig
from pam_gym.identification import identify
from pam_gym import PAMParams, Sensing
from pam_gym.recording import Recording
from pam_gym.signals.excitations import APRBS
from controllers.pid_dnn.pipeline import HARDWARE_NEUTRAL_SHIFT_THRESHOLD

FIELDS = ("discharge_coefficient", "damping", "coulomb_friction", "valve_time_constant", "valve_deadband", "mass")
BENCH_DT = 0.005  # [s] the hardware environment's default control period
DELAY = "command_delay_periods"  # the command delay's name in a fit


def fit_and_report(fitting: Recording, held_out: Recording, truth: PAMParams, start: PAMParams,
                   fields: tuple[str, ...]) -> dict:
    """Fit ``fields`` to ``fitting`` from ``start``; print the table against ``truth``; the report's entry."""
    began = time.perf_counter()
    result = identify(fitting, fields, start, command_delay_periods=Sensing.bench().command_delay_periods)
    fit_seconds = time.perf_counter() - began
    quality = result.nrmse(held_out)
    print(f"fit of {len(FIELDS)} fields{' and the command delay' if DELAY in fields else ''} to "
          f"{fitting.t[-1]:.3g} s at {fitting.dt * 1e3:.3g} ms ({fitting.num_samples} samples): {fit_seconds:.1f} s, "
          f"{result.njev} Jacobians, {result.nfev} evaluations")
    print(f"{'field':<22} {'true':>11} {'fitted':>11} {'rel. error':>11} {'std error':>10} {'in 95 %':>8}  unit")
    entries = {}
    true_delay = Sensing.bench().command_delay_periods
    inside = result.contains(truth, true_delay)
    for name in fields:
        true = true_delay if name == DELAY else getattr(truth, name)
        fitted, se = result.values[name], result.standard_errors[name]
        rel = (fitted - true) / true
        print(f"{name:<22} {true:>11.5g} {fitted:>11.5g} {100 * rel:>10.3f}% {se:>10.3g} {str(inside[name]):>8}  "
              f"{result.units[name]}")
        entries[name] = {"true": true, "fitted": fitted, "relative_error": rel, "standard_error": se,
                         "interval_95": list(result.intervals[name]), "inside": inside[name],
                         "unit": result.units[name]}
    print(f"NRMSE on the fitting recording: position {100 * result.fit_nrmse[0]['position']:.3f} %, "
          f"pressure {100 * result.fit_nrmse[0]['pressure']:.3f} %; held out (another APRBS seed, free run): "
          f"position {100 * quality['position']:.3f} %, pressure {100 * quality['pressure']:.3f} %")
    return {"seconds_of_data": float(fitting.t[-1]), "dt_s": fitting.dt, "fit_seconds": fit_seconds,
            "njev": result.njev, "nfev": result.nfev, "fields": entries, "fit_nrmse": result.fit_nrmse[0],
            "held_out_nrmse": quality, "residual_std": result.residual_std, "warnings": list(result.warnings)}


def bench_recordings(truth: PAMParams, seconds: float, folder: Path) -> tuple[Recording, Recording, float]:
    """Calibrate an emulated bench of ``truth`` and record APRBS seeds 1 and 2 through the hardware
    environment; the two files, reloaded, and the seconds it took (calibration included)."""
    began = time.perf_counter()
    bench = EmulatedBench(truth, sensing=Sensing.bench(), control_period=BENCH_DT, clock="virtual", seed=0)
    env = gym.make("PAMPositionHardware-v0", backend=bench, calibration=calibrate(bench), dt=BENCH_DT,
                   episode_seconds=seconds, reference="constant", compensate_deadband=False, recording_dir=folder,
                   safety=SafetyConfig(neutral_shift_threshold=HARDWARE_NEUTRAL_SHIFT_THRESHOLD))
    try:
        paths = []
        for seed in (1, 2):
            record_excitation(APRBS(seconds, seed=seed), env, seed=seed)
            paths.append(env.unwrapped.last_recording_path)
    finally:
        env.close()
    return Recording.load(paths[0]), Recording.load(paths[1]), time.perf_counter() - began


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
    moves = {name: float(rng.uniform(0.7, 1.3)) for name in FIELDS}
    truth = start.replace(**{name: getattr(start, name) * moves[name] for name in FIELDS})
    print("== simulation (PAMPosition-v0)")
    env = gym.make("PAMPosition-v0", params=truth, sensing=Sensing.bench(), episode_seconds=seconds)
    fitting = record_excitation(APRBS(seconds, seed=1), env, seed=1)
    held_out = record_excitation(APRBS(seconds, seed=2), env, seed=2)
    report = fit_and_report(fitting, held_out, truth, start, FIELDS)

    print(f"== emulated bench (PAMPositionHardware-v0 at {BENCH_DT * 1e3:g} ms, calibrated, recording files)")
    with tempfile.TemporaryDirectory() as folder:
        fitting, held_out, record_seconds = bench_recordings(truth, seconds, Path(folder))
    print(f"calibrated and recorded 2 x {seconds:g} s on the virtual clock in {record_seconds:.1f} s")
    bench = fit_and_report(fitting, held_out, truth, start, FIELDS + (DELAY,))
    report["emulated_bench"] = {**bench, "record_seconds": record_seconds}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"saved {args.output}")


if __name__ == "__main__":
    main()
