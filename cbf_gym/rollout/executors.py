"""Where independent jobs run: a process pool on this machine, or Ray (this machine or a cluster).

One small API, used by :func:`evaluate.run_jobs` and the campaigns of ``experiments/``::

    with make_executor("ray", workers=8, address="auto") as executor:
        for result in executor.imap(fn, jobs):              # results in the jobs' order
            ...
        for result in executor.imap(fn, jobs, ordered=False):   # as they finish
            ...

``initializer`` runs once in each worker process (never in this one), e.g.
to silence a C library's prints. ``fn`` must be picklable (a module-level function; Ray pickles one of a
script's ``__main__`` by value) and each job independent. Both executors
return the same results for the same jobs: the work is the same function
on the same arguments, only the process differs.

- ``pool``: ``workers`` spawned processes (``workers <= 1``: in this
  process, no pool). Stops at this machine's cores.
- ``ray``: one Ray task of one CPU per job. ``address=None`` starts a
  private local Ray of ``workers`` CPUs (stopped on close): always a new
  instance (``ray.init(address="local")``), never a cluster that happens to
  run on this machine or to have left its address behind (``RAY_ADDRESS``,
  or ``/tmp/ray/ray_current_cluster`` after ``ray start``), which Ray would
  otherwise join, and then refuse the CPU count. ``"auto"`` or
  ``"HOST:PORT"`` joins a running cluster (``ray start --head``;
  ``docs/scale.md``) as it is, whose nodes must have the project installed. A cluster that does not answer
  within ``connect_timeout`` seconds is a :class:`ConnectionError` naming
  the address, not a hang. At most ``4 x`` the cluster's CPUs jobs are in
  flight, so a campaign of thousands of episodes does not fill the object
  store with results nobody has read yet.
"""

from __future__ import annotations

import os
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from typing import Any

__all__ = ["EXECUTORS", "Executor", "PoolExecutor", "RayExecutor", "make_executor", "check_address"]

EXECUTORS = ("pool", "ray")


class Executor(ABC):
    """Maps a function over independent jobs. A context manager: ``close()`` frees its workers."""

    workers: int

    @abstractmethod
    def imap(self, fn: Callable[[Any], Any], jobs: Iterable[Any], ordered: bool = True) -> Iterator[Any]:
        """``fn(job)`` for every job: in the jobs' order (``ordered``) or as they finish."""

    def close(self) -> None:
        """Free the workers (idempotent)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class PoolExecutor(Executor):
    """``workers`` spawned processes (``concurrent.futures``); in this process when ``workers <= 1``."""

    def __init__(self, workers: int = 1, initializer: Callable[[], None] | None = None) -> None:
        self.workers = max(int(workers), 1)
        self.initializer = initializer
        self._pool = None

    def imap(self, fn: Callable[[Any], Any], jobs: Iterable[Any], ordered: bool = True) -> Iterator[Any]:
        jobs = list(jobs)
        if self.workers <= 1:  # here: the initializer is for worker processes, not this one
            yield from map(fn, jobs)
            return
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                             initializer=self.initializer)
        if ordered:
            yield from self._pool.map(fn, jobs)
        else:
            for future in as_completed([self._pool.submit(fn, job) for job in jobs]):
                yield future.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


def check_address(address: str, timeout: float = 5.0) -> None:
    """Raise :class:`ConnectionError` unless ``HOST:PORT`` (or ``ray://HOST:PORT``) accepts a TCP connection."""
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r}: expected 'auto', 'HOST:PORT' or 'ray://HOST:PORT'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ConnectionError(f"no Ray cluster answers at {address} within {timeout:g} s ({exc}); "
                              f"start one with 'ray start --head' and pass the address it prints") from None


class RayExecutor(Executor):
    """One Ray task (1 CPU) per job, on a private local Ray of ``workers`` CPUs (``address=None``) or on the
    cluster at ``address`` (``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:PORT"``)."""

    def __init__(self, workers: int = 1, address: str | None = None, connect_timeout: float = 5.0,
                 initializer: Callable[[], None] | None = None) -> None:
        try:
            import ray
        except ImportError as exc:
            raise ImportError("the ray executor needs Ray: pip install 'cbf-gym[ray]'") from exc
        self._ray = ray
        self.address = address
        self.initializer = initializer
        self._started = False
        if not ray.is_initialized():
            if address is None:
                # A new instance of its own ("local": not a cluster found through RAY_ADDRESS or the address file
                # of `ray start`); a single-threaded episode per CPU, as the pool's workers; no dashboard.
                ray.init(address="local", num_cpus=max(int(workers), 1), include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            else:
                if address != "auto":
                    check_address(address, connect_timeout)
                try:
                    ray.init(address=address, log_to_driver=False, configure_logging=False)
                except ConnectionError as exc:
                    raise ConnectionError(f"cannot join the Ray cluster at {address!r}: {exc}") from None
            self._started = True
        self.workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)

    def imap(self, fn: Callable[[Any], Any], jobs: Iterable[Any], ordered: bool = True) -> Iterator[Any]:
        ray = self._ray
        task = ray.remote(num_cpus=1, max_retries=0)(_call)
        jobs = list(jobs)
        window = 4 * self.workers
        pending: list = []  # submitted refs, in job order
        submitted = 0
        while submitted < len(jobs) or pending:
            while submitted < len(jobs) and len(pending) < window:
                pending.append(task.remote(fn, jobs[submitted], self.initializer))
                submitted += 1
            if ordered:
                head = pending.pop(0)
                yield ray.get(head)
            else:
                ready, _ = ray.wait(pending, num_returns=1)
                pending.remove(ready[0])
                yield ray.get(ready[0])

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False


_INITIALIZED: set[str] = set()  # the initializers run in this worker process


def _call(fn: Callable[[Any], Any], job: Any, initializer: Callable[[], None] | None) -> Any:
    """A Ray task: the worker's ``initializer`` once per process, then ``fn(job)``."""
    if initializer is not None:
        key = f"{initializer.__module__}.{initializer.__qualname__}"
        if key not in _INITIALIZED:
            initializer()
            _INITIALIZED.add(key)
    return fn(job)


def make_executor(name: str = "pool", workers: int = 1, address: str | None = None,
                 initializer: Callable[[], None] | None = None, connect_timeout: float | None = None) -> Executor:
    """The executor called ``name`` (one of :data:`EXECUTORS`); ``address`` only with ``ray``."""
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; known: {', '.join(EXECUTORS)}")
    if name == "pool":
        if address:
            raise ValueError("--address joins a Ray cluster: use it with --executor ray")
        return PoolExecutor(workers, initializer)
    timeout = connect_timeout if connect_timeout is not None else float(os.environ.get("CBF_RAY_TIMEOUT", 5.0))
    return RayExecutor(workers, address, timeout, initializer)
