"""Pacing a control loop on absolute deadlines, with a stated policy for overruns.

:class:`Pacer` keeps a grid of deadlines ``t0 + k dt`` on the backend's clock
and never sleeps a relative ``dt`` (which drifts by the loop's own run time:
6-30 % measured on these machines). Each tick sleeps until its deadline and
then reports:

* ``period``: time since the previous tick [s] (from the sample timestamps the
  caller passes in, so it is the period the controller really saw);
* ``lateness``: how long after its deadline the tick's sample was in hand [s];
* ``slack``: how long before its deadline the tick began to wait [s]: what the
  previous tick's work (read, checks, policy, command) left of its period.

A *missed deadline* is the real-time sense of the word: a tick's work did not
end before the next deadline (negative slack), or whole deadlines passed with
no tick at all (skipped). A *late* tick only started its period behind its
deadline by more than the tolerance (jitter); both are counted.

The clock: the backend's, ``time.perf_counter`` on the real clock (:class:`~pam_gym.hardware.backend.MonotonicClock`;
``time.monotonic`` ticks in 15.6 ms steps on Windows before CPython 3.13); a ``dt`` below its
resolution is refused. A card that paces the loop itself (``backend.hardware_paced``: a
hardware-timed single-point read blocks until its sample clock) needs no sleep:
``Pacer(..., hardware_paced=True)`` keeps the grid and the accounting and leaves the waiting
to the read.

The grid starts at the first command of an episode (the first ``wait`` after
``start``), not at the reset: the time a policy takes over its first call
(imports, JIT caches) is not an overrun.

Overrun policy (as robot_interfaces' maximum number of repeated actions):

* a tick is *late* when its lateness exceeds ``tolerance`` (default 20 % of dt):
  it is counted (``overruns``); :meth:`Pacer.warn_overruns` warns once at the
  episode's end if any tick was (a warning inside a tick would read source files
  and write to stderr between the sample and the command: 0.2-0.7 ms measured);
* a tick that misses whole periods skips the missed deadlines (the grid is
  kept: the next deadline is the first grid instant still ahead), and each
  skipped deadline counts as an overrun too;
* more than ``max_consecutive_late`` late ticks in a row, or one tick later than
  ``max_lateness`` (default 4 dt), is the fault ``latency_spike``: the
  environment ends the episode safely, since the controller no longer runs at
  the rate it was designed for.

The garbage collector: a full collection walks every object of the process
(numpy, scipy, numba, torch: 55-70 ms measured here) and came in the middle of
a 5 ms tick about every 4 s. :func:`freeze_heap` collects once before an
episode on the real clock and freezes what is alive (``gc.freeze``), so the
collections during the episode walk only the objects made since;
:func:`thaw_heap` hands them back to the collector when the episode ends.

Real-time scheduling: at the default policy a thread that wakes for its deadline waits
whenever both of a 2-core machine's cores are busy (another process, a kernel worker, a
busy-polling emulator) for up to a time slice: in probe runs here the kernel's CPU pressure
(``/proc/pressure/cpu``) rose by 7-28 ms around 14 of 15 missed deadlines at the default
policy. :class:`RealtimeThreads` raises chosen threads to Linux's ``SCHED_FIFO`` (the policy
robot back-ends run their control loops at; ros2_control's default priority is 50), which
preempts every ordinary thread at once, and puts each back afterwards. A thread at that policy
must not spin for long: the kernel throttles real-time threads that hold a core for more than
95 % of each second (a 50 ms stall every second, measured with a busy-polling emulator).
"""

from __future__ import annotations

import gc
import math
import os
import resource
import sys
import threading
import warnings
from dataclasses import dataclass

from pam_gym.hardware.backend import Clock

__all__ = ["Pacer", "Tick", "LatencyWarning", "RealtimeThreads", "freeze_heap", "thaw_heap"]

_frozen = 0  # episodes holding the heap frozen (gc.freeze is process-wide)
_frozen_lock = threading.Lock()


def freeze_heap() -> None:
    """Collect now, then keep today's objects out of later collections until :func:`thaw_heap`
    (module docstring); nested calls from several environments are counted."""
    global _frozen
    with _frozen_lock:
        if _frozen == 0:
            gc.collect()
            gc.freeze()
        _frozen += 1


def thaw_heap() -> None:
    """Undo one :func:`freeze_heap`; the last one returns the frozen objects to the collector."""
    global _frozen
    with _frozen_lock:
        if _frozen == 0:
            return
        _frozen -= 1
        if _frozen == 0:
            gc.unfreeze()


class RealtimeThreads:
    """Threads raised to ``SCHED_FIFO`` at ``priority`` (Linux) until :meth:`restore` (module docstring).

    The policy is tried on the calling thread at construction and put back at once, so a process
    without the right to it is told so before anything runs: ``ValueError`` for a priority outside
    Linux's range, ``OSError`` where the platform has no ``SCHED_FIFO``, ``PermissionError`` with
    what to change where the process may not use it.
    """

    def __init__(self, priority: int) -> None:
        fifo = getattr(os, "SCHED_FIFO", None)
        if fifo is None or not hasattr(os, "sched_setscheduler"):
            raise OSError(f"realtime_priority = {priority!r}: {sys.platform} has no SCHED_FIFO for Python "
                          "threads (Linux only); use None")
        low, high = os.sched_get_priority_min(fifo), os.sched_get_priority_max(fifo)
        if isinstance(priority, bool) or not isinstance(priority, int) or not low <= priority <= high:
            raise ValueError(f"realtime_priority = {priority!r} is outside the allowed range [{low}, {high}] "
                             "(integers; None: the default scheduling)")
        self.priority, self.max_priority = priority, high
        self._saved: dict[int, tuple[int, os.sched_param]] = {}  # native thread id -> its own policy
        self.raise_thread(threading.get_native_id())
        self.restore()

    def raise_thread(self, native_id: int, priority: int | None = None) -> None:
        """Put the thread ``native_id`` at ``SCHED_FIFO`` ``priority`` (default: this object's)."""
        priority = self.priority if priority is None else min(priority, self.max_priority)
        if native_id not in self._saved:
            self._saved[native_id] = (os.sched_getscheduler(native_id), os.sched_getparam(native_id))
        try:
            os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
        except PermissionError as exc:
            del self._saved[native_id]
            soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
            raise PermissionError(
                f"realtime_priority = {priority}: this process may not use SCHED_FIFO (its RLIMIT_RTPRIO is "
                f"{soft}); run it as root, give the interpreter CAP_SYS_NICE (sudo setcap cap_sys_nice+ep "
                f"{os.path.realpath(sys.executable)}) or raise the user's limit (/etc/security/limits.conf: "
                f"USER - rtprio {priority}), or use realtime_priority=None") from exc

    def raise_process(self) -> None:
        """Every thread this process has now (numpy's and numba's pools too); threads it makes
        later inherit the policy of the thread that makes them."""
        for native_id in sorted(int(name) for name in os.listdir("/proc/self/task")):
            self.raise_thread(native_id)

    def restore(self) -> None:
        """Every raised thread back at the policy it had before (threads that ended are skipped)."""
        for native_id, (policy, param) in self._saved.items():
            try:
                os.sched_setscheduler(native_id, policy, param)
            except ProcessLookupError:
                pass
        self._saved.clear()


class LatencyWarning(RuntimeWarning):
    """Control ticks came later than the tolerance (issued once, at the episode's end)."""


@dataclass(frozen=True)
class Tick:
    """What one paced tick reports (seconds)."""

    deadline: float  # the grid instant this tick was due
    period: float  # since the previous tick's sample
    lateness: float  # sample in hand minus deadline
    late: bool  # lateness > tolerance
    skipped: int  # whole deadlines missed before the next one
    slack: float  # deadline minus the time the tick began waiting (< 0: the deadline was missed)
    spike: bool  # the overrun policy's limit was passed: fault latency_spike


class Pacer:
    """Absolute-deadline pacing of ticks ``dt`` apart on ``clock`` (see the module docstring).

    Args:
        clock: the backend's clock.
        dt: the control period [s], > 0.
        tolerance: lateness [s] above which a tick is late (default 0.2 dt).
        max_consecutive_late: late ticks in a row allowed before ``latency_spike`` (default 10).
        max_lateness: a single tick later than this [s] is ``latency_spike`` at once (default 4 dt).
        hardware_paced: the tick's read waits for the card's sample clock: ``wait`` does not sleep.
    """

    def __init__(self, clock: Clock, dt: float, tolerance: float | None = None, max_consecutive_late: int = 10,
                 max_lateness: float | None = None, hardware_paced: bool = False) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s must be positive and finite")
        resolution = float(getattr(clock, "resolution", 0.0))
        if dt < resolution:
            raise ValueError(f"dt = {dt!r} s is below the clock's resolution {resolution:g} s "
                             "(time.perf_counter here): the allowed range is dt >= the resolution")
        tolerance = 0.2 * dt if tolerance is None else float(tolerance)
        max_lateness = 4.0 * dt if max_lateness is None else float(max_lateness)
        if not (math.isfinite(tolerance) and 0.0 < tolerance):
            raise ValueError(f"late_tolerance = {tolerance!r} s is outside the allowed range (0, inf) s")
        if not (math.isfinite(max_lateness) and max_lateness >= tolerance):
            raise ValueError(f"max_lateness = {max_lateness!r} s is outside the allowed range "
                             f"[late_tolerance = {tolerance:g}, inf) s")
        if isinstance(max_consecutive_late, bool) or not isinstance(max_consecutive_late, int) \
                or max_consecutive_late < 0:
            raise ValueError(f"max_consecutive_late = {max_consecutive_late!r} must be an integer >= 0")
        self.clock, self.dt = clock, float(dt)
        self.tolerance, self.max_lateness = tolerance, max_lateness
        self.max_consecutive_late = max_consecutive_late
        self.hardware_paced = bool(hardware_paced)
        self.start(clock.now(), clock.now())

    def start(self, t0: float, sample_time: float) -> None:
        """Begin an episode: the grid starts at ``t0`` (the reset's deadline), counts are cleared."""
        self.t0 = float(t0)
        self.index = 0  # grid index of the last tick
        self.last_sample = float(sample_time)
        self.overruns = 0
        self.missed = 0  # deadlines missed: negative slack or skipped
        self.consecutive_late = 0
        self.first_late: tuple[int, float] | None = None  # (grid index, lateness [s]) of the first late tick
        self.worst_lateness = 0.0
        self.warned = False
        self._anchored = False
        self._slack = 0.0

    def warn_overruns(self) -> None:
        """One ``LatencyWarning`` for the episode if any tick was late or skipped (call it once the
        episode has ended, outside the ticks); later calls in the same episode say nothing."""
        if self.overruns == 0 or self.warned:
            return
        self.warned = True
        first = "" if self.first_late is None else (
            f"; the first late tick at t = {self.first_late[0] * self.dt:.3f} s ({self.first_late[1] * 1e3:.2f} ms "
            f"late), the latest {self.worst_lateness * 1e3:.2f} ms late")
        warnings.warn(f"{self.overruns} overruns in the episode's {self.index} deadlines of {self.dt * 1e3:g} ms "
                      f"(late by over {self.tolerance * 1e3:.2f} ms, or deadlines skipped){first}; "
                      f"{self.missed} missed deadlines. Per step: info['overruns'], info['lateness'], "
                      f"info['missed_deadlines']", LatencyWarning, stacklevel=3)

    @property
    def next_deadline(self) -> float:
        return self.t0 + (self.index + 1) * self.dt

    def wait(self) -> float:
        """Sleep until the next deadline (with ``hardware_paced``, the read that follows waits); returns it."""
        now = self.clock.now()
        if not self._anchored:  # the episode's first command: the grid starts now
            self._anchored = True
            self.t0 = max(self.t0, now)
        deadline = self.next_deadline
        self._slack = deadline - now
        self.missed += int(self._slack < 0.0)
        if not self.hardware_paced:
            self.clock.sleep_until(deadline)
        return deadline

    def complete(self, deadline: float, sample_time: float) -> Tick:
        """Account for the tick due at ``deadline`` whose sample (stamped ``sample_time``) is in hand now."""
        now = self.clock.now()
        lateness = now - deadline
        period = sample_time - self.last_sample
        self.last_sample = float(sample_time)
        self.index += 1
        skipped = max(0, math.floor((now - self.t0) / self.dt + 1e-9) - self.index)
        self.index += skipped  # keep the grid: the next deadline is the first one still ahead
        late = lateness > self.tolerance
        self.overruns += int(late) + skipped
        self.missed += skipped
        self.consecutive_late = self.consecutive_late + 1 if late else 0
        if late:
            if self.first_late is None:
                self.first_late = (self.index - skipped, lateness)
            self.worst_lateness = max(self.worst_lateness, lateness)
        spike = lateness > self.max_lateness or self.consecutive_late > self.max_consecutive_late
        return Tick(deadline=deadline, period=period, lateness=lateness, late=late, skipped=skipped,
                    slack=self._slack, spike=spike)
