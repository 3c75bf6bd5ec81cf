"""pam-gym emulator: the emulated bench as its own process, served on 127.0.0.1.

The hardware environment (backend="remote") or a pam_gym.hardware.remote.RemoteBackend connects
to it. It prints the port it listens on (useful with --port 0: any free port), serves until
Ctrl-C or SIGTERM, and then commands the safe voltage before it exits.
"""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import existing_file, integer, number, positive, realtime_priority

USAGE_ERROR = 2  # the exit status of a bad option, as argparse's


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("emulator", help="serve the emulated bench (the plant behind a DAQ's voltages) on "
                                             "127.0.0.1 for the hardware environment, until Ctrl-C or SIGTERM")
    parser.add_argument("--port", type=integer(0, "the port"), default=5555,
                        help="TCP port on 127.0.0.1 (0: any free port; the chosen one is printed)")
    parser.add_argument("--seed", type=integer(0, "the seed"), default=0, help="seed of the sensor noise (>= 0)")
    parser.add_argument("--params", type=existing_file, default=None,
                        help="parameter file (JSON, PAMParams.save) of the plant (default: the bench preset)")
    parser.add_argument("--watchdog", type=positive("the watchdog timeout", "s"), default=None,
                        help="device watchdog [s]: go to the safe voltage and lock when no timer reset comes "
                             "for this long (default: 0.5, pam_gym.hardware.remote.EMULATOR_WATCHDOG)")
    parser.add_argument("--no-watchdog", action="store_true",
                        help="run without the device watchdog: a client that stops leaves the valve where it was")
    parser.add_argument("--busy-poll", type=number("the busy poll", "s", 0.0, 1.0), default=None,
                        help="[s] how long a connection polls for its next request before it blocks: keeps a "
                             "core busy while a controller is connected, for timing like a card's (default "
                             "0.02; 0: never poll; 0 with --realtime-priority)")
    parser.add_argument("--realtime-priority", type=realtime_priority, default=None,
                        help="serve at Linux's SCHED_FIFO of this priority (1-99; needs root or CAP_SYS_NICE), "
                             "without polling (default: the default scheduling)")
    return parser


def run(args: argparse.Namespace) -> int:
    from pam_gym.hardware.remote import EMULATOR_WATCHDOG, serve_until_stopped, start_emulator
    from pam_gym.physics.params import PAMParams

    try:
        if args.no_watchdog and args.watchdog is not None:
            raise ValueError(f"--watchdog {args.watchdog:g} with --no-watchdog: choose one")
        watchdog = None if args.no_watchdog else (EMULATOR_WATCHDOG if args.watchdog is None else args.watchdog)
        params = None if args.params is None else PAMParams.load(args.params)
        server = start_emulator(params, port=args.port, seed=args.seed, watchdog=watchdog,
                                busy_poll=args.busy_poll, realtime_priority=args.realtime_priority)
    except (ValueError, OSError) as exc:  # a bad file or option, or the port is taken
        print(f"pam-gym emulator: {exc}", file=sys.stderr)
        return USAGE_ERROR
    bench = server.bench
    print(f"pam-gym emulator: listening on {server.host}:{server.port} (safe voltage {bench.safe_voltage:g} V, "
          f"watchdog {'off' if watchdog is None else f'{watchdog:g} s'}); Ctrl-C to stop", flush=True)
    serve_until_stopped(server)
    print(f"pam-gym emulator: stopped; {len(bench.command_history)} valve commands received, the valve is at the "
          f"safe voltage {bench.safe_voltage:g} V", file=sys.stderr, flush=True)
    return 0
