"""The path kernels' readiness: compile them in the background, let computations wait.

numba compiles the exact search kernels on their first call (``cache=True`` keeps
them on disk afterwards).  On the first start after an install that takes one to two
minutes on two cores, and numba holds the GIL for long stretches while it compiles,
so compiling in a thread of the server would starve the event loop.
:class:`KernelGate` therefore compiles in a child process (``python -m
planner.warmup``), which fills numba's on-disk cache, and then loads the kernels from
that cache in a background thread of the server (a matter of seconds).  Until then
``/readyz`` answers 503 ``NotReady`` and a route, matrix or plan waits for the gate
within its time bound (:meth:`service.compute.workers.WorkerPool.compute`).
"""

from __future__ import annotations

import asyncio
import logging
import os
import subprocess
import sys
import threading
import time
import weakref

__all__ = ["KernelGate", "load_kernels"]

log = logging.getLogger("surfplan.kernels")

# How long preparing the kernels usually takes, for the start-up log line.
USUAL = ("usually 1-2 minutes on the first start after an install (numba compiles them "
         "into its on-disk cache), a few seconds on later starts")

_loaded_in_process = False
_loaded_lock = threading.Lock()
_gates: weakref.WeakSet[KernelGate] = weakref.WeakSet()  # opened when this process loads them


class KernelGate:
    """Prepares the numba path kernels once and tells who waits when they are ready.

    Parameters
    ----------
    ready : bool, optional
        ``True``: start ready; ``False``: not ready until :meth:`mark_ready`, whatever
        this process has loaded; default: ready as soon as this process has loaded the
        kernels (:func:`load_kernels`, from this gate or any other).

    Notes
    -----
    An app's lifespan calls :meth:`start`; without one (an app driven by a bare ASGI
    server or test client), the first computation or ``/readyz`` call starts it.
    """

    def __init__(self, ready: bool | None = None) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Future[None]]] = []
        self._thread: threading.Thread | None = None
        self.started_at = time.monotonic()
        self.seconds: float | None = None
        self.problem: str | None = None
        self._follows_process = ready is None
        if ready or (ready is None and _loaded_in_process):
            self.mark_ready()
        elif self._follows_process:
            _gates.add(self)

    @property
    def ready(self) -> bool:
        """Whether the kernels are loaded in this process."""
        return self._event.is_set()

    def status(self) -> str:
        """A sentence for ``/readyz`` while the kernels are not ready (starts the gate)."""
        self.start()
        waited = time.monotonic() - self.started_at
        return (f"the path kernels are being prepared (for {waited:.0f} s so far; {USUAL})")

    def start(self) -> None:
        """Prepare the kernels in the background (once; returns at once)."""
        if not self._follows_process:
            return
        if _loaded_in_process:
            self.mark_ready()
        with self._lock:
            if self.ready or self._thread is not None:
                return
            self.started_at = time.monotonic()
            self._thread = threading.Thread(target=self._prepare, name="surfplan-kernels",
                                            daemon=True)
        log.info("preparing the path kernels; routes, matrices and plans wait for them "
                 "and /readyz answers 503 until they are ready", extra={"usually": USUAL})
        self._thread.start()

    def mark_ready(self) -> None:
        """Open the gate and wake every waiter."""
        with self._lock:
            self._event.set()
            waiters, self._waiters = self._waiters, []
        for loop, future in waiters:
            loop.call_soon_threadsafe(_settle, future)

    def wait_blocking(self, timeout_s: float | None = None) -> bool:
        """Block this thread (never the event loop's) until the kernels are ready, at
        most ``timeout_s``; ``True`` when they are."""
        self.start()
        return self._event.wait(timeout_s)

    async def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the kernels; ``True`` when they are ready."""
        if self._event.is_set():
            return True
        self.start()
        loop = asyncio.get_running_loop()
        future: asyncio.Future[None] = loop.create_future()
        with self._lock:
            if self._event.is_set():
                return True
            self._waiters.append((loop, future))
        try:
            await asyncio.wait_for(future, max(timeout_s, 0.0))
        except TimeoutError:
            with self._lock:
                if (loop, future) in self._waiters:
                    self._waiters.remove((loop, future))
            return self._event.is_set()
        return True

    def _prepare(self) -> None:
        began = time.monotonic()
        try:
            from planner.warmup import kernels_cached

            if not kernels_cached():
                log.info("compiling the path kernels in a child process (first start after an "
                         "install or an upgrade); this usually takes 1-2 minutes on two cores",
                         extra={"usually_s": [60, 120]})
                failed = _compile_in_child()
                if failed is not None:
                    log.warning("compiling the path kernels in a child process failed; "
                                "compiling them in the server (slow answers meanwhile)",
                                extra={"reason": failed})
            else:
                log.info("loading the path kernels from numba's cache (a few seconds)")
            load_kernels()
        except Exception as exc:  # they compile on first use then
            self.problem = f"{type(exc).__name__}: {exc}"
            log.exception("preparing the path kernels failed; they compile on first use")
        self.seconds = time.monotonic() - began
        log.info("path kernels ready", extra={"seconds": round(self.seconds, 2)})
        self.mark_ready()


def load_kernels() -> float:
    """Run :func:`planner.warmup.warmup` in this process once (loads numba's cache)."""
    global _loaded_in_process
    with _loaded_lock:
        if _loaded_in_process:
            return 0.0
        from planner.warmup import warmup

        seconds = warmup()
        _loaded_in_process = True
    for gate in list(_gates):
        gate.mark_ready()
    return seconds


def _compile_in_child() -> str | None:
    """Fill numba's on-disk cache from a child process; ``None`` on success, else why not."""
    try:
        done = subprocess.run([sys.executable, "-m", "planner.warmup",
                               "--parent", str(os.getpid())], env=dict(os.environ),
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, timeout=900, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{type(exc).__name__}: {exc}"
    if done.returncode != 0:
        tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
        return f"exit status {done.returncode}: {tail[0]}"
    return None


def _settle(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
