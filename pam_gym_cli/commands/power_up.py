"""pam-gym power-up: one-time bench setup, the NI card's analog power-up state set to the calibrated safe voltage.

A device reset or a power cycle leaves an NI card's analog output at its power-up state: 0 V unless
set, full flow on an MPYE. This writes the calibration's safe voltage there (the card's EEPROM,
through pam_gym.hardware.nidaq.set_power_up_state), reads it back and reports. Run it once per
bench, and again only after a new calibration moved the safe voltage: nothing else in pam-gym
writes the EEPROM.
"""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.options import existing_file


def add_parser(sub) -> argparse.ArgumentParser:
    parser = sub.add_parser("power-up", help="one-time setup: write the calibrated safe voltage as the NI card's "
                                             "analog power-up state (what a device reset leaves on the valve) and "
                                             "read it back")
    parser.add_argument("--calibration", type=existing_file, required=True,
                        help="the bench's calibration file (pam-gym calibrate): its safe voltage is written")
    parser.add_argument("--config", type=existing_file, required=True,
                        help="the card's configuration file (NidaqConfig): its device and valve output")
    return parser


def run(args: argparse.Namespace) -> int:
    """Write and read back the power-up state; exit status 0, 1 when the card refuses or fails, 2 on a bad file."""
    from pam_gym.hardware.backend import DaqError
    from pam_gym.hardware.calibration import Calibration, check_safe_voltage
    from pam_gym.hardware.nidaq import NidaqConfig, set_power_up_state

    try:
        calibration = Calibration.load(args.calibration)
        config = NidaqConfig.load(args.config)
    except ValueError as exc:
        print(f"pam-gym power-up: error: {exc}", file=sys.stderr)
        return 2
    channel = config.physical(config.valve)
    volts = calibration.safe_voltage
    if calibration.volts_to_opening(0.0) > 0.0:  # NI's reset state, and an unpowered card's output
        print(f"pam-gym power-up: warning: 0 V fills the muscle on this bench (neutral "
              f"{calibration.neutral_voltage:.4g} V, fill polarity {calibration.fill_polarity:+d}): whenever the card "
              "is unpowered, or resets before its power-up state applies, the valve fills; plumb the muscle to the "
              "other working port where you can, and fit an emergency stop that cuts the supply", file=sys.stderr)
    try:
        check_safe_voltage(calibration, config.safe_voltage)
    except ValueError as exc:
        print(f"pam-gym power-up: warning: the configuration's safe_voltage_V: {exc}; set it to {volts:.6g} V "
              f"in {args.config}", file=sys.stderr)
    print(f"pam-gym power-up: writing {volts:.6g} V (the calibration's safe voltage, venting) as the power-up "
          f"state of {channel}", flush=True)
    try:
        read_back = set_power_up_state(config.device, config.valve, volts)
    except DaqError as exc:
        print(f"pam-gym power-up: {exc}", file=sys.stderr)
        return 1
    print(f"pam-gym power-up: {channel} reads back {read_back:.6g} V: after a device reset or a power cycle the "
          "valve vents; check it once (docs/hardware.md, bench bring-up)")
    return 0
