"""The emulated bench in its own process, reached over a TCP socket on the loopback interface.

:class:`EmulatorServer` serves one :class:`~pam_gym.hardware.emulated.EmulatedBench`
(on the real clock) to any number of connections; :class:`RemoteBackend` is the
:class:`~pam_gym.hardware.backend.DaqBackend` that talks to it, so the hardware
environment runs the whole path (process boundary, socket, timing) as it would
on a card. ``pam-gym emulator`` runs a server from the command line.

Only loopback addresses are served (127.0.0.0/8, ::1, "localhost"): the
emulator is a test fixture, never a network service.

Protocol (version 4): each message is a 4-byte big-endian length followed by
that many bytes of UTF-8 JSON. A request is ``{"op": NAME, ...arguments}``; the
reply is ``{"ok": true, "result": ...}`` or ``{"ok": false, "error": CLASS,
"message": TEXT}`` with CLASS one of ``DaqError``, ``DaqNotFoundError``,
``DaqTimeoutError``, ``DaqDisconnectedError``, ``DaqWatchdogError``, ``DaqUnsupportedError``,
``ValueError``, ``TypeError``
(the client raises the same class). Floats travel as JSON numbers written by
``repr``, so they arrive bit for bit. ``command``, a tick's output, has no reply: the
client goes on to wait for its next deadline while the server applies it, and an error
it raised is the reply to the connection's next request, in place of that request's result.

=====================  ==========================  ========================================
op                     arguments                   result
=====================  ==========================  ========================================
``hello``              ``protocol``, ``pid``       ``{"protocol", "pid", "safe_voltage", "faults", "truth", "params"}``
``read``                                           ``[t, position, excitation, pressure]``
``write``              ``volts``                   null
``command``            ``volts``                   no reply; ``write`` and ``kick`` in one message (a tick's output)
``safe_state``                                     null
``set_safe_voltage``   ``volts``                   null
``kick``                                           null
``watchdog_expired``                               true or false
``clear_expiration``                               null
``trip``                                           null
``inject``             ``name``, ``options``       null
``clear``              ``name`` (or null: all)     null
``active_faults``                                  ``{name: options}``
``command_history``    ``start`` (index)           ``[[t, volts], ...]`` from ``start`` on
``true_state``                                     ``{"x", "v", "p", "t"}``
``close``                                          null; the server goes safe, then hangs up
=====================  ==========================  ========================================

Safety on the server side: a connection that has written a valve command is the
bench's controller; when it closes, or drops without a word (its process killed),
the server commands the safe voltage itself, which ``command_history`` records.
The bench's own watchdog (``EmulatedBench(watchdog_timeout=...)``, NI-DAQmx's rules: kicked
only by ``kick`` or ``command``, locked on expiry until cleared) covers a controller that stays
connected but stops commanding; ``pam-gym emulator`` runs it by default at
:data:`EMULATOR_WATCHDOG`. A background tick keeps the plant current between requests.

Timing: both ends *busy-poll* for the next message for a short while
(``busy_poll``: 20 ms on the server after each reply, 2 ms on the client after
each request) before they block in the kernel. On the 2-core VMs measured here
a process that blocks in ``recv`` is woken 0.1-0.3 ms later in the median and
1-4 ms later a few hundred times a minute, and those wake-ups, not the
emulator's work, were what made a 5 ms loop miss deadlines. Polling costs CPU:
the server keeps one core busy while a controller talks to it, and goes back
to blocking 20 ms after the last request. Neither end polls when both are in
one process (``hello`` exchanges process ids), where a polling thread would
hold the interpreter lock the other end needs. ``pam-gym emulator --realtime-priority``
serves at ``SCHED_FIFO`` and does not poll (``pam_gym.hardware.realtime``): a real-time
thread that spins is throttled by the kernel.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
import select
import socket
import socketserver
import struct
import threading
import time

from pam_gym.hardware.backend import (DaqBackend, DaqDisconnectedError, DaqError, DaqNotFoundError, DaqSample,
                                      DaqTimeoutError, DaqUnsupportedError, DaqWatchdogError, MonotonicClock,
                                      VirtualClock)
from pam_gym.hardware.emulated import BenchTruth, EmulatedBench
from pam_gym.physics.params import PAMParams

__all__ = ["EmulatorServer", "RemoteBackend", "PROTOCOL_VERSION", "EMULATOR_WATCHDOG", "check_loopback",
           "poll_readable", "start_emulator", "serve_until_stopped"]

PROTOCOL_VERSION = 4
_HEADER = struct.Struct(">I")
_MAX_MESSAGE = 64 * 1024 * 1024  # [bytes]; a command history of a long run fits many times over
_TICK = 0.05  # [s] between background advances of the plant
#: [s] the served bench's watchdog unless switched off: a client that stops commanding (stopped
#: in a debugger, hung) has its valve vented this soon, before the muscle fills (a 1.5 s fill took
#: it from 64 to 206 kPa), yet longer than the stalls of a loaded test machine.
EMULATOR_WATCHDOG = 0.5
SERVER_BUSY_POLL = 0.02  # [s] the server polls for a connection's next request before blocking
CLIENT_BUSY_POLL = 0.002  # [s] the client polls for a reply before blocking
_ADVANCING = frozenset({"read", "write", "command", "kick", "true_state", "watchdog_expired", "clear_expiration",
                        "trip"})  # ops that bring the plant to now
_ERRORS: dict[str, type[Exception]] = {cls.__name__: cls for cls in (
    DaqError, DaqNotFoundError, DaqTimeoutError, DaqDisconnectedError, DaqWatchdogError, DaqUnsupportedError,
    ValueError, TypeError)}


def _check_busy_poll(seconds: float) -> float:
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0.0 <= seconds <= 1.0:
        raise ValueError(f"busy_poll = {seconds!r} s is outside the allowed range [0, 1] s")
    return float(seconds)


def check_loopback(host: str) -> str:
    """``host`` as a numeric loopback address, or ``ValueError``: the emulator serves this machine only."""
    if host == "localhost":
        return "127.0.0.1"
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    if address is None or not address.is_loopback:
        raise ValueError(f"host = {host!r} is not a loopback address; the emulator listens and connects only on "
                         "127.0.0.1 (or another 127.x.y.z, ::1, 'localhost'): other addresses are not allowed")
    return str(address)


def _send(sock: socket.socket, message: dict) -> None:
    payload = json.dumps(message, allow_nan=True).encode("utf-8")
    sock.sendall(_HEADER.pack(len(payload)) + payload)


def poll_readable(sock: socket.socket, seconds: float) -> None:
    """Busy-wait up to ``seconds`` for ``sock`` to have data (a zero-timeout select, which lets go
    of the interpreter lock at every call); the caller's ``recv`` then finds it without sleeping."""
    end = time.monotonic() + seconds
    while not select.select((sock,), (), (), 0.0)[0] and time.monotonic() < end:
        pass


def _receive_exactly(sock: socket.socket, size: int) -> bytes | None:
    chunks, left = [], size
    while left:
        chunk = sock.recv(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _receive(sock: socket.socket, busy_poll: float = 0.0) -> dict | None:
    """The next message, or None when the peer closed the connection; polls ``busy_poll`` s first."""
    if busy_poll > 0.0:
        poll_readable(sock, busy_poll)
    header = _receive_exactly(sock, _HEADER.size)
    if header is None:
        return None
    (size,) = _HEADER.unpack(header)
    if size > _MAX_MESSAGE:
        raise DaqError(f"emulator protocol: a message of {size} bytes exceeds the {_MAX_MESSAGE} byte limit")
    payload = _receive_exactly(sock, size)
    if payload is None:
        return None
    return json.loads(payload.decode("utf-8"))


class _Handler(socketserver.BaseRequestHandler):
    """One connection: requests in, replies out; the safe state when a controller leaves."""

    server: "_TCPServer"

    def handle(self) -> None:
        sock: socket.socket = self.request
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        owner: EmulatorServer = self.server.owner
        controlling = False
        busy_poll = 0.0  # until hello says the client is another process
        deferred = None  # the error reply of a command (which has no reply of its own)
        try:
            while True:
                try:
                    request = _receive(sock, busy_poll)
                except (OSError, ValueError, DaqError):
                    break
                if request is None:
                    break
                op = request.get("op") if isinstance(request, dict) else None
                controlling = controlling or op in ("write", "command")
                if op == "hello":
                    busy_poll = 0.0 if request.get("pid") == os.getpid() else owner.busy_poll
                try:
                    reply = {"ok": True, "result": owner.dispatch(op, request)}
                except tuple(_ERRORS.values()) as exc:
                    reply = {"ok": False, "error": type(exc).__name__, "message": str(exc)}
                except (KeyError, AttributeError) as exc:  # a malformed request
                    reply = {"ok": False, "error": "ValueError", "message": f"malformed request {request!r}: {exc!r}"}
                if op == "command":
                    deferred = deferred or (None if reply["ok"] else reply)
                    continue
                if deferred is not None:
                    reply, deferred = deferred, None
                try:
                    _send(sock, reply)
                except OSError:
                    break
                if op == "close":
                    controlling = False  # dispatch already went safe
                    break
        finally:
            if controlling:
                owner.go_safe()


class _TCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address, owner: "EmulatorServer", family: int) -> None:
        self.address_family = family
        self.owner = owner
        super().__init__(address, _Handler)


class EmulatorServer:
    """Serve ``bench`` (on the real clock) on ``host``:``port`` (0: a free port, see :attr:`port`).

    ``start()`` serves from a background thread, ``serve_forever()`` from the caller's;
    ``stop()`` stops serving and closes the bench (safe voltage); usable as a context manager.
    ``busy_poll`` [s]: how long a connection polls for its next request before it blocks
    (module docstring; 0: never).
    """

    def __init__(self, bench: EmulatedBench, host: str = "127.0.0.1", port: int = 0,
                 busy_poll: float = SERVER_BUSY_POLL) -> None:
        if not isinstance(bench, EmulatedBench):
            raise TypeError(f"bench = {bench!r} must be a pam_gym.hardware.EmulatedBench")
        if isinstance(bench.clock, VirtualClock):
            raise ValueError("the served bench must run on the real clock (EmulatedBench(clock='real')): a remote "
                             "client cannot advance a VirtualClock")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port = {port!r} is outside the allowed range [0, 65535] (0: any free port)")
        address = check_loopback(host)
        family = socket.AF_INET6 if ":" in address else socket.AF_INET
        self.busy_poll = _check_busy_poll(busy_poll)
        self.bench = bench
        self.lock = threading.Lock()  # one request at a time reaches the bench
        self._server = _TCPServer((address, port), self, family)
        self.host = address
        self.port: int = self._server.server_address[1]
        self._stopped = threading.Event()
        self._last_advance = -math.inf
        self._serving: threading.Thread | None = None
        # the plant's first advance loads its compiled code (seconds with numba's cache cold, as
        # in a fresh clone): before serving, not under the lock while a client's hello waits
        bench.true_state()
        self._ticker = threading.Thread(target=self._tick, name="emulator-tick", daemon=True)
        self._ticker.start()

    def dispatch(self, op, request: dict):
        """Run one request on the bench (under the lock); the result as JSON-ready data."""
        bench = self.bench
        with self.lock:
            if op in _ADVANCING:
                self._last_advance = time.monotonic()
            if op == "hello":
                if request.get("protocol") != PROTOCOL_VERSION:
                    raise ValueError(f"emulator protocol version {request.get('protocol')!r} requested; this "
                                     f"server speaks version {PROTOCOL_VERSION}")
                return {"protocol": PROTOCOL_VERSION, "pid": os.getpid(), "safe_voltage": bench.safe_voltage,
                        "faults": list(bench.active_faults), "truth": dataclasses.asdict(bench.truth),
                        "params": bench.params.to_dict()}
            if op == "read":
                sample = bench.read()
                return [sample.t, sample.position, sample.excitation, sample.pressure]
            if op == "write":
                bench.write_valve(request["volts"])
            elif op == "command":
                bench.write_valve(request["volts"])
                bench.kick_watchdog()
            elif op == "safe_state" or op == "close":
                bench.safe_state()
            elif op == "set_safe_voltage":
                bench.safe_voltage = request["volts"]
            elif op == "kick":
                bench.kick_watchdog()
            elif op == "watchdog_expired":
                return bench.watchdog_expired
            elif op == "clear_expiration":
                bench.clear_expiration()
            elif op == "trip":
                bench.trip()
            elif op == "inject":
                bench.inject(request["name"], **request.get("options", {}))
            elif op == "clear":
                bench.clear(request.get("name"))
            elif op == "active_faults":
                return bench.active_faults
            elif op == "command_history":
                return [list(entry) for entry in bench.command_history[int(request.get("start", 0)):]]
            elif op == "true_state":
                return bench.true_state()
            else:
                raise ValueError(f"unknown emulator request {op!r}")
            return None

    def go_safe(self) -> None:
        """The server's own safe command (a controller left); quiet when the device is unreachable."""
        with self.lock:
            try:
                self.bench.safe_state()
            except DaqError:
                pass  # disconnected or closed: the device went safe on its own

    def start(self) -> "EmulatorServer":
        """Serve from a daemon thread; returns self."""
        self._serving = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                         name="emulator-server", daemon=True)
        self._serving.start()
        return self

    def serve_forever(self) -> None:
        """Serve from this thread until :meth:`stop` (from another thread) or an exception (Ctrl-C:
        signals interrupt the wait at once; :meth:`stop` takes up to half a second)."""
        self._server.serve_forever(poll_interval=0.5)

    def stop(self) -> None:
        """Stop serving, go safe and close the bench; idempotent."""
        if self._stopped.is_set():
            return
        self._stopped.set()
        if self._serving is not None:
            self._server.shutdown()
            self._serving.join()
        self._server.server_close()
        with self.lock:
            self.bench.close()

    def _tick(self) -> None:
        while not self._stopped.wait(_TICK):
            # only when no request advanced the plant in a while: while a controller talks, its
            # requests keep the plant current, and this thread would have to take the interpreter
            # lock from the one serving it (up to the 5 ms switch interval: 6 ms replies measured)
            if time.monotonic() - self._last_advance >= _TICK:
                with self.lock:
                    self.bench.true_state()

    def __enter__(self) -> "EmulatorServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class RemoteBackend(DaqBackend):
    """A DAQ backend that talks to an :class:`EmulatorServer` (``pam-gym emulator``).

    Args:
        host: a loopback address.
        port: the server's port.
        timeout: [s] a request not answered in this time raises ``DaqTimeoutError`` and drops
            the connection (the server then goes safe, as for a killed client).
        busy_poll: [s] how long to poll for a reply before blocking (module docstring; 0: never).

    Raises:
        DaqNotFoundError: nothing listens at host:port.

    The emulator-side calls of :class:`EmulatedBench` (``inject``, ``clear``,
    ``active_faults``, ``command_history``, ``true_state``) are forwarded, and its
    ``truth`` and ``params`` copied at connection, so tests run the same fault suite
    and calibration checks over the socket. The clock is a :class:`MonotonicClock`, the
    same system clock the server stamps its samples with.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 5555, timeout: float = 1.0,
                 busy_poll: float = CLIENT_BUSY_POLL) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port = {port!r} is outside the allowed range [1, 65535]")
        if not (isinstance(timeout, (int, float)) and 0.0 < timeout <= 60.0):
            raise ValueError(f"timeout = {timeout!r} s is outside the allowed range (0, 60] s")
        self.host, self.port, self.timeout = check_loopback(host), port, float(timeout)
        busy_poll = _check_busy_poll(busy_poll)
        self.busy_poll = 0.0  # until hello says the server is another process
        try:
            sock = socket.create_connection((self.host, port), timeout=self.timeout)
        except OSError as exc:
            raise DaqNotFoundError(f"no emulator listens at {self.host}:{port} ({exc}); start one with "
                                   f"`pam-gym emulator --port {port}`") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock: socket.socket | None = sock
        self._closed = False
        self._history: list[tuple[float, float]] = []
        hello = self._request("hello", protocol=PROTOCOL_VERSION, pid=os.getpid())
        self.busy_poll = 0.0 if hello.get("pid") == os.getpid() else busy_poll
        self.truth = BenchTruth(**hello["truth"])
        self.params = PAMParams.from_dict(hello["params"])
        super().__init__(hello["safe_voltage"], MonotonicClock())

    # the server's device-side safe commands use the same voltage as ours
    @DaqBackend.safe_voltage.setter
    def safe_voltage(self, volts: float) -> None:
        DaqBackend.safe_voltage.fset(self, volts)
        self._request("set_safe_voltage", volts=self.safe_voltage)

    def read(self) -> DaqSample:
        t, position, excitation, pressure = self._request("read")
        return DaqSample(t=t, position=position, excitation=excitation, pressure=pressure)

    def write_valve(self, volts: float) -> None:
        self._request("write", volts=self.check_output(volts))

    def command(self, volts: float) -> None:
        """Write the valve and kick the watchdog in one message, without waiting for a reply (the
        server's error, if any, is raised by the next request: module docstring)."""
        self._request("command", volts=self.check_output(volts), one_way=True)

    def safe_state(self) -> None:
        self._request("safe_state")

    def kick_watchdog(self) -> None:
        self._request("kick")

    @property
    def watchdog_expired(self) -> bool:
        return self._request("watchdog_expired")

    def clear_expiration(self) -> None:
        self._request("clear_expiration")

    def trip(self) -> None:
        """The server bench's ``trip`` (serialised with this backend's other calls by the caller)."""
        self._request("trip")

    def close(self) -> None:
        """Ask the server to go safe and hang up; idempotent, quiet when the connection is already gone."""
        if self._closed:
            return
        self._closed = True
        if self._sock is None:
            return
        try:
            self._request("close")
        except DaqError:
            pass  # gone already: the server went safe when the connection dropped
        finally:
            self._drop()

    # --------------------------------------------------------- forwarded emulator calls
    def inject(self, name: str, **options) -> None:
        """``EmulatedBench.inject`` on the server."""
        self._request("inject", name=name, options=options)

    def clear(self, name: str | None = None) -> None:
        """``EmulatedBench.clear`` on the server."""
        self._request("clear", name=name)

    @property
    def active_faults(self) -> dict[str, dict[str, object]]:
        """``EmulatedBench.active_faults`` of the server."""
        return self._request("active_faults")

    @property
    def command_history(self) -> list[tuple[float, float]]:
        """The server bench's command history, (t [s], volts [V]) each (a fresh copy at every access).

        The server's history only grows, so each access fetches just the entries not seen yet."""
        self._history.extend(tuple(entry) for entry in self._request("command_history", start=len(self._history)))
        return list(self._history)

    def true_state(self) -> dict[str, float]:
        """``EmulatedBench.true_state`` on the server."""
        return self._request("true_state")

    # ------------------------------------------------------------------ internals
    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _request(self, op: str, one_way: bool = False, **arguments):
        """Send ``op`` and return its result; ``one_way``: send only (``command``, no reply)."""
        if self._sock is None:
            raise DaqDisconnectedError(f"emulator at {self.host}:{self.port}: the connection is closed")
        try:
            _send(self._sock, {"op": op, **arguments})
            if one_way:
                return None
            reply = _receive(self._sock, self.busy_poll)
        except TimeoutError:
            self._drop()  # a late reply would desynchronise the stream
            raise DaqTimeoutError(f"emulator at {self.host}:{self.port}: no reply to {op!r} within "
                                  f"{self.timeout:g} s; the connection is dropped") from None
        except OSError as exc:
            self._drop()
            raise DaqDisconnectedError(f"emulator at {self.host}:{self.port}: the connection failed during "
                                       f"{op!r} ({exc})") from None
        if reply is None:
            self._drop()
            raise DaqDisconnectedError(f"emulator at {self.host}:{self.port} closed the connection during {op!r}")
        if not reply.get("ok"):
            raise _ERRORS.get(reply.get("error"), DaqError)(reply.get("message", "emulator error"))
        return reply.get("result")

    def __repr__(self) -> str:
        return (f"RemoteBackend(host={self.host!r}, port={self.port!r}, timeout={self.timeout!r}, "
                f"busy_poll={self.busy_poll!r})")


def start_emulator(params: PAMParams | None = None, *, host: str = "127.0.0.1", port: int = 0, seed: int | None = 0,
                   watchdog: float | None = EMULATOR_WATCHDOG, busy_poll: float | None = None,
                   realtime_priority: int | None = None) -> EmulatorServer:
    """An :class:`EmulatorServer` of an :class:`EmulatedBench` on the real clock (the bench preset,
    or ``params``), listening on ``host``:``port`` (``pam-gym emulator``).

    ``busy_poll`` [s]: how long a connection polls for its next request before blocking (None:
    :data:`SERVER_BUSY_POLL`, or 0 with ``realtime_priority``; 0: never). ``realtime_priority``:
    the process's threads at ``SCHED_FIFO`` of that priority, set before the bench and the server
    start their threads (which inherit it), as a card's driver would serve; it never polls then,
    since a real-time thread that spins is throttled by the kernel. ``watchdog`` [s]: the
    device watchdog (default :data:`EMULATOR_WATCHDOG`; None: off). A bad option is a ValueError;
    a taken port an OSError."""
    from pam_gym.hardware.realtime import RealtimeThreads

    if realtime_priority is not None:
        if busy_poll:
            raise ValueError(f"busy_poll = {busy_poll!r} s with realtime_priority = {realtime_priority!r}: a "
                             "real-time thread that polls holds a core until the kernel throttles it (50 ms "
                             "stalls a second); use 0 or the default scheduling")
        busy_poll = 0.0
        RealtimeThreads(realtime_priority).raise_process()
    bench = EmulatedBench(PAMParams.bench() if params is None else params, clock="real", seed=seed,
                          watchdog_timeout=watchdog)
    return EmulatorServer(bench, host=host, port=port, busy_poll=SERVER_BUSY_POLL if busy_poll is None else busy_poll)


def serve_until_stopped(server: EmulatorServer) -> None:
    """Serve ``server`` from this thread until Ctrl-C or SIGTERM, then stop it (the valve at the
    safe voltage). The process is made a quiet server first: what its imports made is frozen out
    of the garbage collector (a full collection, tens of ms, would land inside some client's
    tick) and the interpreter switches threads after 0.5 ms instead of 5 ms, so that the tick and
    the accept loop get the lock from a busy-polling connection in time."""
    import gc
    import signal
    import sys

    def terminate(signum, frame):  # SIGTERM ends serving the way Ctrl-C does: through the finally below
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(5e-4)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        signal.signal(signal.SIGTERM, previous)
