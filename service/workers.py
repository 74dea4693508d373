"""A bounded pool of worker threads for the CPU-bound work.

Meshing, solver preparation, routes, matrices and plans run here so the event loop
keeps answering (``/healthz`` stays fast).  At most ``workers + queue_size``
computations are admitted; beyond that a request is refused at once with
503 ``Timeout`` and ``Retry-After``.  A computation that does not finish within its
time bound answers 503 ``Timeout``; a queued one is cancelled, a running one keeps
its thread until it returns (Python threads cannot be interrupted).
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, ParamSpec, TypeVar

from service.errors import Timeout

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
    """

    def __init__(self, workers: int, queue_size: int, *, retry_after_s: int = 2,
                 on_reject: Callable[[], None] | None = None,
                 on_timeout: Callable[[], None] | None = None) -> None:
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self._executor = self._new_executor()
        self._lock = threading.Lock()
        self._admitted = 0
        self._on_reject = on_reject
        self._on_timeout = on_timeout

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

    def shutdown(self) -> None:
        """Stop accepting work; running computations finish in the background."""
        self._executor.shutdown(wait=False, cancel_futures=True)
