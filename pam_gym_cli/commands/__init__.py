"""One module per ``pam-gym`` subcommand: ``add_parser(sub)`` defines its options, ``run(args)``
calls the library and returns the exit status. ``COMMANDS`` is their order in ``pam-gym --help``."""

from pam_gym_cli.commands import (analyse, bench, calibrate, compare, emulator, export_minari, identify, power_up,
                                  record, sweep, throughput, train_dnn, train_rl, tune)

__all__ = ["COMMANDS"]

COMMANDS = (bench, throughput, compare, tune, analyse, record, train_dnn, train_rl, identify, export_minari, emulator,
            calibrate, power_up, sweep)
