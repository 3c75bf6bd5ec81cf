"""The PID-DNN's sine criteria on sines and masses that no tuning or judged comparison uses.

For each sine, the hand-tuned PID, the PSO-PID and the PID-DNN (the shipped ones, of the variant
with or without the valve's dead band compensated) run on ``PAMParams.bench()`` at each mass, and
each row says whether the PID-DNN's criteria hold there: ITAE below the PSO-PID's and at least
1.5x below the hand-tuned PID's, RMS error below the hand-tuned PID's, largest error under 2.3 %
of the stroke, action variation at most 1.5x the PSO-PID's.

    python benchmarks/sine_study.py                          # the seven study sines at 3.5 and 6 kg
    python benchmarks/sine_study.py --compensate-deadband    # the "compensated" variant
    python benchmarks/sine_study.py --quick                  # one other sine at one mass, 6 s
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.pid_dnn.pipeline import comparison_row, default_policies, evaluation_scenarios
from pam_gym.evaluation import run_scenarios
from pam_gym.physics.analysis import check_feasible
from pam_gym.signals.references import Sine

#: (amplitude [m], frequency [Hz], offset [m]) of sines over the bench's 100 mm stroke that no
#: tuning, judged comparison or test uses: slow to fast, over the full stroke and part of it, each
#: feasible at 3 to 7 kg (at most 85 % of the speed limit).
STUDY_SINES = ((0.045, 0.02, 0.05), (0.035, 0.03, 0.045), (0.045, 0.03, 0.05), (0.03, 0.04, 0.05),
               (0.04, 0.05, 0.05), (0.03, 0.06, 0.05), (0.015, 0.1, 0.05))
#: The policies' labels, as :func:`controllers.pid_dnn.pipeline.compare`'s defaults.
STUDIED = ("PID hand-tuned", "PID PSO", "PID-DNN")
#: The criteria a row reports, each true or false.
CRITERIA = ("below_pso", "hand_ratio_ok", "rms_below_hand", "max_error_ok", "variation_ok")


def sine_study(sines: Sequence[tuple[float, float, float]] = STUDY_SINES, masses: Sequence[float] = (3.5, 6.0), *,
               policies: dict[str, Any] | None = None, duration: float = 48.0, warmup: float = 2.0,
               output: str | Path | None = None, compensate_deadband: bool = False) -> list[dict[str, Any]]:
    """The issue's criteria for the sine, checked on other sines and masses (with the valve's dead
    band jumped: ``compensate_deadband``).

    For each ``(amplitude, frequency, offset)`` [m, Hz, m], the controllers of
    :func:`controllers.pid_dnn.pipeline.compare` (``policies`` must have its labels "PID hand-tuned",
    "PID PSO", "PID-DNN") on the sine at ``masses`` [kg]. A row holds the three mean
    ITAEs [mm s^2], RMS errors [mm] and action
    variations [mm^2/s], the PID-DNN's largest error [% of the stroke], and whether each
    criterion holds: ITAE below the PSO-PID's (``below_pso``), at least 1.5x below the
    hand-tuned PID's (``hand_ratio``, ``hand_ratio_ok``), RMS error below the hand-tuned PID's,
    maximum error under 2.3 % of the stroke, action variation at most 1.5x the PSO-PID's.
    Prints the table; writes it as JSON to ``output``. Returns the rows. A sine that the plant
    cannot follow at one of the masses (:func:`pam_gym.physics.analysis.check_feasible`) is refused.
    """
    policies = default_policies(compensate_deadband=compensate_deadband) if policies is None else policies
    if set(STUDIED) - set(policies):
        raise ValueError(f"sine_study needs the policies {list(STUDIED)}, got {list(policies)}")
    studied = []
    for amplitude, frequency, offset in sines:  # all checked before any runs
        sine = Sine(amplitude=amplitude, frequency=frequency, offset=offset)
        scenarios = [s for s in evaluation_scenarios(masses, duration, warmup, sine, compensate_deadband)
                     if s.name.startswith("sine")]
        for scenario in scenarios:
            verdict = check_feasible(sine, scenario.params, duration)
            if not verdict.feasible:
                raise ValueError(f"sine (amplitude {amplitude!r} m, frequency {frequency!r} Hz, offset {offset!r} m) "
                                 f"is not feasible at {scenario.params.mass:g} kg: {verdict.message}")
        studied.append(((amplitude, frequency, offset), scenarios))
    rows = []
    for (amplitude, frequency, offset), scenarios in studied:
        means = {}
        for label in STUDIED:
            _, results = run_scenarios(policies[label], scenarios, name=label)
            r = comparison_row(label, "sine", scenarios, results)
            means[label] = {key: float(np.mean(r[key])) for key in ("itae_mm_s2", "rms_error_mm",
                                                                     "action_variation_mm2_s")}
            means[label]["max_error_percent"] = float(max(r["max_error_percent"]))
        hand, pso, dnn = (means[k] for k in STUDIED)
        ratio = hand["itae_mm_s2"] / dnn["itae_mm_s2"]
        checks = {"below_pso": dnn["itae_mm_s2"] < pso["itae_mm_s2"], "hand_ratio_ok": ratio >= 1.5,
                  "rms_below_hand": dnn["rms_error_mm"] < hand["rms_error_mm"],
                  "max_error_ok": dnn["max_error_percent"] < 2.3,
                  "variation_ok": dnn["action_variation_mm2_s"] <= 1.5 * pso["action_variation_mm2_s"]}
        rows.append({"amplitude_m": amplitude, "frequency_hz": frequency, "offset_m": offset,
                     "masses_kg": list(masses), "controllers": means, "hand_ratio": ratio, **checks,
                     "all_hold": all(checks.values())})
    print(format_study(rows), flush=True)
    if output is not None:
        Path(output).parent.mkdir(parents=True, exist_ok=True)
        Path(output).write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def format_study(rows: list[dict[str, Any]]) -> str:
    """The rows of :func:`sine_study` as a table, one sine a line."""
    head = (f"{'sine [mm, Hz]':<16} {'ITAE hand / PSO / DNN [mm s^2]':<32} {'ratio':>5} "
            f"{'RMS hand / PSO / DNN [mm]':<26} {'max %':>5} {'dA/dt PSO / DNN':<16} criteria")
    lines = [f"masses {rows[0]['masses_kg'] if rows else []} kg", head]
    for r in rows:
        c = r["controllers"]
        lo, hi = 1e3 * (r["offset_m"] - r["amplitude_m"]), 1e3 * (r["offset_m"] + r["amplitude_m"])
        itae = " / ".join(f"{c[k]['itae_mm_s2']:.1f}" for k in STUDIED)
        rms = " / ".join(f"{c[k]['rms_error_mm']:.3f}" for k in STUDIED)
        var = " / ".join(f"{c[k]['action_variation_mm2_s']:.0f}" for k in STUDIED[1:])
        failed = [k for k in CRITERIA if not r[k]]
        lines.append(f"{lo:3.0f}-{hi:3.0f} {r['frequency_hz']:<6g}  {itae:<32} {r['hand_ratio']:5.2f} {rms:<26} "
                     f"{c['PID-DNN']['max_error_percent']:5.2f} {var:<16} "
                     + ("all hold" if not failed else "fails " + ", ".join(failed)))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="one sine (20-80 mm at 0.1 Hz) at 3.5 kg for 6 s (a smoke run)")
    parser.add_argument("--compensate-deadband", action="store_true",
                        help="the variant tuned with the valve's dead band jumped, run on that valve")
    parser.add_argument("--output", type=Path, default=None, help="JSON file for the rows")
    args = parser.parse_args(argv)
    if args.quick:
        sine_study([(0.03, 0.1, 0.05)], (3.5,), duration=6.0, warmup=1.0, output=args.output,
                   compensate_deadband=args.compensate_deadband)
    else:
        sine_study(output=args.output, compensate_deadband=args.compensate_deadband)


if __name__ == "__main__":
    main()
