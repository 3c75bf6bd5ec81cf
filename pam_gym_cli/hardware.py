"""``pam-gym calibrate``: measure a bench's calibration through a DAQ backend and write the file."""

from __future__ import annotations

import sys
from pathlib import Path


def make_backend(backend: str, port: int | None = None, config: Path | None = None, host: str = "127.0.0.1",
                 seed: int = 0):
    """The DAQ backend named ``backend``: ``emulated`` (in process, virtual clock), ``remote``
    (``pam-gym emulator`` at host:port) or ``nidaqmx`` (the card of the ``config`` file)."""
    if backend == "emulated":
        from pam_gym.hardware.emulated import EmulatedBench

        return EmulatedBench(clock="virtual", seed=seed)
    if backend == "remote":
        from pam_gym.hardware.remote import RemoteBackend

        return RemoteBackend(host=host, port=5555 if port is None else port)
    from pam_gym.hardware.nidaq import NidaqBackend

    return NidaqBackend.from_config(config)


def run_calibrate(backend: str, out: Path, port: int | None = None, config: Path | None = None,
                  host: str = "127.0.0.1", seed: int = 0) -> int:
    """Calibrate, print the table, write ``out``; exit status 0, or 1 when the bench fails."""
    from pam_gym.hardware.backend import DaqError
    from pam_gym.hardware.calibration import calibrate

    try:
        daq = make_backend(backend, port, config, host, seed)
    except DaqError as exc:
        print(f"pam-gym calibrate: {exc}", file=sys.stderr)
        return 1
    try:
        print(f"pam-gym calibrate: measuring through {type(daq).__name__} (the mass moves over the whole "
              "stroke; about a minute on a bench)", flush=True)
        calibration = calibrate(daq)
    except DaqError as exc:
        print(f"pam-gym calibrate: {exc}", file=sys.stderr)
        return 1
    finally:
        daq.close()
    print(calibration.table())
    calibration.save(out)
    print(f"pam-gym calibrate: wrote {out}")
    return 0
