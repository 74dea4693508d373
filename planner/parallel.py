"""Helper processes for searches that hold the GIL for their whole run.

OR-Tools' routing solve keeps the GIL until its time limit, so two searches in
two threads take turns on one core.  :func:`submit` runs a call in a pool of
spawned processes instead, started on first use and kept for the next call;
every helper exits once the process that started it is gone, even after a
SIGKILL.  A helper that crashes or is not ready in time costs its result only:
:func:`result` then answers None and the caller keeps what it has.
"""

from __future__ import annotations

import importlib
import multiprocessing
import multiprocessing.util
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = ["exit_with_parent", "preload", "result", "submit", "usable_cpus", "warm"]

_lock = threading.Lock()
_pool: ProcessPoolExecutor | None = None
_size = 0
_finalizer: multiprocessing.util.Finalize | None = None


def _shutdown_at_exit() -> None:
    """Stop the pool's helpers when this process exits.

    A process started by :mod:`multiprocessing` (a solver process) joins its child
    processes before the interpreter's own exit hooks run, and those hooks are what
    would tell the helpers to stop: without this, such a process waits for its
    helpers, and they for it, forever.
    """
    global _pool, _size
    with _lock:
        pool, _pool, _size = _pool, None, 0
    if pool is not None:  # before the pool's own queues are closed (their priority: 10)
        pool.shutdown(wait=True, cancel_futures=True)


def submit(fn: Callable[..., Any], /, *args: Any, helpers: int) -> Future[Any] | None:
    """Run ``fn(*args)`` (picklable) in a pool of at least ``helpers`` processes.

    Returns the future, or None when the pool cannot take work (it is rebuilt on
    the next call).
    """
    global _pool, _size, _finalizer
    with _lock:
        if _finalizer is None:  # runs before multiprocessing joins this process's children
            _finalizer = multiprocessing.util.Finalize(None, _shutdown_at_exit,
                                                       exitpriority=100)
        if _pool is None or _size < helpers:
            if _pool is not None:
                _pool.shutdown(wait=False, cancel_futures=True)
            _pool = ProcessPoolExecutor(max_workers=helpers,
                                        mp_context=multiprocessing.get_context("spawn"),
                                        initializer=exit_with_parent, initargs=(os.getpid(),))
            _size = helpers
        try:
            return _pool.submit(fn, *args)
        except (BrokenProcessPool, RuntimeError):
            _pool, _size = None, 0
            return None


def warm(helpers: int) -> None:
    """Start the pool's ``helpers`` processes now, so the next call does not wait for them."""
    futures = [submit(os.getpid, helpers=helpers) for _ in range(helpers)]
    for future in futures:
        if future is not None:
            result(future, None)


def preload(module: str, helpers: int) -> None:
    """Start the pool's ``helpers`` processes with ``module`` imported, in the background
    (returns at once): a first call then finds its helpers ready to search."""
    for _ in range(helpers):
        submit(importlib.import_module, module, helpers=helpers)


def result(future: Future[Any], timeout_s: float | None) -> Any | None:
    """The value of ``future`` if it arrives within ``timeout_s`` (None: wait), else None."""
    global _pool, _size
    try:
        return future.result(timeout=None if timeout_s is None else max(timeout_s, 0.0))
    except TimeoutError:
        future.cancel()
        return None
    except BrokenProcessPool:
        with _lock:
            _pool, _size = None, 0
        return None
    except Exception:  # the helper's search failed: the caller keeps its own answer
        return None


def exit_with_parent(parent: int) -> None:
    """In a helper process: exit once process ``parent`` is gone (even after a SIGKILL)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, name="surfplan-parent-watch", daemon=True).start()


def usable_cpus() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
