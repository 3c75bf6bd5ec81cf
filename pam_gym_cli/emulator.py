"""``pam-gym emulator``: the emulated bench as its own process, served on 127.0.0.1.

The hardware environment (``backend="remote"``) or a
:class:`pam_gym.hardware.remote.RemoteBackend` connects to it. It prints the port it
listens on (useful with ``--port 0``: any free port), serves until Ctrl-C or
SIGTERM, and then commands the safe voltage before it exits.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

USAGE_ERROR = 2  # the exit status of a bad option, as argparse's


def run(port: int = 5555, seed: int | None = 0, params_file: Path | None = None,
        watchdog: float | None = None, host: str = "127.0.0.1") -> int:
    """Serve an ``EmulatedBench`` (the bench preset, or the plant of ``params_file``) until interrupted."""
    from pam_gym.hardware.emulated import EmulatedBench
    from pam_gym.hardware.remote import EmulatorServer
    from pam_gym.physics.params import PAMParams

    try:
        params = PAMParams.bench() if params_file is None else PAMParams.load(params_file)
        bench = EmulatedBench(params, clock="real", seed=seed, watchdog_timeout=watchdog)
        server = EmulatorServer(bench, host=host, port=port)
    except (ValueError, OSError) as exc:  # a bad file or option, or the port is taken
        print(f"pam-gym emulator: {exc}", file=sys.stderr)
        return USAGE_ERROR

    def terminate(signum, frame):  # SIGTERM ends the process the way Ctrl-C does: through the finally below
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    print(f"pam-gym emulator: listening on {server.host}:{server.port} (safe voltage {bench.safe_voltage:g} V, "
          f"watchdog {'off' if watchdog is None else f'{watchdog:g} s'}); Ctrl-C to stop", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        signal.signal(signal.SIGTERM, previous)
    print(f"pam-gym emulator: stopped; {len(bench.command_history)} valve commands received, the valve is at the "
          f"safe voltage {bench.safe_voltage:g} V", file=sys.stderr, flush=True)
    return 0
