"""A bounded pool of worker threads for the CPU-bound work.

Meshing, solver preparation, routes, matrices and plans run here so the event loop
keeps answering (``/healthz`` stays fast).  At most ``workers + queue_size``
computations are admitted; beyond that a request is refused at once with
503 ``Timeout`` and ``Retry-After``.  A computation that does not finish within its
time bound answers 503 ``Timeout``; a queued one is cancelled, a running one keeps
its thread until it returns (Python threads cannot be interrupted).

Some libraries hold the GIL for a whole call (OR-Tools' routing solve does, for its
full time limit); :meth:`WorkerPool.in_process` runs such a call in a separate
process, started on first use and kept, so the event loop is never starved.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, ParamSpec, TypeVar

from planner.parallel import exit_with_parent
from service.errors import Timeout
from service.kernels import KernelGate

__all__ = ["WorkerPool"]

P = ParamSpec("P")
T = TypeVar("T")


class WorkerPool:
    """Run blocking callables on a fixed set of threads, with admission control.

    Parameters
    ----------
    workers : int
        Threads.
    queue_size : int
        Computations allowed to wait for a free thread.
    retry_after_s : int
        Value of ``Retry-After`` on a refusal.
    on_reject, on_timeout : callable, optional
        Hooks for metrics.
    kernels : KernelGate, optional
        What :meth:`compute` waits for (default: ready at once).
    """

    def __init__(self, workers: int, queue_size: int, *, retry_after_s: int = 2,
                 on_reject: Callable[[], None] | None = None,
                 on_timeout: Callable[[], None] | None = None,
                 kernels: KernelGate | None = None) -> None:
        self.kernels = kernels or KernelGate(ready=True)
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self._executor = self._new_executor()
        self._lock = threading.Lock()
        self._admitted = 0
        self._on_reject = on_reject
        self._on_timeout = on_timeout
        self._processes: ProcessPoolExecutor | None = None
        self._process_lock = threading.Lock()

    @property
    def in_flight(self) -> int:
        """Computations running or waiting."""
        with self._lock:
            return self._admitted

    async def run(self, timeout_s: float, fn: Callable[P, T], /,
                  *args: P.args, **kwargs: P.kwargs) -> T:
        """Run ``fn(*args, **kwargs)`` on a worker; raise :class:`Timeout` when the pool
        is saturated or the call takes longer than ``timeout_s`` (queueing included)."""
        with self._lock:
            if self._admitted >= self.capacity:
                busy = self._admitted
                admitted = False
            else:
                self._admitted += 1
                admitted = True
        if not admitted:
            if self._on_reject is not None:
                self._on_reject()
            raise Timeout(
                f"the service is busy ({busy} computations in flight); retry later",
                {"reason": "overloaded", "in_flight": busy},
                headers={"Retry-After": str(self.retry_after_s)},
            )
        try:
            future: Future[T] = self._executor.submit(fn, *args, **kwargs)
        except BaseException:
            self._release(None)
            raise
        future.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
        except TimeoutError:
            future.cancel()
            if self._on_timeout is not None:
                self._on_timeout()
            raise Timeout(
                f"the request did not finish within {timeout_s:g} s",
                {"reason": "time_bound", "timeout_s": timeout_s},
                headers={"Retry-After": str(self.retry_after_s)},
            ) from None

    async def compute(self, timeout_s: float, fn: Callable[P, T], /,
                      *args: P.args, **kwargs: P.kwargs) -> T:
        """:meth:`run` for work that needs the path kernels: wait for them first.

        The wait counts within ``timeout_s``; when the kernels are not ready by then
        the answer is :class:`Timeout` with ``Retry-After``.
        """
        began = time.monotonic()
        if not await self.kernels.wait(timeout_s):
            if self._on_timeout is not None:
                self._on_timeout()
            raise Timeout(
                "the path kernels are still being prepared (first start after an install); "
                "retry in a moment",
                {"reason": "not_ready", "timeout_s": timeout_s},
                headers={"Retry-After": str(self.retry_after_s)},
            )
        remaining = timeout_s - (time.monotonic() - began)
        return await self.run(max(remaining, 0.001), fn, *args, **kwargs)

    def _release(self, _future: Future[Any] | None) -> None:
        with self._lock:
            self._admitted -= 1

    def _new_executor(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="surfplan-worker")

    def start(self) -> None:
        """(Re)open the pool: an app's lifespan may run more than once (test clients)."""
        with self._lock:
            if getattr(self._executor, "_shutdown", False):
                self._executor = self._new_executor()

    def warm_processes(self) -> float:
        """Start the process pool if it is not running; returns the seconds it took."""
        began = time.monotonic()
        with self._process_lock:
            if self._processes is None:
                ctx = multiprocessing.get_context("spawn")
                self._processes = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                                      initializer=exit_with_parent,
                                                      initargs=(os.getpid(),))
                self._processes.submit(_import_fleet).result()
        return time.monotonic() - began

    def in_process(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> T:
        """Run ``fn`` (picklable, with picklable arguments) in the process pool and wait.

        Called from a worker thread; the thread waits without holding the GIL.
        """
        self.warm_processes()
        assert self._processes is not None
        try:
            return self._processes.submit(fn, *args, **kwargs).result()
        except BrokenProcessPool:
            with self._process_lock:
                self._processes = None
            raise Timeout("the solver process stopped unexpectedly; retry",
                          {"reason": "solver_process"},
                          headers={"Retry-After": str(self.retry_after_s)}) from None

    def shutdown(self) -> None:
        """Stop accepting work; running computations finish in the background."""
        self._executor.shutdown(wait=False, cancel_futures=True)
        with self._process_lock:
            if self._processes is not None:
                self._processes.shutdown(wait=False, cancel_futures=True)
                self._processes = None


def _import_fleet() -> None:
    """Load the fleet solver in a fresh process (its first plan then starts at once)."""
    import planner.fleet  # noqa: F401
