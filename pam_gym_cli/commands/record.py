"""pam-gym record: the PID-DNN pipeline's open-loop excitation recordings, in simulation or on a bench."""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import (duration, existing_file, integer, number, output_folder, positive,
                                 realtime_priority, seeds)

#: The longest control period [s] both the simulated and the hardware environment accept.
MAX_DT = 1.0


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("record", help="open-loop excitation recordings (APRBS per seed, and eq. 21) for "
                                           "training the PID-DNN's network")
    parser.add_argument("--output-dir", type=output_folder, default="results/pid_dnn/data",
                        help="folder for the recording files (aprbs_<seed>.npz, eq21.npz)")
    parser.add_argument("--preset", choices=("bench", "default", "paper"), default="bench",
                        help="plant preset the excitation drives")
    parser.add_argument("--mass", type=positive("the mass", "kg"), default=5.0, help="load mass [kg] (> 0)")
    parser.add_argument("--seeds", type=seeds, default=(1, 2, 3), help="APRBS seeds, comma-separated (e.g. 1,2,3)")
    parser.add_argument("--duration", type=duration, default=120.0, help="seconds per recording (>= 0.001)")
    parser.add_argument("--no-eq21", action="store_true", help="skip the recording of the paper's eq. 21 signal")
    parser.add_argument("--hardware", choices=("emulated", "remote", "nidaqmx"), default=None,
                        help="record on a bench through PAMPositionHardware-v0 instead of the simulation: the "
                             "emulated bench (calibrated at start), a pam-gym emulator at --port, or a National "
                             "Instruments card (--config); each episode's file also goes to OUTPUT_DIR/episodes/")
    parser.add_argument("--calibration", type=existing_file, default=None,
                        help="bench calibration file from pam-gym calibrate (required for remote and nidaqmx)")
    parser.add_argument("--port", type=integer(1, "the port"), default=5555,
                        help="port of the pam-gym emulator on 127.0.0.1 (--hardware remote)")
    parser.add_argument("--config", type=existing_file, default=None,
                        help="the card's channel configuration file (--hardware nidaqmx)")
    parser.add_argument("--dt", type=number("the control period", "s", 0.0, MAX_DT, above=True), default=None,
                        help="control period [s], in (0, 1] (default 0.001 in simulation, 0.005 on a bench)")
    parser.add_argument("--realtime-priority", type=realtime_priority, default=None,
                        help="on a bench: run each episode at Linux's SCHED_FIFO of this priority (1-99; needs "
                             "root or CAP_SYS_NICE; default: the default scheduling)")
    parser.add_argument("--compensate-deadband", action="store_true",
                        help="jump the valve's dead band in the command path (the environments' option)")
    return parser


def run(args: argparse.Namespace) -> int:
    from controllers.pid_dnn.pipeline import record
    from pam_gym.hardware.backend import DaqNotFoundError

    if args.dt is not None and args.dt > args.duration:
        print(f"pam-gym record: error: --dt {args.dt:g} s is longer than a recording (--duration {args.duration:g} s)",
              file=sys.stderr)
        return 2
    if args.hardware == "nidaqmx" and args.config is None:
        print("pam-gym record: error: --hardware nidaqmx needs --config FILE (the card's channels)", file=sys.stderr)
        return 2
    if args.hardware in ("remote", "nidaqmx") and args.calibration is None:
        print(f"pam-gym record: error: --hardware {args.hardware} needs --calibration FILE (measure it with "
              f"pam-gym calibrate --backend {args.hardware} --out FILE)", file=sys.stderr)
        return 2
    if args.realtime_priority is not None:
        from pam_gym.hardware.realtime import RealtimeThreads

        if args.hardware is None:
            print("pam-gym record: error: --realtime-priority is for a bench (--hardware); the simulation does not "
                  "run in real time", file=sys.stderr)
            return 2
        try:
            RealtimeThreads(args.realtime_priority)  # refused before a bench is touched
        except OSError as exc:  # PermissionError among them
            print(f"pam-gym record: error: {exc}", file=sys.stderr)
            return 2
    try:
        record(args.output_dir, preset=args.preset, mass=args.mass, seeds=args.seeds, duration=args.duration,
               eq21=not args.no_eq21, dt=args.dt, hardware=args.hardware, calibration=args.calibration,
               port=args.port, config=args.config, realtime_priority=args.realtime_priority,
               compensate_deadband=args.compensate_deadband)
    except DaqNotFoundError as exc:  # no emulator at --port, no card: nothing was driven
        print(f"pam-gym record: error: {exc}", file=sys.stderr)
        return 2
    return 0
