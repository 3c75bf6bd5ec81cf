"""How many threads a batched kernel runs on, chosen call by call from what the machine gives.

A threaded kernel (numba's ``parallel=True``: a fork-join over the members, once per control
period) is only as fast as its slowest thread: when another process holds one of the cores,
the thread that shares it waits for a time slice at every join, and the call takes 20-30 times
its serial time. A :class:`ThreadChooser` times every call of the option it runs (the serial
kernel, or the threaded one on some number of threads), probes the other options now and then
for a few calls, and keeps the fastest. A probe that loses is repeated only after enough
calls of the winner to keep what it costs under :data:`PROBE_BUDGET` of the time spent, and
twice as late again after each further loss; a slowdown of the current option moves the
choice at once to an option with fewer threads (the serial kernel is never the slow one).
Members are independent, so the numbers are the same, bit for bit, whatever runs them.

Choosers are shared by kernel and batch size (:func:`chooser`): what one env learned about
the machine, the next env of that size starts from.
"""

from __future__ import annotations

import contextlib
import math
import time
from typing import Any, Callable, Iterator

import numba

__all__ = ["ThreadChooser", "chooser", "fixed_threads", "thread_options", "PROBE_BUDGET", "WINDOW_CALLS",
           "PROBE_CALLS"]

#: The largest fraction of the time spent that losing probes may cost.
PROBE_BUDGET = 0.01
#: Calls of the current option per measurement (their mean time is its estimate).
WINDOW_CALLS = 8
#: Calls of a probe; the first is not counted (threads waking, a first compilation).
PROBE_CALLS = 4
#: [ns] of calls after which a measurement or a probe ends early (with at least two calls): a
#: kernel of a second a call (a swarm's rollout) is measured in seconds, not in tens of them.
WINDOW_NS = 20_000_000
#: Relative margin a probed option must win by to replace the current one.
MARGIN = 0.05
#: Fewest calls of the current option between two probes of an option.
MIN_PROBE_INTERVAL = 64
#: How much later a probe is repeated after consecutive losses: at most 2**this times.
MAX_BACKOFF_DOUBLINGS = 8


def thread_options(threads: int) -> tuple[int, ...]:
    """The thread counts tried with ``threads`` available: 1 (the serial kernel), the powers of
    two below ``threads``, and ``threads``."""
    counts = {1, max(1, int(threads))}
    k = 2
    while k < threads:
        counts.add(k)
        k *= 2
    return tuple(sorted(counts))


class ThreadChooser:
    """Runs a kernel serially or threaded, on the thread count measured fastest lately.

    Args:
        options: thread counts to choose from, ascending, starting with 1 (the serial kernel);
            the largest runs the threaded kernel on numba's current thread count.
        clock: nanosecond clock (default ``time.perf_counter_ns``).
        fixed: always run this one of ``options``, never probing (a measurement's reference).
    """

    def __init__(self, options: tuple[int, ...], clock: Callable[[], int] = time.perf_counter_ns,
                 fixed: int | None = None) -> None:
        if not options or options[0] != 1 or list(options) != sorted(set(options)):
            raise ValueError(f"options = {options!r} must be ascending distinct thread counts starting with 1")
        if fixed is not None and fixed not in options:
            raise ValueError(f"fixed = {fixed!r} threads is not one of the options {options!r}")
        self.options = tuple(int(k) for k in options)
        self.clock = clock
        self.threads = 1 if fixed is None else int(fixed)  # the serial kernel until a probe says otherwise
        self.estimate: dict[int, float] = {}  # [ns] per call, by thread count
        self._losses = {k: 0 for k in self.options}
        self._due = {k: 0.0 for k in self.options}  # [ns] of work after which k is probed (again)
        self._work = 0.0  # [ns] spent in calls of the chosen option (probes not counted)
        self._window: list[int] = []
        self._probe: int | None = None
        self._probe_times: list[int] = []
        if fixed is not None:
            self._due = {k: math.inf for k in self.options}

    def run(self, serial: Callable[..., Any], parallel: Callable[..., Any], *args: Any) -> None:
        """One call: ``serial(*args)`` or ``parallel(*args)`` on the chosen number of threads."""
        threads = self.threads if self._probe is None else self._probe
        start = self.clock()
        if threads == 1:
            serial(*args)
        elif threads == self.options[-1]:
            parallel(*args)
        else:
            before = numba.get_num_threads()
            numba.set_num_threads(threads)
            try:
                parallel(*args)
            finally:
                numba.set_num_threads(before)
        self._record(self.clock() - start)

    def _record(self, elapsed: int) -> None:
        if self._probe is not None:
            self._probe_times.append(elapsed)
            counted = self._probe_times[1:]
            if len(self._probe_times) == PROBE_CALLS or (counted and sum(counted) >= WINDOW_NS):
                self._judge_probe()
            return
        self._work += elapsed
        self._window.append(elapsed)
        calls = len(self._window)
        if calls < WINDOW_CALLS and (calls < 2 or sum(self._window) < WINDOW_NS):
            return
        now = sum(self._window) / calls
        self._window.clear()
        self.estimate[self.threads] = now
        fewer = [k for k in self.options if k < self.threads and k in self.estimate and self._due[k] < math.inf
                 and self.estimate[k] * (1.0 + MARGIN) < now]
        if fewer:  # the current option slowed down: back to one known to be faster, measured there next
            slow, self.threads = self.threads, min(fewer, key=self.estimate.__getitem__)
            self._lost(slow, now, calls)
            return
        due = [k for k in self.options if k != self.threads and self._due[k] <= self._work]
        if due:
            self._probe = min(due, key=self._due.__getitem__)
            self._probe_times = []

    def _judge_probe(self) -> None:
        k, times = self._probe, self._probe_times[1:]
        calls = len(self._probe_times)
        self._probe = None
        probed = sum(times) / len(times)
        self.estimate[k] = probed
        if probed * (1.0 + MARGIN) < self.estimate[self.threads]:
            previous, self.threads = self.threads, k
            self._losses[k] = 0
            self._losses[previous] = 0
            self._due[previous] = self._work + MIN_PROBE_INTERVAL * probed
            self._window.clear()
        else:
            self._lost(k, probed, calls)

    def _lost(self, k: int, measured: float, calls: int) -> None:
        """Schedule the next probe of ``k``, which took ``measured`` ns a call over ``calls`` calls
        against the current choice's estimate: late enough that its cost stays within the budget."""
        self._losses[k] += 1
        current = self.estimate.get(self.threads, measured)
        cost = calls * max(0.0, measured - current)
        wait = max(MIN_PROBE_INTERVAL * current, cost / PROBE_BUDGET)
        self._due[k] = self._work + wait * 2.0 ** min(self._losses[k] - 1, MAX_BACKOFF_DOUBLINGS)


_CHOOSERS: dict[tuple[str, int], ThreadChooser] = {}
_FIXED: list[ThreadChooser] = []  # set by fixed_threads


def chooser(kernel: str, size: int) -> ThreadChooser:
    """The shared chooser of ``kernel`` (a name) on batches of ``size``, over
    :func:`thread_options` of numba's thread count (inside :func:`fixed_threads`: its fixed one)."""
    if _FIXED:
        return _FIXED[-1]
    key = (kernel, int(size))
    found = _CHOOSERS.get(key)
    if found is None:
        found = _CHOOSERS[key] = ThreadChooser(thread_options(numba.config.NUMBA_NUM_THREADS))
    return found


@contextlib.contextmanager
def fixed_threads(threads: int) -> Iterator[ThreadChooser]:
    """Run every chosen kernel on ``threads`` (1: the serial kernel; numba's thread count: the
    threaded one on all of them) while inside, with no probing: the references a measurement
    compares the chooser with."""
    options = thread_options(numba.config.NUMBA_NUM_THREADS)
    if threads not in options:
        raise ValueError(f"threads = {threads!r} is not one of the allowed counts {list(options)}")
    _FIXED.append(ThreadChooser(options, fixed=threads))
    try:
        yield _FIXED[-1]
    finally:
        _FIXED.pop()
