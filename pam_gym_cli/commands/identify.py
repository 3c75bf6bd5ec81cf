"""pam-gym identify: fit plant parameters to recordings and write a parameter file."""

from __future__ import annotations

import argparse
import logging
import sys

from pam_gym.extras import missing
from pam_gym_cli.options import existing_file, integer, output_file, plot_file, positive


def fit_fields(text: str) -> tuple[str, ...]:
    """Comma-separated names of fittable PAMParams fields (and the command delay), each once."""
    from pam_gym.identification import FIT_BOUNDS

    fittable = sorted([*FIT_BOUNDS, "command_delay_periods"])
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} names no field; fittable: {','.join(fittable)}")
    unknown = [name for name in names if name not in fittable]
    if unknown:
        raise argparse.ArgumentTypeError(f"cannot fit {', '.join(unknown)}; fittable: {','.join(fittable)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text} names a field twice")
    return names


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("identify", help="fit plant parameters to recordings (system identification) and "
                                             "write a parameter file")
    parser.add_argument("recordings", nargs="+", type=existing_file, metavar="RECORDING",
                        help="recording files (.npz) to fit, e.g. from pam-gym record or a bench")
    parser.add_argument("--fit", type=fit_fields, required=True,
                        help="comma-separated fields to fit, e.g. discharge_coefficient,damping,coulomb_friction,"
                             "valve_time_constant,valve_deadband,mass")
    parser.add_argument("--initial", type=existing_file, default=None,
                        help="parameter file (JSON, PAMParams.save) to start from and to take the other fields "
                             "from (default: the bench preset)")
    parser.add_argument("--command-delay-periods", type=integer(0, "the command delay"), default=1,
                        help="command delay [control periods of the recordings] the replay applies, and the "
                             "start of its search when --fit names command_delay_periods (default 1: the bench's)")
    parser.add_argument("--output", type=output_file, default="results/identified_params.json",
                        help="parameter file (JSON with units) to write the fitted plant to")
    parser.add_argument("--plot", type=plot_file, default=None,
                        help="figure of measured against simulated position and pressure (default: the output "
                             "path with .png, when matplotlib is installed)")
    parser.add_argument("--no-plot", action="store_true", help="draw no figure")
    parser.add_argument("--validate", nargs="+", type=existing_file, default=[], metavar="RECORDING",
                        help="held-out recordings: report the fitted plant's NRMSE on them (the figure shows the "
                             "first)")
    parser.add_argument("--segment-seconds", type=positive("the segment length", "s"), default=None,
                        help="restart the replay from the measured state every this many seconds [s] "
                             "(default: one free run per recording)")
    parser.add_argument("--no-pressure", action="store_true",
                        help="fit to the position sensor alone (the pressure channel gets weight 0)")
    parser.add_argument("--iterations", type=integer(1, "the iterations"), default=30,
                        help="most Jacobian evaluations of the least-squares fit (>= 1)")
    return parser


def run(args: argparse.Namespace) -> int:
    import warnings

    from pam_gym.identification import IdentifiabilityWarning, check_finite, identify
    from pam_gym.physics.params import PAMParams
    from pam_gym.recording import Recording, RecordingError

    try:
        recordings = [Recording.load(path) for path in args.recordings]
        held_out = [Recording.load(path) for path in args.validate]
        for path, rec in zip([*args.recordings, *args.validate], [*recordings, *held_out]):
            check_finite(rec, str(path))  # the held-out ones too: found after the fit, the fit would be lost
        initial = PAMParams.load(args.initial) if args.initial is not None else None
    except (RecordingError, ValueError) as err:  # all name the file
        print(f"pam-gym identify: error: {err}", file=sys.stderr)
        return 2
    start = "the bench preset" if initial is None else str(args.initial)
    samples = sum(r.num_samples * r.num_members for r in recordings)
    print(f"fitting {', '.join(args.fit)} to {len(recordings)} recording(s), {samples} samples, from {start}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)  # the table lists them
        try:
            result = identify(recordings, args.fit, initial, command_delay_periods=args.command_delay_periods,
                              segment_seconds=args.segment_seconds,
                              weights={"pressure": 0.0} if args.no_pressure else None,
                              max_iterations=args.iterations, progress=logging.getLogger(__name__).info)
        except ValueError as err:
            print(f"pam-gym identify: error: {err}", file=sys.stderr)
            return 2
    print(result.table())
    for path, rec in zip(args.validate, held_out):
        quality = result.nrmse(rec)
        print(f"held-out {path}: position NRMSE {100 * quality['position']:.3f} %, "
              f"pressure NRMSE {100 * quality['pressure']:.3f} %")
    result.params.save(args.output)
    print(f"saved {args.output}")
    plot = args.plot
    if plot is None and not args.no_plot:
        absent = missing("matplotlib", "drawing the figure")
        if absent is None:
            plot = args.output.with_suffix(".png")
        else:
            print(f"no figure: {absent}")
    if plot is not None and not args.no_plot:
        result.plot(held_out[0] if held_out else recordings[0], plot)
        print(f"saved {plot} (measured against simulated position and pressure, "
              f"{'held-out' if held_out else 'fitting'} recording)")
    return 0
