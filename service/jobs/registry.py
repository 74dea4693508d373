"""Long work in the background: the job registry behind ``/v1/jobs``.

A job runs the very function its synchronous endpoint runs (:func:`service.usecases.maps.store_map`,
:func:`service.usecases.paths.compute_matrix`, :func:`service.usecases.plan.compute_plan`) on the
same :class:`~service.compute.workers.WorkerPool`, with the same time bound, and passes it a
:class:`JobProgress` as its progress hook.  Its ``result`` is that function's answer
serialised as the endpoint serialises it; its ``error`` is the envelope the endpoint
would answer.

Cancelling a job sets the :class:`planner.cancel.CancelToken` the worker pool runs it
under: the exact-search kernels stop within a fraction of a second, the matrix and leg
loops at the next pair, and a fleet solve in its solver process is killed with that
process (:meth:`WorkerPool.in_process`).  Its progress hook raises
:class:`JobCancelled` at the next report as well.

Jobs live in the job store (:mod:`service.jobs.store`), shared by every replica: a
job is written ``queued`` with its accepted body, claimed and run by some replica's
runner (:mod:`service.jobs.runner`), which writes its progress back and its end; a
``DELETE`` on any replica sets its cancel flag, which the running replica reads
within a quarter of a second.  Finished jobs are kept ``job_retention_s`` (at least
10 minutes), then removed.
"""

from __future__ import annotations

import asyncio
import secrets
import threading
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

from pydantic import BaseModel, TypeAdapter, ValidationError

from planner import cancel
from planner.errors import Cancelled
from schemas.common import ErrorBody
from schemas.jobs import (
    JobCreate,
    JobKind,
    JobPhase,
    JobStatus,
    JobView,
    MapJobCreate,
    MatrixJobCreate,
    PlanJobCreate,
)
from schemas.maps import MapCreate
from schemas.paths import MatrixRequest
from schemas.plan import PlanRequest
from service.compute.progress import Phase, Progress
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.core.errors import (
    InvalidInput,
    JobNotFound,
    Timeout,
    error_body,
    validation_summary,
)
from service.core.settings import Settings
from service.jobs.runner import JobRunner, Outcome
from service.jobs.store import JobRecord, JobStore
from service.store.maps import MapStore
from service.usecases import maps, paths
from service.usecases import plan as planning

__all__ = ["JobCancelled", "JobProgress", "JobRegistry", "JobSpec", "parse_job", "view_of"]

# Where each phase sits in a job's progress, by kind: (start, end) in [0, 1].
_SPANS: dict[JobKind, dict[Phase, tuple[float, float]]] = {
    "map": {"meshing": (0.0, 1.0)},
    "matrix": {"preparing": (0.0, 0.1), "matrix": (0.1, 1.0)},
    "plan": {"preparing": (0.0, 0.1), "matrix": (0.1, 0.5), "solving": (0.5, 0.9),
             "geometry": (0.9, 1.0)},
}
_TIME_PHASE_CAP = 0.95  # a phase followed by the clock never claims to be done


class JobCancelled(Exception):
    """Raised by a cancelled job's progress hook; the computation unwinds and stops."""


class JobProgress(Progress):
    """A job's progress hook: records the phase and a share that never decreases.

    Parameters
    ----------
    kind : {"plan", "matrix", "map"}
        Chooses where each phase sits in [0, 1].
    """

    def __init__(self, kind: JobKind) -> None:
        self._spans = _SPANS[kind]
        self._lock = threading.Lock()
        self._cancelled = threading.Event()
        self._phase: Phase | None = None
        self._span = (0.0, 0.0)
        self._fraction = 0.0
        self._expected_s: float | None = None
        self._since = time.monotonic()
        self._best = 0.0
        self._on_cancel: list[Callable[[], None]] = []

    # --- reports, from the computation's threads
    def phase(self, name: Phase, *, expected_s: float | None = None) -> None:
        """Enter ``name``; raises :class:`JobCancelled` once the job is cancelled."""
        self._check()
        with self._lock:
            self._best = max(self._best, self._current())
            self._phase = name
            self._span = self._spans.get(name, (self._best, self._best))
            self._fraction = 0.0
            self._expected_s = expected_s if expected_s and expected_s > 0 else None
            self._since = time.monotonic()

    def advance(self, fraction: float) -> None:
        """``fraction`` of the phase is done; raises :class:`JobCancelled` once cancelled."""
        self._check()
        with self._lock:
            self._fraction = max(self._fraction, min(max(float(fraction), 0.0), 1.0))

    def _check(self) -> None:
        if self._cancelled.is_set():
            raise JobCancelled("the job was cancelled")

    # --- reading and cancelling, from the event loop
    @property
    def current_phase(self) -> JobPhase | None:
        """The phase last entered (None before the computation started)."""
        return self._phase

    @property
    def value(self) -> float:
        """The share done, in [0, 1]: never smaller than a value read before."""
        with self._lock:
            self._best = max(self._best, self._current())
            return self._best

    def finish(self) -> None:
        """The computation answered: the share is 1."""
        with self._lock:
            self._best = 1.0

    @property
    def cancelled(self) -> bool:
        """Whether :meth:`cancel` was called."""
        return self._cancelled.is_set()

    def on_cancel(self, callback: Callable[[], None]) -> Callable[[], None]:
        """Call ``callback`` when the job is cancelled (at once if it already is); returns
        a function that unregisters it."""
        with self._lock:
            if not self._cancelled.is_set():
                self._on_cancel.append(callback)

                def forget() -> None:
                    with self._lock:
                        if callback in self._on_cancel:
                            self._on_cancel.remove(callback)

                return forget
        callback()
        return lambda: None

    def cancel(self) -> None:
        """Make every later report raise, and run the registered cancel callbacks."""
        with self._lock:
            self._cancelled.set()
            callbacks, self._on_cancel = self._on_cancel, []
        for callback in callbacks:
            callback()

    def _current(self) -> float:
        lo, hi = self._span
        fraction = self._fraction
        if self._expected_s is not None:
            elapsed = (time.monotonic() - self._since) / self._expected_s
            fraction = max(fraction, min(elapsed, _TIME_PHASE_CAP))
        return lo + (hi - lo) * fraction


@dataclass(frozen=True)
class JobSpec:
    """A validated job: what to run, under which time bound."""

    kind: JobKind
    request: MapCreate | MatrixRequest | PlanRequest
    map_id: str | None = None


def parse_job(body: bytes, settings: Settings) -> JobSpec:
    """Validate a ``POST /v1/jobs`` body: :data:`schemas.jobs.JobCreate`, told apart by
    ``kind``, with the inner request validated as its endpoint validates it.

    Errors are FastAPI's 422 with locations under ``body``; the size limits of the
    endpoints (matrix cells, plan robots and targets, time limit) answer 413 here,
    before anything is queued.
    """
    try:
        job = _JOB_CREATE.validate_json(body)
    except ValidationError as exc:
        errors = [{**err, "loc": ("body", *_body_loc(err))}
                  for err in exc.errors(include_url=False, include_input=False)]
        message, items = validation_summary(errors)
        raise InvalidInput(message, items) from None
    if isinstance(job, MapJobCreate):
        return JobSpec("map", job.request)
    if isinstance(job, MatrixJobCreate):
        paths.check_matrix_size(job.request, settings.max_matrix_cells)
        return JobSpec("matrix", job.request, job.target_map)
    planning.check_plan_size(job.request, settings)
    return JobSpec("plan", job.request)


def _body_loc(error: Mapping[str, Any]) -> tuple[Any, ...]:
    """Where in the body a validation error is: pydantic puts the union's tag first."""
    loc = tuple(error["loc"])
    if str(error["type"]).startswith("union_tag"):
        return ("kind",)
    return loc[1:] if loc and loc[0] in _SPANS else loc


_JOB_CREATE: TypeAdapter[PlanJobCreate | MatrixJobCreate | MapJobCreate] = TypeAdapter(JobCreate)


def view_of(record: JobRecord) -> JobView:
    """A stored job as ``GET /v1/jobs/{job_id}`` answers it.

    Every replica answers from the store alone (the running replica writes progress
    back every second), so what a client reads never goes back, whichever replica it
    asks and whatever restarted in between."""
    progress, phase = record.progress, record.phase
    if record.status == "done":
        progress = 1.0
    return JobView(job_id=record.id, kind=cast(JobKind, record.kind),
                   status=cast(JobStatus, record.status), progress=min(max(progress, 0.0), 1.0),
                   phase=cast(JobPhase | None, phase), created_at=_iso(record.created),
                   finished_at=None if record.finished is None else _iso(record.finished),
                   result=record.result,
                   error=None if record.error is None else ErrorBody(**record.error),
                   error_status=record.error_status)


class JobRegistry:
    """The jobs use case: submit, look up, cancel; this replica's runner runs them.

    Jobs live in the shared :class:`~service.jobs.store.JobStore`, so any replica
    answers for any job; each replica's :class:`~service.jobs.runner.JobRunner` claims
    queued jobs and runs them on its worker pool.

    Parameters
    ----------
    jobs : JobStore
        The job store (SQLite in the data directory, or PostgreSQL).
    store, solvers, pool, settings
        The app's collaborators, as the synchronous routes get them.
    """

    def __init__(self, jobs: JobStore, store: MapStore, solvers: SolverCache, pool: WorkerPool,
                 settings: Settings) -> None:
        self.jobs = jobs
        self._store = store
        self._solvers = solvers
        self._pool = pool
        self._settings = settings
        slots = settings.workers if settings.job_slots is None else settings.job_slots
        self.runner = JobRunner(jobs, self._prepare, slots=slots,
                                lease_s=settings.job_lease_s,
                                retention_s=settings.job_retention_s)
        self._stop_began: float | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def submit(self, spec: JobSpec, body: bytes) -> JobView:
        """Queue ``spec`` (its accepted ``body`` is what is stored and run) and return it."""
        kept = await self.runner.call(self.jobs.count)
        if kept >= self._settings.max_jobs:
            raise Timeout(f"{kept} jobs are kept (the limit); retry once older ones are "
                          "removed", {"reason": "jobs", "max_jobs": self._settings.max_jobs},
                          headers={"Retry-After": str(self._pool.retry_after_s)})
        record = await self.runner.call(self.jobs.create, "j_" + secrets.token_hex(8),
                                        spec.kind, body.decode("utf-8"))
        self.runner.wake()
        return view_of(record)

    async def get(self, job_id: str) -> JobView:
        """The job ``job_id``, from the store; raises :class:`JobNotFound`."""
        record = await self.runner.call(self.jobs.get, job_id)
        if record is None:
            raise self._not_found(job_id)
        return view_of(record)

    async def cancel(self, job_id: str, wait_s: float = 2.0) -> JobView:
        """Cancel ``job_id`` (wherever it runs) and wait up to ``wait_s`` for its work
        to stop; a finished job is left as it is."""
        record = await self.runner.call(self.jobs.request_cancel, job_id)
        if record is None:
            raise self._not_found(job_id)
        if not record.done:
            self.runner.cancel_local(job_id)
            deadline = time.monotonic() + wait_s
            while not record.done and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
                record = await self.runner.call(self.jobs.get, job_id) or record
        return view_of(record)

    def _not_found(self, job_id: str) -> JobNotFound:
        return JobNotFound(f"no job {job_id!r} (unknown, or finished more than "
                           f"{self._settings.job_retention_s:g} s ago)", {"job_id": job_id})

    # --- life cycle (the app's lifespan, the server's signal handler)
    def start(self) -> None:
        """Start this replica's runner on the running event loop."""
        self._loop = asyncio.get_running_loop()
        self._stop_began = None
        self.runner.start()

    def begin_stop(self) -> None:
        """A stop has begun (SIGTERM): claim no more jobs; safe from any thread."""
        if self._stop_began is None:
            self._stop_began = time.monotonic()
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self.runner.begin_stop)

    async def stop(self) -> None:
        """Let running jobs finish within ``shutdown_grace_s`` of the stop's beginning,
        hand back the rest."""
        if self._stop_began is None:
            self._stop_began = time.monotonic()
        await self.runner.stop(self._stop_began + self._settings.shutdown_grace_s)

    # --- running a claimed job (called by the runner)
    def _prepare(self, record: JobRecord) -> tuple[JobProgress, Callable[[], Awaitable[Outcome]]]:
        progress = JobProgress(cast(JobKind, record.kind))

        async def work() -> Outcome:
            try:
                spec = await asyncio.to_thread(parse_job, record.request.encode("utf-8"),
                                               self._settings)
            except Exception as exc:  # accepted once, refused now (e.g. a lowered limit)
                status, body = error_body(exc)
                return Outcome("failed", error=body, error_status=status)
            timeout_s, fn = self._work(spec, progress)
            return await self._run(progress, timeout_s, fn)

        return progress, work

    def _work(self, spec: JobSpec, progress: JobProgress
              ) -> tuple[float, Callable[[], BaseModel]]:
        settings = self._settings
        request = spec.request
        if isinstance(request, MapCreate):
            def store() -> BaseModel:
                return maps.store_map(self._store, settings, maps.Upload.from_request(request),
                                      progress)[0]

            return settings.compute_timeout_s, store
        if isinstance(request, MatrixRequest):
            assert spec.map_id is not None
            map_id = spec.map_id
            deadline = time.monotonic() + settings.compute_timeout_s

            def matrix() -> BaseModel:
                return paths.compute_matrix(self._solvers, map_id, request, deadline=deadline,
                                            progress=progress)

            return settings.compute_timeout_s, matrix
        started = time.monotonic()

        def plan() -> BaseModel:
            return planning.compute_plan(self._solvers, request, started=started,
                                         pool=self._pool, plan_workers=settings.plan_workers,
                                         progress=progress)

        return request.time_limit_ms / 1000.0 + settings.compute_timeout_s, plan

    async def _run(self, progress: JobProgress, timeout_s: float,
                   work: Callable[[], BaseModel]) -> Outcome:
        def started() -> BaseModel:
            # runs in the worker thread, inside the pool's cancel scope
            forget = progress.on_cancel(cancel.current().cancel)
            try:
                if progress.cancelled:
                    raise JobCancelled("the job was cancelled before it started")
                return work()
            finally:
                forget()

        try:
            answer = await self._pool.run(timeout_s, started)
        except (JobCancelled, Cancelled):
            return Outcome("cancelled")
        except Timeout as exc:
            if isinstance(exc.detail, dict) and exc.detail.get("reason") == "overloaded":
                return Outcome("deferred")  # the pool is full of requests: later
            if progress.cancelled:
                return Outcome("cancelled")
            status, body = error_body(exc)
            return Outcome("failed", error=body, error_status=status)
        except Exception as exc:
            if progress.cancelled:
                return Outcome("cancelled")  # the work stopped with another error on its way
            status, body = error_body(exc)
            return Outcome("failed", error=body, error_status=status)
        progress.finish()
        return Outcome("done", result=answer.model_dump(mode="json", by_alias=True))


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))
