"""Real-time pacing of the hardware environment over loopback: missed deadlines and period error.

    python benchmarks/hardware_timing.py             # 60 s at 5 ms against a `pam-gym emulator` process
    python benchmarks/hardware_timing.py --default-scheduling     # not at SCHED_FIFO, both ends polling
    python benchmarks/hardware_timing.py --quick     # 3 s (the test suite's smoke run)
    python benchmarks/hardware_timing.py --peer      # the same loop without the env: the machine's floor

A ``pam-gym emulator`` subprocess serves the emulated bench on 127.0.0.1 (real
clock, device watchdog at 4 periods); ``PAMPositionHardware-v0`` with
``backend="remote"`` runs the PID on the sine against it, paced on absolute
deadlines of the monotonic clock. The calibration is measured on the
emulator's in-process twin (the same truth and plant, virtual clock), which
the emulator reports when the backend connects.

The overrun policy and the watchdog are relaxed for the measurement (no
``latency_spike`` or ``watchdog`` fault), so the whole run is measured; the report
says whether the default overrun policy (10 late ticks in a row, or one tick 4
periods late) would have ended it.
Target of issue 9, on an idle machine: no missed deadline, and the 99th
percentile of the period error under 1 ms. On a shared machine expect misses.
Both processes run at Linux's ``SCHED_FIFO`` (:class:`pam_gym.hardware.realtime.RealtimeThreads`),
the emulator without polling, as a bench run should: at priority 50 by default where this process
may use it (root, ``CAP_SYS_NICE`` or an ``rtprio`` limit; otherwise it says why and runs at the
default scheduling), or ``--realtime-priority N``. ``--default-scheduling`` runs both at the
default scheduling, both ends polling.

A missed deadline (``info["missed_deadlines"]``) is a tick whose work (read,
checks, policy, command) ended after the next deadline, or a deadline skipped;
a late tick (``overruns``) had its sample in hand more than 0.2 dt after its
deadline, which is jitter the overrun policy counts. Both are reported, and the
slack: what each tick's work left of its period.

``--peer`` measures the machine instead of the environment: two processes exchange two messages a
tick over loopback at the same period, with the environment's own sleep (``MonotonicClock``: to
1.5 ms before the deadline, then spin) and, unless ``--no-poll``, the remote backend's own busy
polling (2 ms on the client, 20 ms on the server), but none of the environment's or the emulator's
work (a tick takes about 0.1 ms). Its missed deadlines (a tick's work past the next deadline) are
the stalls any Python loop sees here; compare them with the environment's, run alternately.

Both loops also read, once a tick after its work, where a stalled tick's time can have gone
outside the loop: the CPU time the hypervisor gave to other guests instead of this virtual
machine (``steal`` in Linux's ``/proc/stat``, summed over the CPUs, in steps of 10 ms), and the
time some task of this machine was runnable but had no CPU (``/proc/pressure/cpu``, in us). For
each missed deadline the report says whether steal came within 0.1 s of it (a stall of the host,
which no program in the guest can prevent) and whether over 1 ms of CPU wait came within 15 ms
(a wait for a core of this machine), each beside the share of all ticks with one that near. A miss
with neither was a stall inside the loop's own two processes, or steal that did not yet reach
the next 10 ms step of ``/proc/stat``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import pam_gym  # noqa: F401  (registers the environments)
from controllers import PID
from pam_gym.hardware.calibration import calibrate
from pam_gym.hardware.emulated import EmulatedBench
from pam_gym.hardware.backend import MonotonicClock
from pam_gym.hardware.remote import CLIENT_BUSY_POLL, SERVER_BUSY_POLL, RemoteBackend, poll_readable

DT = 5e-3
DEFAULT_PRIORITY = 50  # SCHED_FIFO, as ros2_control's control loop
STEAL_WINDOW = 0.1  # [s] steal this near a missed deadline is counted as its cause (steal comes in 10 ms steps)
WAIT_WINDOW = 0.015  # [s] and CPU wait this near, of at least WAIT_THRESHOLD [s]
WAIT_THRESHOLD = 1e-3


class StallMeter:
    """Where a stalled tick's time went, read once a tick after its work and parsed after the run:
    the hypervisor's steal (``/proc/stat``, all CPUs, 10 ms steps; 5 us a read here) and the
    time some task of this machine was runnable without a CPU (``/proc/pressure/cpu``'s "some"
    total, in us; 1.3 us a read)."""

    def __init__(self) -> None:
        self._fds = {}
        for name, path in (("steal", "/proc/stat"), ("wait", "/proc/pressure/cpu")):
            try:
                self._fds[name] = os.open(path, os.O_RDONLY)
            except OSError:  # not Linux, or a kernel without pressure stall information
                pass
        self.raw: dict[str, list[bytes]] = {name: [] for name in self._fds}

    def read(self) -> None:
        for name, fd in self._fds.items():
            self.raw[name].append(os.pread(fd, 128, 0))

    @staticmethod
    def _near(values: np.ndarray, window: float, threshold: float) -> np.ndarray:
        """Per tick: whether ``values`` (cumulative) rose by more than ``threshold`` within ``window`` [s]."""
        near = int(round(window / DT))
        padded = np.concatenate([np.full(near, values[0]), values, np.full(near, values[-1])])
        return padded[2 * near:] - padded[:-2 * near] > threshold

    def report(self, missed: np.ndarray) -> dict:
        """The run's steal and CPU wait [s], and how many ticks of ``missed`` (indices) had each near."""
        for fd in self._fds.values():
            os.close(fd)
        out: dict = {"steal_s": None, "cpu_wait_s": None}
        if "steal" in self.raw:
            # the first line: "cpu  user nice system idle iowait irq softirq steal ..." in clock ticks
            steal = np.array([int(line.split(None, 9)[8]) for line in self.raw["steal"]]) / os.sysconf("SC_CLK_TCK")
            stolen = self._near(steal, STEAL_WINDOW, 0.0)
            out.update(steal_s=float(steal[-1] - steal[0]), ticks_with_steal_near=float(stolen.mean()),
                       missed_with_steal_near=int(stolen[missed].sum()))
        if "wait" in self.raw:
            # "some avg10=... avg60=... avg300=... total=<us>"
            wait = np.array([int(line.split(b"total=", 1)[1].split(None, 1)[0]) for line in self.raw["wait"]]) * 1e-6
            waited = self._near(wait, WAIT_WINDOW, WAIT_THRESHOLD)
            out.update(cpu_wait_s=float(wait[-1] - wait[0]), ticks_with_cpu_wait_near=float(waited.mean()),
                       missed_with_cpu_wait_near=int(waited[missed].sum()))
            if "steal" in self.raw:
                out["missed_with_neither"] = int((~stolen[missed] & ~waited[missed]).sum())
        return out


def slack_summary(slack: np.ndarray) -> dict:
    """What each tick's work left of its period [s], and the times [s] of the ticks where nothing was left."""
    return {"slack_s": {"min": float(slack.min()), "p1": float(np.percentile(slack, 1)),
                        "median": float(np.median(slack))},
            "missed_at_s": [round(float(i) * DT, 3) for i in np.flatnonzero(slack < 0.0)]}


def slack_line(report: dict) -> str:
    sl = report["slack_s"]
    return f"slack:        min {sl['min'] * 1e6:.0f} us, p1 {sl['p1'] * 1e6:.0f} us, median {sl['median'] * 1e6:.0f} us"


def print_stalls(report: dict) -> None:
    if report["steal_s"] is not None:
        print(f"hypervisor steal: {report['steal_s'] * 1e3:.0f} ms in the run; missed deadlines with steal within "
              f"{STEAL_WINDOW:g} s: {report['missed_with_steal_near']} of {report['missed_deadlines']} "
              f"(ticks with steal that near: {report['ticks_with_steal_near']:.1%})")
    if report["cpu_wait_s"] is not None:
        print(f"CPU wait (a task of this machine runnable without a CPU): {report['cpu_wait_s'] * 1e3:.0f} ms in the "
              f"run; missed deadlines with {WAIT_THRESHOLD * 1e3:g} ms of it within {WAIT_WINDOW * 1e3:g} ms: "
              f"{report['missed_with_cpu_wait_near']} of {report['missed_deadlines']} (ticks with that near: "
              f"{report['ticks_with_cpu_wait_near']:.1%})"
              + (f"; with neither: {report['missed_with_neither']}" if "missed_with_neither" in report else ""))


def permitted_priority(priority: int) -> int | None:
    """``priority`` if this process may run at ``SCHED_FIFO`` of it, else None (and says why)."""
    from pam_gym.hardware.realtime import RealtimeThreads

    try:
        RealtimeThreads(priority)
    except OSError as exc:  # not Linux, or no right to it (PermissionError)
        print(f"not at SCHED_FIFO {priority}: {exc}; measuring at the default scheduling")
        return None
    return priority


def start_emulator(realtime_priority: int | None = None) -> tuple[subprocess.Popen, int]:
    """A ``pam-gym emulator`` on a free port; (process, port)."""
    priority = [] if realtime_priority is None else ["--realtime-priority", str(realtime_priority)]
    proc = subprocess.Popen([sys.executable, "-m", "pam_gym_cli", "emulator", "--port", "0", "--watchdog",
                             str(4 * DT), *priority], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    match = re.search(r"listening on [\d.]+:(\d+)", line)
    if match is None:
        proc.kill()
        raise RuntimeError(f"pam-gym emulator did not start: {line!r} {proc.stderr.read()}")
    return proc, int(match.group(1))


PEER_MESSAGE = 32  # bytes each way, about a sample's or a command's JSON


def _peer_receive(sock: socket.socket, busy_poll: float) -> bytes:
    if busy_poll > 0.0:
        poll_readable(sock, busy_poll)
    return sock.recv(PEER_MESSAGE)


def _peer_server(address, busy_poll: float) -> None:
    """Answer each message with one of the same size until the client closes."""
    server = socket.create_server(("127.0.0.1", 0))
    address.send(server.getsockname()[1])
    conn, _ = server.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    while _peer_receive(conn, busy_poll):
        conn.sendall(b"r" * PEER_MESSAGE)
    conn.close()
    server.close()


def peer_loop(seconds: float, poll: bool = True) -> dict:
    """The hardware env's loop without the env and the emulator (module docstring); its report."""
    client_poll, server_poll = (CLIENT_BUSY_POLL, SERVER_BUSY_POLL) if poll else (0.0, 0.0)
    clock = MonotonicClock()
    here, there = multiprocessing.Pipe()
    server = multiprocessing.Process(target=_peer_server, args=(there, server_poll), daemon=True)
    server.start()
    sock = socket.create_connection(("127.0.0.1", here.recv()))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    ticks = int(round(seconds / DT))
    slack = np.empty(ticks)
    stalls = StallMeter()
    t0 = clock.now() + 0.05
    for k in range(ticks):
        deadline = t0 + k * DT
        clock.sleep_until(deadline)
        sock.sendall(b"s" * PEER_MESSAGE)  # read a sample
        _peer_receive(sock, client_poll)
        sock.sendall(b"c" * PEER_MESSAGE)  # command the valve
        _peer_receive(sock, client_poll)
        slack[k] = deadline + DT - clock.now()
        stalls.read()
    sock.close()
    server.join(timeout=10)
    missed = np.flatnonzero(slack < 0.0)
    return {"peer": True, "poll": poll, "seconds": seconds, "dt": DT, "steps": ticks,
            "missed_deadlines": int(missed.size), **slack_summary(slack), **stalls.report(missed)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="3 s instead of 60 s")
    parser.add_argument("--seconds", type=float, default=None, help="run length [s] (default 60, quick 3)")
    parser.add_argument("--output", type=Path, default=None, help="JSON file for the report")
    parser.add_argument("--peer", action="store_true",
                        help="the same loop without the env and the emulator (module docstring)")
    parser.add_argument("--no-poll", action="store_true", help="with --peer: no busy polling on either end")
    parser.add_argument("--realtime-priority", type=int, default=None,
                        help="run the environment and the emulator at Linux's SCHED_FIFO of this priority "
                             "(1-99; needs root or CAP_SYS_NICE; the emulator does not poll then; default: "
                             f"{DEFAULT_PRIORITY} where this process may use it)")
    parser.add_argument("--default-scheduling", action="store_true",
                        help="run both processes at the default scheduling, both ends polling")
    args = parser.parse_args()
    if args.default_scheduling and args.realtime_priority is not None:
        parser.error("--default-scheduling and --realtime-priority exclude each other")
    if not args.default_scheduling and args.realtime_priority is None and not args.peer:
        args.realtime_priority = permitted_priority(DEFAULT_PRIORITY)
    seconds = args.seconds or (3.0 if args.quick else 60.0)
    if args.peer:
        report = peer_loop(seconds, poll=not args.no_poll)
        print(f"peer loop ({'polling' if report['poll'] else 'no polling'}): {report['steps']} ticks of "
              f"{DT * 1e3:g} ms over loopback without pam_gym's environment or emulator")
        print(f"missed deadlines (a tick's work past the next deadline): {report['missed_deadlines']}"
              + (f" (at t = {report['missed_at_s'][:20]} s)" if report["missed_at_s"] else ""))
        print(slack_line(report))
        print_stalls(report)
        if args.output is not None:
            args.output.write_text(json.dumps(report, indent=2))
        return

    proc, port = start_emulator(args.realtime_priority)
    try:
        backend = RemoteBackend(port=port)
        twin = EmulatedBench(backend.params, backend.truth, seed=1)
        calibration = calibrate(twin, stroke=backend.params.stroke, params=backend.params)
        env = gym.make("PAMPositionHardware-v0", backend=backend, calibration=calibration, dt=DT,
                       episode_seconds=seconds, max_consecutive_late=10**9, max_lateness=1e9,
                       watchdog_periods=10**4, realtime_priority=args.realtime_priority)
        policy = PID(kp=2.0, ki=6.0, kd=0.1).attach(env)
        policy.reset()
        obs, info = env.reset(seed=0)
        periods, lateness, slack, missed_so_far = [], [], [], []
        stalls = StallMeter()
        start = time.perf_counter()
        for _ in range(env.unwrapped.episode_steps):
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            periods.append(info["period"])
            lateness.append(info["lateness"])
            slack.append(info["slack"])
            missed_so_far.append(info["missed_deadlines"])
            stalls.read()
            if terminated or truncated:
                break
        wall = time.perf_counter() - start
        fault, overruns, missed = info["fault"], info["overruns"], info["missed_deadlines"]
        env.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)

    periods, lateness, slack = np.array(periods), np.array(lateness), np.array(slack)
    # the first period runs from the reset's sample and holds the policy's first call: the grid
    # starts at the first command, so it is reported on its own, not as a period error
    error = np.abs(periods[1:] - DT)
    pacer = env.unwrapped.pacer
    late = lateness > pacer.tolerance
    longest = run = 0
    for is_late in late:  # the longest run of consecutive late ticks
        run = run + 1 if is_late else 0
        longest = max(longest, run)
    report = {
        "seconds": seconds, "dt": DT, "realtime_priority": args.realtime_priority, "steps": int(len(periods)),
        "wall_s": wall, "fault": fault,
        "missed_deadlines": int(missed), "late_ticks": int(late.sum()), "overruns": int(overruns),
        "late_tolerance_s": pacer.tolerance,
        "first_period_s": float(periods[0]),
        "period_error_s": {"median": float(np.median(error)), "p99": float(np.percentile(error, 99)),
                           "max": float(error.max())},
        "lateness_s": {"median": float(np.median(lateness)), "p99": float(np.percentile(lateness, 99)),
                       "max": float(lateness.max())},
        **slack_summary(slack),
        "longest_late_run": longest,
        **stalls.report(np.flatnonzero(np.diff(missed_so_far, prepend=0) > 0)),
        "default_policy_would_trip": bool(lateness.max() > 4 * DT or longest > 10),
    }
    scheduling = "default scheduling" if args.realtime_priority is None else f"SCHED_FIFO {args.realtime_priority}"
    print(f"{len(periods)} ticks of {DT * 1e3:g} ms over loopback in {wall:.1f} s at the {scheduling} "
          f"(fault: {fault})")
    print(f"missed deadlines (a tick's work past the next deadline, or skipped): {missed}"
          + (f" (negative slack at t = {report['missed_at_s']} s)" if report["missed_at_s"] else ""))
    print(f"late ticks (sample in hand > {pacer.tolerance * 1e3:g} ms after its deadline): {report['late_ticks']}, "
          f"overruns counted: {overruns}")
    e = report["period_error_s"]
    print(f"period error: median {e['median'] * 1e6:.0f} us, p99 {e['p99'] * 1e6:.0f} us, max {e['max'] * 1e6:.0f} us "
          f"(target p99 < 1000 us; from the second tick on, the first period {periods[0] * 1e3:.2f} ms)")
    lt = report["lateness_s"]
    print(f"lateness:     median {lt['median'] * 1e6:.0f} us, p99 {lt['p99'] * 1e6:.0f} us, "
          f"max {lt['max'] * 1e6:.0f} us")
    print(slack_line(report) + " (what each tick's work left of its period)")
    print_stalls(report)
    verdict = "have ended" if report["default_policy_would_trip"] else "not have ended"
    print(f"the default overrun policy would {verdict} the run")
    if args.output is not None:
        args.output.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
