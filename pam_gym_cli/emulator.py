"""``pam-gym emulator``: the emulated bench as its own process, served on 127.0.0.1.

The hardware environment (``backend="remote"``) or a
:class:`pam_gym.hardware.remote.RemoteBackend` connects to it. It prints the port it
listens on (useful with ``--port 0``: any free port), serves until Ctrl-C or
SIGTERM, and then commands the safe voltage before it exits.
"""

from __future__ import annotations

import gc
import signal
import sys
from pathlib import Path

USAGE_ERROR = 2  # the exit status of a bad option, as argparse's


def run(port: int = 5555, seed: int | None = 0, params_file: Path | None = None,
        watchdog: float | None = None, host: str = "127.0.0.1", busy_poll: float | None = None,
        realtime_priority: int | None = None, no_watchdog: bool = False) -> int:
    """Serve an ``EmulatedBench`` (the bench preset, or the plant of ``params_file``) until interrupted.

    ``watchdog`` [s]: the bench's device watchdog (None: :data:`pam_gym.hardware.remote.EMULATOR_WATCHDOG`);
    ``no_watchdog``: none at all.

    ``busy_poll`` [s]: how long a connection polls for its next request before blocking
    (None: :data:`pam_gym.hardware.remote.SERVER_BUSY_POLL`, or 0 with ``realtime_priority``;
    0: never). ``realtime_priority``: the process's threads at ``SCHED_FIFO`` of that priority
    (:class:`pam_gym.hardware.realtime.RealtimeThreads`), as a card's driver would serve; it
    never polls then, since a real-time thread that spins is throttled by the kernel."""
    from pam_gym.hardware.emulated import EmulatedBench
    from pam_gym.hardware.realtime import RealtimeThreads
    from pam_gym.hardware.remote import EMULATOR_WATCHDOG, SERVER_BUSY_POLL, EmulatorServer
    from pam_gym.physics.params import PAMParams

    try:
        if no_watchdog and watchdog is not None:
            raise ValueError(f"watchdog = {watchdog!r} s with no_watchdog: choose one")
        watchdog = None if no_watchdog else (EMULATOR_WATCHDOG if watchdog is None else watchdog)
        if realtime_priority is not None:
            if busy_poll:
                raise ValueError(f"busy_poll = {busy_poll!r} s with realtime_priority = {realtime_priority!r}: a "
                                 "real-time thread that polls holds a core until the kernel throttles it (50 ms "
                                 "stalls a second); use 0 or the default scheduling")
            busy_poll = 0.0
            # before the bench and the server start their threads, which inherit the policy
            RealtimeThreads(realtime_priority).raise_process()
        params = PAMParams.bench() if params_file is None else PAMParams.load(params_file)
        bench = EmulatedBench(params, clock="real", seed=seed, watchdog_timeout=watchdog)
        server = EmulatorServer(bench, host=host, port=port,
                                busy_poll=SERVER_BUSY_POLL if busy_poll is None else busy_poll)
    except (ValueError, OSError) as exc:  # a bad file or option, or the port is taken
        print(f"pam-gym emulator: {exc}", file=sys.stderr)
        return USAGE_ERROR

    def terminate(signum, frame):  # SIGTERM ends the process the way Ctrl-C does: through the finally below
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    # this process only serves: what its imports made stays alive, and a full collection of it
    # (tens of ms) would land inside some client's tick
    gc.collect()
    gc.freeze()
    # its other threads (the tick, the accept loop) take the interpreter lock from a busy-polling
    # connection only at a forced switch: after 0.5 ms, not the default 5 ms
    sys.setswitchinterval(5e-4)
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
