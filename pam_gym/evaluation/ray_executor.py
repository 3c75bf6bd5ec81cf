"""The Ray executor: the jobs of a sweep or a swarm as tasks of a Ray cluster (the only module that imports ray).

Ray is an optional extra: ``pip install "pam-gym[ray]"``. On a cluster every
node needs pam-gym installed (the same version as the driver: the jobs are
pickled by reference to its functions) or a ``runtime_env`` that ships it.

    with RayExecutor() as ex:                          # a local Ray instance, all CPUs
        result = run_sweep(factories, variations, scenario, executor=ex)
    with RayExecutor("ray://head:10001") as ex: ...    # a running cluster
"""

from __future__ import annotations

import socket
from typing import Any, Callable, Iterable

from pam_gym.evaluation.executors import Executor, Progress, configure_worker_threads

__all__ = ["RayExecutor", "INSTALL_HINT", "CONNECT_TIMEOUT"]

#: What to do when ray is missing.
INSTALL_HINT = 'the Ray executor needs ray: pip install "pam-gym[ray]" (or pip install "ray>=2.9")'
#: Object store of a local instance [bytes]: the jobs and their results are small (kB to MB);
#: Ray's default (30 % of the memory) takes seconds to set up and can exceed /dev/shm.
LOCAL_OBJECT_STORE = 256 * 2**20
#: How long [s] a cluster's address may take to accept a connection before the executor gives up
#: (Ray's own retries would wait minutes on an address where nothing listens).
CONNECT_TIMEOUT = 10.0


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return ray


def _check_reachable(address: str, timeout: float) -> None:
    """``ConnectionError`` unless something accepts a TCP connection at ``address`` ("host:port" or
    "ray://host:port") within ``timeout`` [s]. "auto" is left to Ray, which answers at once."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r} is not 'auto', 'host:port' or 'ray://host:port'")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = f"no answer within {timeout:g} s" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise ConnectionError(f"no Ray cluster at {address}: {reason}; start one with `ray start --head` or pass "
                              "its address") from None


def _run_job(function: Callable[[Any], Any], item: Any, threads: int) -> Any:
    """A Ray task: one job with ``threads`` numba and torch threads (a worker runs one task at a time)."""
    configure_worker_threads(threads)
    return function(item)


class RayExecutor(Executor):
    """Jobs as Ray tasks, one CPU each.

    Args:
        address: a running cluster (``"auto"``: the one started on this machine with
            ``ray start --head``, ``"ray://host:10001"``, ``"host:6379"``); None starts a new
            local instance (with ``num_cpus`` CPUs, default all), shut down by :meth:`close`. If Ray
            is already initialised in this process, that instance is used (and left running).
        num_cpus: CPUs of a local instance (not allowed with an address).
        threads: numba and torch threads per task.
        init_options: further keywords of ``ray.init`` (e.g. ``runtime_env``).
        connect_timeout: how long [s] ``address`` may take to accept a connection; after it, or when
            no cluster runs there, a ``ConnectionError`` that names the address.
    """

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None, threads: int = 1,
                 init_options: dict[str, Any] | None = None, connect_timeout: float = CONNECT_TIMEOUT) -> None:
        ray = _import_ray()
        if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
            raise ValueError(f"num_cpus = {num_cpus!r} is outside the allowed range [1, inf) (CPUs)")
        if num_cpus is not None and address is not None:
            raise ValueError(f"num_cpus = {num_cpus} sets the size of a local instance; the cluster at "
                             f"{address!r} has its own")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads = {threads!r} is outside the allowed range [1, inf) (threads per task)")
        if not (isinstance(connect_timeout, (int, float)) and 0 < connect_timeout < float("inf")):
            raise ValueError(f"connect_timeout = {connect_timeout!r} s is outside the allowed range (0, inf)")
        self._ray = ray
        self._owned = not ray.is_initialized()
        if self._owned:
            options: dict[str, Any] = dict(init_options or {})
            if address is None:  # a quiet local instance that starts fast
                for key, value in (("num_cpus", num_cpus), ("object_store_memory", LOCAL_OBJECT_STORE),
                                   ("include_dashboard", False), ("log_to_driver", False)):
                    options.setdefault(key, value)
            if address is not None:
                _check_reachable(address, connect_timeout)
            try:  # "local": a new instance even where a cluster runs on this machine (ray.init() would join it)
                ray.init(address="local" if address is None else address, **options)
            except ConnectionError as exc:  # "auto" without a cluster on this machine, or a refused handshake
                raise ConnectionError(f"no Ray cluster at {address}: {exc}") from None
        self.address = address
        self.threads = threads
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._task = ray.remote(num_cpus=1)(_run_job)

    def map(self, function: Callable[[Any], Any], items: Iterable[Any],
            progress: Progress | None = None) -> list[Any]:
        ray = self._ray
        if not ray.is_initialized():
            raise RuntimeError("this RayExecutor is closed (Ray was shut down)")
        refs = [self._task.remote(function, item, self.threads) for item in items]
        pending, done = list(refs), 0
        try:
            while pending:
                finished, pending = ray.wait(pending, num_returns=1)
                done += len(finished)
                if progress is not None:
                    progress(done)
            return ray.get(refs)  # in the items' order
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "address": self.address, "threads": self.threads}
