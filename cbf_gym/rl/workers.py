"""Objects hosted in worker processes or in this one, behind one call interface, so a vector env steps
some of its envs in this process while worker processes step the others.

A vector env calls ``call_async`` on every host, then ``result`` on every host in order. An
:class:`InProcess` host does its work in ``result``; a :class:`Worker` starts its work on ``call_async``.
So with the in-process hosts first, this process steps its envs while the workers step theirs: on two
cores, two envs take one env step and one round trip per vector step, where SB3's ``SubprocVecEnv``
(every env in a worker) adds the pipe wake-ups and leaves this process's core idle during the step
(``docs/benchmarks.md``, "Vector envs").
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

__all__ = ["InProcess", "Worker", "hosts", "SPIN_S"]

#: How long a process polls its pipe before it blocks on it (s), where every process has a core of its own.
#: A blocked process takes 0.4-0.5 ms to wake on this VM (``docs/benchmarks.md``, "Vector envs"); one
#: that polls sees the message at once. A vector step's gaps (the policy's forward pass, the other
#: env's step) are shorter than this, so only long pauses (a PPO update) end in a blocking wait.
SPIN_S = 0.005


def _wait(conn, spin: float) -> None:
    """Polls ``conn`` for up to ``spin`` s (then the caller's ``recv`` blocks)."""
    if spin > 0.0:
        deadline = time.perf_counter() + spin
        while not conn.poll() and time.perf_counter() < deadline:
            pass


class InProcess:
    """Hosts ``factory()`` in this process; a call runs when its result is asked for."""

    def __init__(self, factory: Callable[[], Any]) -> None:
        self.obj = factory()
        self._call: tuple[str, tuple] | None = None

    @classmethod
    def holding(cls, obj: Any) -> InProcess:
        """A host of ``obj`` as it is."""
        return cls(lambda: obj)

    def call_async(self, method: str, *args: Any) -> None:
        self._call = (method, args)

    def result(self) -> Any:
        method, args = self._call
        self._call = None
        return getattr(self.obj, method)(*args)

    def call(self, method: str, *args: Any) -> Any:
        return getattr(self.obj, method)(*args)

    def close(self) -> None:
        self.obj.close()


def _serve(conn, factory: CloudpickleWrapper, spin: float = 0.0) -> None:
    """A worker's loop: build the object, then answer ``(method, args)`` with ``(ok, value)``."""
    try:
        obj = factory.var()
    except Exception:  # noqa: BLE001 - reported to the caller, who raises it
        conn.send((False, traceback.format_exc()))
        return
    conn.send((True, None))
    while True:
        try:
            _wait(conn, spin)
            method, args = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            value = getattr(obj, method)(*args)
        except Exception:  # noqa: BLE001
            conn.send((False, traceback.format_exc()))
            continue
        conn.send((True, value))
        if method == "close":
            break
    conn.close()


class Worker:
    """Hosts ``factory()`` in a worker process (``spawn``: no state forked from a torch process).

    A call the object raises on comes back as a ``RuntimeError`` carrying the worker's traceback; a
    worker that died raises one naming its exit code. ``spin``: how long both ends poll before they
    block (s; :data:`SPIN_S` where every process has a core).
    """

    def __init__(self, factory: Callable[[], Any], spin: float = 0.0) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.spin = float(spin)
        self.process = ctx.Process(target=_serve, args=(child, CloudpickleWrapper(factory), self.spin), daemon=True)
        self.process.start()
        child.close()
        self._started = False

    def start(self) -> None:
        """Waits until the object is built (workers build theirs in parallel)."""
        if not self._started:
            self._started = True
            self._receive("building the env")

    def call_async(self, method: str, *args: Any) -> None:
        self.start()
        self.conn.send((method, args))

    def result(self) -> Any:
        return self._receive("a call")

    def call(self, method: str, *args: Any) -> Any:
        self.call_async(method, *args)
        return self.result()

    def _receive(self, what: str) -> Any:
        try:
            _wait(self.conn, self.spin)
            ok, value = self.conn.recv()
        except EOFError:
            self.process.join(1.0)
            raise RuntimeError(f"worker process {self.process.pid} died during {what} "
                               f"(exit code {self.process.exitcode})") from None
        if not ok:
            last = value.strip().splitlines()[-1]
            raise RuntimeError(f"worker process {self.process.pid} raised during {what}: {last}\n{value}")
        return value

    def close(self) -> None:
        if self.process.is_alive():
            try:
                self.call("close")
            except (RuntimeError, OSError):
                pass
        self.conn.close()
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.terminate()


def hosts(factories: list[Callable[[], Any]], in_process: int, spin: float | None = None) -> list[InProcess | Worker]:
    """Hosts of ``factories``: the first ``in_process`` here, the others in one worker process each.

    The workers are started first, so they build their objects while this process builds its own.
    ``spin`` (s) defaults to :data:`SPIN_S` when this process and the workers fit the machine's cores, else 0
    (a polling process would take a core from one that works).
    """
    if not 0 <= in_process <= len(factories):
        raise ValueError(f"in_process must be in [0, {len(factories)}] (the number of envs), got {in_process}")
    n_workers = len(factories) - in_process
    if spin is None:
        spin = SPIN_S if n_workers + 1 <= (os.cpu_count() or 1) else 0.0
    workers = [Worker(f, spin) for f in factories[in_process:]]
    try:
        local = [InProcess(f) for f in factories[:in_process]]
        for w in workers:
            w.start()
    except BaseException:
        for w in workers:
            w.close()
        raise
    return [*local, *workers]
