"""The bench's tick loop: the pacer, the step watchdogs and the real-time threads of an episode.

:class:`TickLoop` owns what keeps time for the environment: the :class:`~pam_gym.hardware.realtime.Pacer`
(absolute deadlines, overrun accounting), the gap check on ``step`` (every clock) and, on the real
clock, the :class:`~pam_gym.hardware.safety.Watchdog` thread that trips the bench while the agent
is stalled, the frozen heap and the ``SCHED_FIFO`` threads. The first action after ``reset`` has
its own timeout (``first_action_timeout``): a policy's first call may be slow (imports, JIT
caches) while the valve sits at the safe voltage; from then on ``watchdog_timeout`` holds.
"""

from __future__ import annotations

import threading
from typing import Callable

from pam_gym.hardware.backend import Clock, MonotonicClock
from pam_gym.hardware.realtime import Pacer, RealtimeThreads, Tick, freeze_heap, thaw_heap
from pam_gym.hardware.safety import Watchdog

__all__ = ["TickLoop"]


class TickLoop:
    """The timing of a bench's episodes on ``clock`` (module docstring); ``trip`` is called from the
    watchdog thread when the agent stalls (real clock only)."""

    def __init__(self, clock: Clock, dt: float, *, watchdog_timeout: float, first_action_timeout: float,
                 late_tolerance: float | None, max_consecutive_late: int, max_lateness: float | None,
                 hardware_paced: bool, realtime_priority: int | None, trip: Callable[[], None]) -> None:
        self.clock, self.dt = clock, dt
        self.watchdog_timeout, self.first_action_timeout = watchdog_timeout, first_action_timeout
        self.pacer = Pacer(clock, dt, late_tolerance, max_consecutive_late, max_lateness,
                           hardware_paced=hardware_paced)
        self.real_clock = isinstance(clock, MonotonicClock)
        realtime = None if realtime_priority is None else RealtimeThreads(realtime_priority)
        self.realtime = realtime if self.real_clock else None
        self.watchdog = Watchdog(watchdog_timeout, trip) if self.real_clock else None
        self._held = False
        self._last_return = clock.now()
        self._first = True

    # ------------------------------------------------------------------ an episode
    def hold(self) -> None:
        """From ``reset`` on the real clock: the heap frozen, the real-time scheduling asked for (the
        watchdog one above the episode's thread, so that a runaway loop cannot starve it)."""
        if not self.real_clock or self._held:
            return
        self._held = True
        freeze_heap()
        if self.realtime is not None:
            self.realtime.raise_thread(threading.get_native_id())
            self.realtime.raise_thread(self.watchdog.native_id, self.realtime.priority + 1)

    def release(self) -> None:
        """The episode's end (or a failed reset): the heap and the scheduling given back."""
        if self._held:
            self._held = False
            thaw_heap()
            if self.realtime is not None:
                self.realtime.restore()

    def start(self, sample_time: float) -> None:
        """The episode begins with its first sample in hand; the first action's timeout runs."""
        self.pacer.start(self.clock.now(), sample_time)
        self._first = True
        self._last_return = self.clock.now()
        if self.watchdog is not None:
            self.watchdog.arm(self.first_action_timeout)

    def stop(self) -> None:
        """No more steps this episode: the watchdog disarmed."""
        if self.watchdog is not None:
            self.watchdog.disarm()

    # ------------------------------------------------------------------ a tick
    @property
    def step_timeout(self) -> float:
        """[s] the longest gap allowed before this step (the first action's own after ``reset``)."""
        return self.first_action_timeout if self._first else self.watchdog_timeout

    def stalled(self) -> str | None:
        """Why this step came too late after the previous one (or the reset), or None."""
        gap = self.clock.now() - self._last_return
        if gap <= self.step_timeout:
            return None
        what = "the first step came" if self._first else "step came"
        return f"{what} {gap * 1e3:.1f} ms after the previous call (limit {self.step_timeout * 1e3:g} ms)"

    def commanded(self) -> None:
        if self.watchdog is not None:
            self.watchdog.kick()

    def wait(self) -> float:
        return self.pacer.wait()

    def complete(self, deadline: float, sample_time: float) -> Tick:
        return self.pacer.complete(deadline, sample_time)

    def returned(self) -> None:
        """The step returns to the agent: the gap to the next one starts."""
        self._first = False
        self._last_return = self.clock.now()

    def close(self) -> None:
        if self.watchdog is not None:
            self.watchdog.stop()
        self.release()
