"""A bounded pool of worker threads for the CPU-bound work.

Meshing, solver preparation, routes, matrices and plans run here so the event loop
keeps answering (``/healthz`` stays fast).  At most ``workers + queue_size``
computations are admitted; beyond that a request is refused at once with
503 ``Timeout`` and ``Retry-After``.  A computation that does not finish within its
time bound answers 503 ``Timeout``; a queued one is cancelled, a running one is told
to stop through its :class:`planner.cancel.CancelToken` (the exact-search kernels read
its flag; it is set at the bound, or when the client goes away) and frees its thread
within a fraction of a second.

Some libraries hold the GIL for a whole call (OR-Tools' routing solve does, for its
full time limit); :meth:`WorkerPool.in_process` runs such a call in a separate
process, started on first use and kept, so the event loop is never starved.  Each
such call has a process of its own for its duration, so when its cancel token is set
(a deleted job, the time bound) that process and the helpers it started are killed at
once and a fresh one takes its place; no other call is disturbed.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

from planner import cancel
from planner.cancel import CancelToken
from planner.errors import SolveTimeout
from planner.parallel import exit_with_parent
from service.compute.kernels import KernelGate
from service.core.errors import Timeout

__all__ = ["WorkerPool", "descendants"]

P = ParamSpec("P")
T = TypeVar("T")

_CANCEL_POLL_S = 0.05  # how often a call in a process looks at its cancel token


@dataclass(frozen=True)
class _Slot:
    """One solver process (a single-process pool) and its pid."""

    executor: ProcessPoolExecutor
    pid: int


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
    plan_helpers : int
        Helper processes a plan's search may use (``plan_workers - 1``): each solver
        process starts them, with the fleet solver loaded, as it starts.
    """

    def __init__(self, workers: int, queue_size: int, *, retry_after_s: int = 2,
                 on_reject: Callable[[], None] | None = None,
                 on_timeout: Callable[[], None] | None = None,
                 kernels: KernelGate | None = None, plan_helpers: int = 0) -> None:
        self.kernels = kernels or KernelGate(ready=True)
        self.plan_helpers = max(int(plan_helpers), 0)
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self._executor = self._new_executor()
        self._lock = threading.Lock()
        self._admitted = 0
        self._on_reject = on_reject
        self._on_timeout = on_timeout
        self._idle: list[_Slot] = []  # solver processes waiting for a call
        self._busy: set[_Slot] = set()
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
        # the computation runs inside a cancel scope: its kernels stop at the time bound
        # (or when the caller gives up) instead of running on unseen
        token = CancelToken(time.monotonic() + timeout_s)
        try:
            future: Future[T] = self._executor.submit(_in_scope, token, fn, *args, **kwargs)
        except BaseException:
            token.close()
            self._release(None)
            raise
        future.add_done_callback(self._release)
        future.add_done_callback(lambda _: token.close())
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
        except (TimeoutError, asyncio.CancelledError):
            token.cancel()
            future.cancel()
            if not isinstance(sys.exc_info()[1], TimeoutError):
                raise
            raise self._past_bound(timeout_s) from None
        except SolveTimeout:
            # the computation saw its own token expire (the same bound) a moment before
            # the wait did: the same answer
            if token.deadline is not None and time.monotonic() >= token.deadline:
                raise self._past_bound(timeout_s) from None
            raise

    def _past_bound(self, timeout_s: float) -> Timeout:
        """The answer of a computation that did not finish within its bound."""
        if self._on_timeout is not None:
            self._on_timeout()
        return Timeout(f"the request did not finish within {timeout_s:g} s",
                       {"reason": "time_bound", "timeout_s": timeout_s},
                       headers={"Retry-After": str(self.retry_after_s)})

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
        """Have a solver process ready for the next call; returns the seconds it took to
        start one (0 when one was waiting)."""
        began = time.monotonic()
        with self._process_lock:
            if self._idle:
                return 0.0
        slot = _new_slot(self.plan_helpers)
        with self._process_lock:
            self._idle.append(slot)
        return time.monotonic() - began

    def in_process(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> T:
        """Run ``fn`` (picklable, with picklable arguments) in a solver process and wait.

        Called from a worker thread; the thread waits without holding the GIL.  When
        the computation's :func:`planner.cancel.current` token is set meanwhile, the
        process (and any helper it started) is killed and the token's error raised
        (:class:`planner.errors.Cancelled` or ``SolveTimeout``).
        """
        token = cancel.current()
        token.check()
        slot = self._take_slot()
        try:
            future = slot.executor.submit(fn, *args, **kwargs)
            while True:
                try:
                    result = future.result(timeout=_CANCEL_POLL_S)
                    break
                except FutureTimeout:
                    if token.cancelled:
                        _kill_tree(slot.pid)
                        self._drop(slot)
                        token.check()
        except BrokenProcessPool:
            self._drop(slot)
            token.check()  # killed because the computation was cancelled
            raise Timeout("the solver process stopped unexpectedly; retry",
                          {"reason": "solver_process"},
                          headers={"Retry-After": str(self.retry_after_s)}) from None
        except BaseException:
            self._give_back(slot)
            raise
        self._give_back(slot)
        return result

    def _take_slot(self) -> _Slot:
        with self._process_lock:
            slot = self._idle.pop() if self._idle else None
        if slot is None:
            slot = _new_slot(self.plan_helpers)
        with self._process_lock:
            self._busy.add(slot)
        return slot

    def _give_back(self, slot: _Slot) -> None:
        with self._process_lock:
            if slot in self._busy:
                self._busy.discard(slot)
                self._idle.append(slot)

    def _drop(self, slot: _Slot) -> None:
        with self._process_lock:
            self._busy.discard(slot)
        slot.executor.shutdown(wait=False, cancel_futures=True)

    def shutdown(self) -> None:
        """Stop accepting work; running computations finish in the background."""
        self._executor.shutdown(wait=False, cancel_futures=True)
        with self._process_lock:
            slots, self._idle = self._idle, []
        for slot in slots:
            slot.executor.shutdown(wait=False, cancel_futures=True)


def _in_scope(token: CancelToken, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> T:
    """Run ``fn`` with ``token`` as the :func:`planner.cancel.current` token."""
    with cancel.scope(token):
        return fn(*args, **kwargs)


def _new_slot(helpers: int) -> _Slot:
    """Start a solver process, with the fleet solver loaded (and ``helpers`` helpers)."""
    executor = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=exit_with_parent, initargs=(os.getpid(),))
    return _Slot(executor, executor.submit(_import_fleet, helpers).result())


def _import_fleet(helpers: int) -> int:
    """Load the fleet solver in a fresh process (its first plan then starts at once), and
    start its ``helpers`` helper processes with it loaded too, in the background (the
    helper search of the first plan would otherwise spend its time importing)."""
    import planner.fleet  # noqa: F401
    from planner import parallel

    if helpers > 0:
        parallel.preload("planner.fleet", helpers)
    return os.getpid()


def _kill_tree(pid: int) -> None:
    """SIGKILL process ``pid`` and its descendants (on Linux, found in ``/proc``)."""
    victims = [pid, *descendants(pid)]
    for victim in victims:
        try:
            os.kill(victim, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def descendants(pid: int) -> list[int]:
    """The process ids below ``pid`` (children, grandchildren, ...), read from ``/proc``:
    the tree a cancelled computation's worker takes down with it."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses
        fields = text[text.rfind(")") + 2:].split()
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found: list[int] = []
    todo = [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found
