"""The job runner of one replica: claims jobs from the store and runs them.

Every replica runs one :class:`JobRunner` on its event loop.  Its loop, every
``poll_s``:

- reads the cancel flags of the jobs it runs (``DELETE`` on any replica sets them) and
  stops those jobs at once: a cancel reaches the work within ``poll_s`` plus the
  work's own reaction time (a fraction of a second);
- every ``beat_s``, renews the leases of its running jobs and writes their progress
  back; a job whose lease it lost (it paused longer than a lease, and another replica
  took the job over) is stopped and its end is not written;
- while it has a free slot and is not stopping, claims the oldest claimable job
  (queued, or running under an expired lease) and starts it;
- now and then removes the finished jobs older than the retention time.

A graceful stop (:meth:`JobRunner.stop`): no more claims; the running jobs may finish
until the grace deadline; the rest are stopped and handed back (``queued`` again, the
lease cleared) for another replica, or this one after its restart; each is logged.

Every store call blocks, so it runs on the runner's own small thread pool, never on
the event loop.
"""

from __future__ import annotations

import asyncio
import logging
import os
import secrets
import socket
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from service.jobs.store import JobRecord, JobStore

__all__ = ["JobRunner", "Outcome", "Tracker", "replica_name"]

log = logging.getLogger("surfplan.jobs")

T = TypeVar("T")

_PRUNE_EVERY_S = 30.0
_STORE_THREADS = 4


class Tracker(Protocol):
    """What the runner reads and does to a running job's progress hook."""

    @property
    def value(self) -> float: ...  # share done, in [0, 1], never decreasing

    @property
    def current_phase(self) -> str | None: ...

    def cancel(self) -> None: ...


@dataclass(frozen=True)
class Outcome:
    """How a job's work ended.

    ``status`` ``"done"`` (``result``), ``"failed"`` (``error``, ``error_status``),
    ``"cancelled"``, or ``"deferred"``: it could not start now (the replica is
    saturated) and goes back to the queue without counting an attempt.
    """

    status: str
    result: Any = None
    error: dict[str, Any] | None = None
    error_status: int | None = None


Prepare = Callable[[JobRecord], tuple[Tracker, Callable[[], Awaitable[Outcome]]]]
"""Turn a claimed job into its progress hook and the coroutine function that runs it."""


@dataclass
class _Running:
    record: JobRecord
    tracker: Tracker
    task: asyncio.Task[None] | None = None
    handing_back: bool = False
    lost: bool = False
    cancelled_by: str | None = None
    started: float = field(default_factory=time.monotonic)


def replica_name() -> str:
    """This process's name as a lease owner: host, pid and a random part (a restarted
    process never passes for its predecessor)."""
    return f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(3)}"


class JobRunner:
    """Claims and runs this replica's share of the jobs.

    Parameters
    ----------
    store : JobStore
        The shared job store.
    prepare : Prepare
        Builds a claimed job's progress hook and its work.
    slots : int
        Jobs this replica runs at once.
    lease_s : float
        A lease's length; renewed (and the progress written back) every ``lease_s / 3``,
        at most every second.
    poll_s : float
        How often cancel flags are read and claims tried.
    retention_s : float
        How long finished jobs are kept.
    owner : str, optional
        The lease owner's name (default :func:`replica_name`).
    """

    def __init__(self, store: JobStore, prepare: Prepare, *, slots: int, lease_s: float,
                 poll_s: float = 0.25, retention_s: float = 900.0,
                 owner: str | None = None) -> None:
        self.store = store
        self.owner = owner or replica_name()
        self.slots = max(int(slots), 0)
        self.lease_s = lease_s
        self.beat_s = max(min(lease_s / 3.0, 1.0), poll_s)
        self.poll_s = poll_s
        self.retention_s = retention_s
        self._prepare = prepare
        self._running: dict[str, _Running] = {}
        self._executor: ThreadPoolExecutor | None = None
        self._loop_task: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._stopping = False
        self._halt = False
        self._last_beat = 0.0
        self._last_prune = 0.0
        self._defer_until = 0.0

    # --- store calls, off the event loop
    async def call(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> T:
        """Run the blocking store call ``fn(*args, **kwargs)`` on the store threads."""
        if self._executor is None:
            self._executor = ThreadPoolExecutor(_STORE_THREADS,
                                                thread_name_prefix="surfplan-jobstore")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, lambda: fn(*args, **kwargs))

    # --- what the use case asks
    @property
    def running(self) -> int:
        """Jobs running on this replica."""
        return len(self._running)

    @property
    def stopping(self) -> bool:
        """Whether :meth:`begin_stop` was called (no more claims)."""
        return self._stopping

    def tracker(self, job_id: str) -> Tracker | None:
        """The progress hook of ``job_id`` when it runs here (fresher than the store)."""
        running = self._running.get(job_id)
        return None if running is None else running.tracker

    def wake(self) -> None:
        """Look for work now (a job was just queued)."""
        if self._wake is not None:
            self._wake.set()

    def cancel_local(self, job_id: str) -> bool:
        """Stop ``job_id`` at once when it runs here; whether it did."""
        running = self._running.get(job_id)
        if running is None:
            return False
        running.cancelled_by = running.cancelled_by or "request"
        running.tracker.cancel()
        return True

    # --- life cycle
    def start(self) -> None:
        """Start the loop on the running event loop (again after a stop)."""
        if self._loop_task is not None and not self._loop_task.done():
            return
        self._stopping = False
        self._halt = False
        self._wake = asyncio.Event()
        self._loop_task = asyncio.get_running_loop().create_task(self._loop(),
                                                                 name="surfplan-job-runner")

    def begin_stop(self) -> None:
        """Claim nothing more (a stop has begun; running jobs go on)."""
        if not self._stopping:
            self._stopping = True
            log.info("job runner stopping: no new jobs claimed",
                     extra={"owner": self.owner, "running": len(self._running)})
        self.wake()

    async def stop(self, deadline: float) -> None:
        """Let running jobs finish until ``deadline`` (``time.monotonic()``), hand the
        rest back, then stop the loop and the store threads."""
        self.begin_stop()
        pending = [r.task for r in self._running.values() if r.task is not None]
        if pending:
            await asyncio.wait(pending, timeout=max(deadline - time.monotonic(), 0.0))
        left = list(self._running.values())
        for running in left:
            running.handing_back = True
            running.tracker.cancel()
        tasks = [r.task for r in left if r.task is not None]
        if tasks:
            # the work stops within a fraction of a second; each task releases its job
            _, stuck = await asyncio.wait(tasks, timeout=5.0)
            for running in left:
                if running.task in stuck:
                    await self._hand_back(running)
        if self._loop_task is not None:
            # a flag, not Task.cancel(): a cancel that lands as the loop's wait ends can
            # be lost (asyncio.wait_for before Python 3.12)
            self._halt = True
            self.wake()
            try:
                await asyncio.wait_for(self._loop_task, timeout=10.0)
            except (TimeoutError, asyncio.CancelledError):
                self._loop_task.cancel()
            self._loop_task = None
        if self._executor is not None:
            self._executor.shutdown(wait=False)
            self._executor = None

    # --- the loop
    async def _loop(self) -> None:
        assert self._wake is not None
        while not self._halt:
            try:
                await self._tick()
            except asyncio.CancelledError:
                raise
            except Exception:
                # the database is unreachable for a moment: keep trying; leases held
                # now expire and the jobs are run again elsewhere if it lasts
                log.exception("job runner: store call failed", extra={"owner": self.owner})
            if self._halt:
                break
            waiting = asyncio.ensure_future(self._wake.wait())
            try:
                await asyncio.wait({waiting}, timeout=self.poll_s)
            finally:
                waiting.cancel()
            self._wake.clear()

    async def _tick(self) -> None:
        now = time.monotonic()
        if self._running:
            if now - self._last_beat >= self.beat_s:
                await self._beat()
                self._last_beat = now
            else:
                flagged = await self.call(self.store.cancel_flags, self.owner)
                for job_id in flagged:
                    self._cancel_flagged(job_id)
        while (not self._stopping and len(self._running) < self.slots
               and time.monotonic() >= self._defer_until):
            if not await self.call(self.store.claimable):
                break
            record = await self.call(self.store.claim, self.owner, self.lease_s)
            if record is None:
                break
            self._launch(record)
        if now - self._last_prune >= _PRUNE_EVERY_S:
            self._last_prune = now
            removed = await self.call(self.store.prune, self.retention_s)
            if removed:
                log.info("finished jobs removed", extra={"removed": removed})

    async def _beat(self) -> None:
        beats = {job_id: (r.tracker.value, r.tracker.current_phase)
                 for job_id, r in self._running.items() if not r.lost}
        answer = await self.call(self.store.heartbeat, self.owner, beats, self.lease_s)
        for job_id, beat in answer.items():
            running = self._running.get(job_id)
            if running is None:
                continue
            if not beat.held:
                running.lost = True
                log.warning("job lease lost: stopping it here", extra={"job_id": job_id,
                                                                       "owner": self.owner})
                running.tracker.cancel()
            elif beat.cancel_requested:
                self._cancel_flagged(job_id)

    def _cancel_flagged(self, job_id: str) -> None:
        running = self._running.get(job_id)
        if running is not None and running.cancelled_by is None:
            running.cancelled_by = "request"
            running.tracker.cancel()

    def _launch(self, record: JobRecord) -> None:
        try:
            tracker, work = self._prepare(record)
        except Exception:
            log.exception("job could not be prepared", extra={"job_id": record.id})
            raise
        running = _Running(record, tracker)
        self._running[record.id] = running
        log.info("job started", extra={"job_id": record.id, "kind": record.kind,
                                       "attempt": record.attempts, "owner": self.owner})
        running.task = asyncio.get_running_loop().create_task(self._run(running, work),
                                                              name=f"surfplan-job-{record.id}")

    async def _run(self, running: _Running, work: Callable[[], Awaitable[Outcome]]) -> None:
        job_id = running.record.id
        try:
            try:
                outcome = await work()
            except asyncio.CancelledError:
                outcome = Outcome("cancelled")
                running.handing_back = running.handing_back or running.cancelled_by is None
            except Exception as exc:  # the work's own errors arrive as an Outcome
                log.exception("job crashed", extra={"job_id": job_id})
                outcome = Outcome("failed", error={
                    "code": "InternalError", "message": f"the job failed: {type(exc).__name__}"},
                    error_status=500)
            await self._settle(running, outcome)
        finally:
            self._running.pop(job_id, None)
            self.wake()  # a slot is free

    async def _settle(self, running: _Running, outcome: Outcome) -> None:
        job_id = running.record.id
        if running.lost:
            return  # another replica owns it now
        if outcome.status == "deferred":
            await self.call(self.store.release, job_id, self.owner, count_attempt=False)
            self._defer_until = time.monotonic() + 1.0
            return
        if running.handing_back and outcome.status == "cancelled":
            await self._hand_back(running)
            return
        if outcome.status == "cancelled" and running.cancelled_by is None:
            # stopped for no cancel of ours (e.g. its solver process died): run it again
            await self._hand_back(running)
            return
        status = outcome.status if outcome.status in ("done", "failed", "cancelled") else "failed"
        kept = await self.call(self.store.finish, job_id, self.owner, status,
                               result=outcome.result, error=outcome.error,
                               error_status=outcome.error_status,
                               progress=running.tracker.value,
                               phase=running.tracker.current_phase)
        log.info("job finished" if kept else "job finished, but its lease was lost",
                 extra={"job_id": job_id, "status": status,
                        "duration_ms": round((time.monotonic() - running.started) * 1000.0, 1)})

    async def _hand_back(self, running: _Running) -> None:
        job_id = running.record.id
        try:
            released = await self.call(self.store.release, job_id, self.owner)
        except Exception:
            log.exception("job could not be handed back; its lease will expire",
                          extra={"job_id": job_id})
            return
        if released:
            log.warning("job handed back: queued again for another replica",
                        extra={"job_id": job_id, "attempt": running.record.attempts,
                               "owner": self.owner})
