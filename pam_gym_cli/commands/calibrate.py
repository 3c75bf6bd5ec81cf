"""pam-gym calibrate: measure a bench's calibration through a DAQ backend and write the file.

The run ends, on success and on every failure, with the valve at the safe voltage of what it has
measured (the calibration's, or full vent once the fill polarity is known), and the backend is
closed with it: never with the configuration's, which vents only if the bench is plumbed as assumed.
"""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import existing_file, integer, output_file, positive


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("calibrate", help="measure a bench's calibration (sensor zeros and gains, valve "
                                              "neutral, polarity and dead band) and write it to a file")
    parser.add_argument("--backend", choices=("emulated", "remote", "nidaqmx"), default="emulated",
                        help="the DAQ: the emulated bench in process, pam-gym emulator over loopback, or an "
                             "NI card")
    parser.add_argument("--port", type=integer(1, "the port"), default=5555,
                        help="port of pam-gym emulator on 127.0.0.1 (--backend remote)")
    parser.add_argument("--config", type=existing_file, default=None,
                        help="the card's configuration file (--backend nidaqmx)")
    parser.add_argument("--pressure-trip", type=positive("the pressure trip", "Pa"), default=None,
                        help="[Pa gauge] stop the run, venting, above this pressure (default: the bench preset's "
                             "supply, 5 bar gauge, + 10 %%; raise it for a higher supply, within the transmitter's "
                             "span of 10 bar)")
    parser.add_argument("--out", type=output_file, required=True, help="calibration file (JSON) to write")
    return parser


def run(args: argparse.Namespace) -> int:
    """Calibrate, print the table, write the file; exit status 0, 1 when the bench fails, 2 on a bad option."""
    from pam_gym.hardware.backend import DaqError
    from pam_gym.hardware.calibration import calibrate, open_backend

    if args.backend == "nidaqmx" and args.config is None:
        print("pam-gym calibrate: error: --backend nidaqmx needs --config FILE (the card's channels)", file=sys.stderr)
        return 2
    try:
        daq = open_backend(args.backend, port=args.port, config=args.config)
    except ValueError as exc:  # the --config file is not a card configuration: nothing was touched
        print(f"pam-gym calibrate: error: --config {exc}", file=sys.stderr)
        return 2
    except DaqError as exc:
        print(f"pam-gym calibrate: {exc}", file=sys.stderr)
        return 1
    try:
        print(f"pam-gym calibrate: measuring through {type(daq).__name__} (the mass moves over the whole "
              "stroke; about a minute on a bench)", flush=True)
        calibration = calibrate(daq, pressure_trip_pa=args.pressure_trip)
    except ValueError as exc:  # an option out of range for this bench, refused before any command
        print(f"pam-gym calibrate: error: {exc}", file=sys.stderr)
        return 2
    except DaqError as exc:
        print(f"pam-gym calibrate: {exc}; the valve was left at {daq.safe_voltage:.4g} V", file=sys.stderr)
        return 1
    finally:
        daq.close()  # with the measured safe voltage: calibrate made it the backend's
    print(calibration.table())
    calibration.save(args.out)
    print(f"pam-gym calibrate: wrote {args.out}")
    if args.backend == "nidaqmx":
        print(f"pam-gym calibrate: once per bench, make its safe voltage the card's power-up state: pam-gym power-up "
              f"--calibration {args.out} --config {args.config}")
    return 0
