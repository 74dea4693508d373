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
:class:`JobCancelled` at the next report as well.  Jobs live in this process's memory:
finished ones are kept ``job_retention_s`` (at least 10 minutes), then forgotten.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ValidationError

from planner import cancel
from planner.errors import Cancelled, InvalidInput
from schemas.common import ErrorBody
from schemas.jobs import JobCreate, JobKind, JobPhase, JobStatus, JobView
from schemas.maps import MapCreate
from schemas.paths import MatrixRequest
from schemas.plan import PlanRequest
from service.compute.progress import Phase, Progress
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.core.errors import JobNotFound, Timeout, error_body, invalid_input
from service.core.settings import Settings
from service.store.maps import MapStore
from service.usecases import maps, paths
from service.usecases import plan as planning

__all__ = ["Job", "JobCancelled", "JobProgress", "JobRegistry", "JobSpec", "parse_job"]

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
    """Validate a ``POST /v1/jobs`` body as its endpoint would validate the inner request.

    Errors are FastAPI's 422 with locations under ``body.request``; the size limits of
    the endpoints (matrix cells, plan robots and targets, time limit) answer 413 here,
    before anything is queued.
    """
    try:
        envelope = json.loads(body)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidInput(f"the body is not valid JSON: {exc}") from None
    job = _validated(JobCreate, envelope, ("body",), json_mode=False)
    request = dict(job.request)
    if job.kind == "map":
        # validated from JSON text, as POST /v1/maps does
        parsed: Any = _validated(MapCreate, json.dumps(request), ("body", "request"),
                                 json_mode=True)
        return JobSpec("map", parsed)
    if job.kind == "matrix":
        inner_id = request.pop("map_id", None)
        if inner_id is not None and job.map_id is not None and inner_id != job.map_id:
            raise InvalidInput("map_id is given twice with different values",
                                 {"map_id": job.map_id, "request.map_id": inner_id})
        map_id = job.map_id if job.map_id is not None else inner_id
        if not isinstance(map_id, str):
            raise InvalidInput("a matrix job needs map_id (beside request or inside it)",
                                 {"field": "map_id"})
        matrix = _validated(MatrixRequest, request, ("body", "request"), json_mode=False)
        paths.check_matrix_size(matrix, settings.max_matrix_cells)
        return JobSpec("matrix", matrix, map_id)
    plan = _validated(PlanRequest, request, ("body", "request"), json_mode=False)
    planning.check_plan_size(plan, settings)
    return JobSpec("plan", plan)


def _validated(model: type[Any], value: Any, loc: tuple[str, ...], *, json_mode: bool) -> Any:
    try:
        if json_mode:
            return model.model_validate_json(value)
        return model.model_validate(value)
    except ValidationError as exc:
        raise invalid_input(exc, loc) from None


@dataclass
class Job:
    """One submitted computation and what became of it."""

    job_id: str
    kind: JobKind
    progress: JobProgress
    created: float = field(default_factory=time.time)
    status: JobStatus = "queued"
    finished: float | None = None
    result: dict[str, Any] | None = None
    error: dict[str, Any] | None = None
    error_status: int | None = None
    task: asyncio.Task[None] | None = None

    def view(self) -> JobView:
        """The job as ``GET /v1/jobs/{job_id}`` answers it."""
        return JobView(job_id=self.job_id, kind=self.kind, status=self.status,
                       progress=self.progress.value, phase=self.progress.current_phase,
                       created_at=_iso(self.created),
                       finished_at=None if self.finished is None else _iso(self.finished),
                       result=self.result,
                       error=None if self.error is None else ErrorBody(**self.error),
                       error_status=self.error_status)

    @property
    def done(self) -> bool:
        """Whether the job has finished (done, failed or cancelled)."""
        return self.finished is not None


class JobRegistry:
    """The jobs of one app: submit, look up, cancel, forget the old finished ones.

    Parameters
    ----------
    store, solvers, pool, settings
        The app's collaborators, as the synchronous routes get them.
    """

    def __init__(self, store: MapStore, solvers: SolverCache, pool: WorkerPool,
                 settings: Settings) -> None:
        self._store = store
        self._solvers = solvers
        self._pool = pool
        self._settings = settings
        self._jobs: dict[str, Job] = {}

    def __len__(self) -> int:
        return len(self._jobs)

    def submit(self, spec: JobSpec) -> Job:
        """Start ``spec`` in the background (on the running event loop) and return its job."""
        self.prune()
        if len(self._jobs) >= self._settings.max_jobs:
            raise Timeout(f"{len(self._jobs)} jobs are kept (the limit); retry once older "
                          "ones are forgotten",
                          {"reason": "jobs", "max_jobs": self._settings.max_jobs},
                          headers={"Retry-After": str(self._pool.retry_after_s)})
        job = Job(job_id="j_" + secrets.token_hex(8), kind=spec.kind,
                  progress=JobProgress(spec.kind))
        timeout_s, work = self._work(spec, job.progress)
        job.task = asyncio.get_running_loop().create_task(self._run(job, timeout_s, work))
        self._jobs[job.job_id] = job
        return job

    def get(self, job_id: str) -> Job:
        """The job ``job_id``; raises :class:`JobNotFound`."""
        self.prune()
        job = self._jobs.get(job_id)
        if job is None:
            raise JobNotFound(f"no job {job_id!r} (unknown, or finished more than "
                              f"{self._settings.job_retention_s:g} s ago)", {"job_id": job_id})
        return job

    async def cancel(self, job_id: str, wait_s: float = 2.0) -> Job:
        """Cancel ``job_id`` and wait up to ``wait_s`` for its work to stop; a finished job
        is left as it is."""
        job = self.get(job_id)
        if job.done:
            return job
        job.progress.cancel()
        if job.task is not None:
            if job.status == "queued":
                job.task.cancel()  # takes it off the pool's queue
            await asyncio.wait([job.task], timeout=wait_s)
        return job

    def prune(self, now: float | None = None) -> None:
        """Forget the jobs that finished more than ``job_retention_s`` before ``now``."""
        cutoff = (time.time() if now is None else now) - self._settings.job_retention_s
        for job_id in [j.job_id for j in self._jobs.values()
                       if j.finished is not None and j.finished < cutoff]:
            del self._jobs[job_id]

    def shutdown(self) -> None:
        """Cancel every unfinished job (the app is stopping)."""
        for job in self._jobs.values():
            if not job.done:
                job.progress.cancel()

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

    async def _run(self, job: Job, timeout_s: float, work: Callable[[], BaseModel]) -> None:
        def started() -> BaseModel:
            # runs in the worker thread, inside the pool's cancel scope
            forget = job.progress.on_cancel(cancel.current().cancel)
            try:
                if job.progress.cancelled:
                    raise JobCancelled("the job was cancelled before it started")
                job.status = "running"
                return work()
            finally:
                forget()

        try:
            answer = await self._pool.run(timeout_s, started)
        except (JobCancelled, Cancelled):
            job.status = "cancelled"
        except asyncio.CancelledError:
            job.status = "cancelled"
            job.finished = time.time()
            if not job.progress.cancelled:
                raise  # the loop is closing, not a DELETE
            return
        except Exception as exc:
            if job.progress.cancelled:
                job.status = "cancelled"  # the work stopped with another error on its way out
            else:
                job.error_status, job.error = error_body(exc)
                job.status = "failed"
        else:
            job.result = answer.model_dump(mode="json", by_alias=True)
            job.progress.finish()
            job.status = "done"
        job.finished = time.time()


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))
