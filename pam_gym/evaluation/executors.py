"""Executors: where a list of independent jobs runs (this process, local processes, a Ray cluster).

A sweep over plant variations and a swarm's cost are lists of independent
jobs (a picklable module-level function applied to picklable items). An
:class:`Executor` runs them and returns their results **in the order of the
items**, whatever order they finish in, so the caller's result does not depend
on where the jobs ran:

* :class:`InProcessExecutor`: one after the other in this process (no start-up,
  no pickling; the reference the others are tested against);
* :class:`ProcessExecutor`: a pool of local worker processes
  (:mod:`concurrent.futures`);
* :class:`pam_gym.evaluation.ray_executor.RayExecutor`: the tasks of a Ray
  cluster, or of a local Ray instance (the optional extra ``pam-gym[ray]``).

Every executor is a context manager (``with ProcessExecutor(2) as ex: ...``)
and has ``workers`` (how many jobs run at once), ``map(function, items,
progress=None)`` and ``close()``. ``progress`` is called with the number of
finished jobs each time one finishes.

Workers run one job each at a time, so each gets one thread of numba and of
torch (:func:`configure_worker_threads`): a pool of W workers then uses W
cores instead of W times all of them, fighting over the caches.
"""

from __future__ import annotations

import concurrent.futures as futures
import logging
import multiprocessing
import os
import signal
import sys
from abc import ABC, abstractmethod
from typing import Any, Callable, Iterable, Sequence

_log = logging.getLogger(__name__)

__all__ = ["Executor", "InProcessExecutor", "ProcessExecutor", "EXECUTOR_NAMES", "make_executor",
           "configure_worker_threads", "split"]

#: The names :func:`make_executor` (and ``pam-gym sweep --executor``) accepts.
EXECUTOR_NAMES = ("inprocess", "processes", "ray")

Progress = Callable[[int], None]


def configure_worker_threads(threads: int = 1) -> None:
    """Give this (worker) process ``threads`` threads of numba (the plant's parallel kernel) and of torch.

    The worker initializer of :class:`ProcessExecutor` and the task prologue of the
    Ray executor. torch is not imported for this (a second or more per worker, and the
    plant does not need it): if a job imports it later, ``OMP_NUM_THREADS``, read by
    torch at import, gives it ``threads``."""
    import numba

    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    os.environ["OMP_NUM_THREADS"] = str(int(threads))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(int(threads))


def _quiet_on_ctrl_c(signum: int, frame: Any) -> None:
    os._exit(128 + signum)  # no traceback: the parent, which got the same Ctrl-C, reports it in one line


def _start_worker(threads: int) -> None:
    """A pool worker's start: its threads, and Ctrl-C (sent to the whole terminal's process group)
    ending it without a traceback; what its finished jobs returned is the parent's."""
    signal.signal(signal.SIGINT, _quiet_on_ctrl_c)
    configure_worker_threads(threads)


class Executor(ABC):
    """Runs ``function(item)`` for every item and returns the results in the items' order."""

    #: Jobs that run at once.
    workers: int = 1

    @abstractmethod
    def map(self, function: Callable[[Any], Any], items: Iterable[Any],
            progress: Progress | None = None) -> list[Any]:
        """``[function(item) for item in items]``, wherever it runs; ``progress(done)`` after each job."""

    def close(self) -> None:  # noqa: B027 (optional: an executor without workers has nothing to release)
        """Release the workers (the executor cannot be used afterwards)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description (stored with sweep results)."""
        return {"executor": type(self).__name__, "workers": self.workers}


class InProcessExecutor(Executor):
    """One job after the other in this process."""

    def map(self, function: Callable[[Any], Any], items: Iterable[Any],
            progress: Progress | None = None) -> list[Any]:
        results = []
        for item in items:
            results.append(function(item))
            if progress is not None:
                progress(len(results))
        return results


class ProcessExecutor(Executor):
    """A pool of local worker processes.

    Args:
        workers: processes (default: the CPUs this process may use).
        start_method: how workers start. The default, ``"spawn"``, starts each from a
            fresh interpreter: the same on every OS (the only method on Windows, the
            default on macOS), and safe after the caller has started thread pools
            (numba's, torch's, OpenMP's): ``"fork"`` copies a process whose other
            threads may hold locks, which can deadlock the child. The price is one
            import of pam_gym (and of what the jobs need) per worker, once per pool.
            ``"forkserver"`` (POSIX) is as safe; ``"fork"`` starts fastest.
        threads: numba and torch threads per worker (:func:`configure_worker_threads`).
    """

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn", threads: int = 1) -> None:
        available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        workers = available if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers = {workers!r} is outside the allowed range [1, inf) (processes)")
        methods = multiprocessing.get_all_start_methods()
        if start_method not in methods:
            raise ValueError(f"start_method = {start_method!r}; allowed on this system: {methods}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads = {threads!r} is outside the allowed range [1, inf) (threads per worker)")
        self.workers = workers
        self.start_method = start_method
        self.threads = threads
        self._pool = futures.ProcessPoolExecutor(max_workers=workers,
                                                 mp_context=multiprocessing.get_context(start_method),
                                                 initializer=_start_worker, initargs=(threads,))
        _log.debug("%d worker processes (%s start, %d thread(s) each)", workers, start_method, threads)

    def map(self, function: Callable[[Any], Any], items: Iterable[Any],
            progress: Progress | None = None) -> list[Any]:
        jobs = [self._pool.submit(function, item) for item in items]
        try:
            for done, _ in enumerate(futures.as_completed(jobs), start=1):
                if progress is not None:
                    progress(done)
            return [job.result() for job in jobs]
        except BaseException as exc:  # a failed job or Ctrl-C: drop the jobs not yet started
            for job in jobs:
                job.cancel()
            if isinstance(exc, KeyboardInterrupt):  # do not wait for the running jobs either
                self._pool.shutdown(wait=False, cancel_futures=True)
            raise

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "start_method": self.start_method, "threads": self.threads}


def make_executor(name: str, *, workers: int | None = None, address: str | None = None) -> Executor:
    """The executor called ``name`` (one of :data:`EXECUTOR_NAMES`).

    ``workers``: processes of ``"processes"`` (default: the CPUs); ``address``: the Ray
    cluster of ``"ray"`` (default: a local instance with ``workers`` CPUs)."""
    if name not in EXECUTOR_NAMES:
        raise ValueError(f"executor {name!r} is not one of {list(EXECUTOR_NAMES)}")
    if address is not None and name != "ray":
        raise ValueError(f"an address ({address!r}) only applies to the 'ray' executor, not {name!r}")
    if name == "inprocess":
        return InProcessExecutor()
    if name == "processes":
        return ProcessExecutor(workers)
    from pam_gym.evaluation.ray_executor import RayExecutor

    return RayExecutor(address, num_cpus=workers)


def split(items: Sequence[Any], size: int) -> list[Sequence[Any]]:
    """``items`` in consecutive slices of at most ``size`` (the last may be shorter)."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ValueError(f"batch size = {size!r} is outside the allowed range [1, inf)")
    return [items[start:start + size] for start in range(0, len(items), size)]
