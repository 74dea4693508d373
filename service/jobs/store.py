"""The job store: every job, its progress, result and cancel request, in a database.

One interface (:class:`JobStore`), two backends:

- :class:`SqliteJobStore` (the default): one SQLite file in the data directory, in WAL
  mode with a busy timeout, shared by every replica serving that directory;
- :class:`PostgresJobStore`: PostgreSQL through psycopg 3, for replicas on several
  hosts (``SURFPLAN_DATABASE_URL=postgresql://...``).

A row is a job.  Its life: ``queued`` (written by ``POST /v1/jobs``), ``running`` once a
replica has *claimed* it, then ``done``, ``failed`` or ``cancelled`` (``finished`` set).
A running job holds a *lease*: ``lease_owner`` (the replica) and ``lease_until`` (wall
clock seconds).  The owner renews it while the job runs (:meth:`JobStore.heartbeat`,
which also writes the progress back and reads the cancel flag).  A job whose lease
expired -- its replica was killed, or hung -- is claimable again, and is run again by
the replica that claims it, at most ``max_attempts`` times in all; the claim after the
last attempt marks it ``failed`` with error code ``Interrupted`` instead.  A replica
that stops gracefully hands its unfinished jobs back (:meth:`JobStore.release`):
``queued`` again, lease cleared.

Claiming is one transaction: ``SELECT ... FOR UPDATE SKIP LOCKED`` on PostgreSQL (two
replicas never claim the same row, nor wait for each other), ``BEGIN IMMEDIATE`` on
SQLite (the database's one writer at a time).  Each method is one short transaction
and blocks: call them from a thread, never from the event loop.  Connections are kept
one per thread.

Times are wall-clock seconds (``time.time()``) of the replica writing them: replicas
on several hosts need their clocks synchronised (NTP) to well within a lease.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from service.core.errors import StoreUnavailable

__all__ = [
    "FINISHED",
    "INTERRUPTED",
    "Beat",
    "JobRecord",
    "JobStore",
    "PostgresJobStore",
    "SqliteJobStore",
    "StoreStatus",
    "open_job_store",
]

log = logging.getLogger("surfplan.jobs")

StoreStatus = Literal["queued", "running", "done", "failed", "cancelled"]
FINISHED: tuple[StoreStatus, ...] = ("done", "failed", "cancelled")
INTERRUPTED = "Interrupted"
"""``error.code`` of a job stopped more times than it may be run."""

_COLUMNS = ("id, kind, request, status, progress, phase, result, error, error_status, "
            "attempts, lease_owner, lease_until, cancel_requested, created, updated, finished")

_SCHEMA = (
    """CREATE TABLE IF NOT EXISTS surfplan_jobs (
        id TEXT PRIMARY KEY,
        kind TEXT NOT NULL,
        request TEXT NOT NULL,
        status TEXT NOT NULL,
        progress DOUBLE PRECISION NOT NULL DEFAULT 0,
        phase TEXT,
        result TEXT,
        error TEXT,
        error_status INTEGER,
        attempts INTEGER NOT NULL DEFAULT 0,
        lease_owner TEXT,
        lease_until DOUBLE PRECISION,
        cancel_requested INTEGER NOT NULL DEFAULT 0,
        created DOUBLE PRECISION NOT NULL,
        updated DOUBLE PRECISION NOT NULL,
        finished DOUBLE PRECISION
    )""",
    "CREATE INDEX IF NOT EXISTS surfplan_jobs_status ON surfplan_jobs (status, created)",
    "CREATE INDEX IF NOT EXISTS surfplan_jobs_finished ON surfplan_jobs (finished)",
    "CREATE INDEX IF NOT EXISTS surfplan_jobs_owner ON surfplan_jobs (lease_owner)",
)

# a row that a replica may claim: waiting, or running under a lease that expired
_CLAIMABLE = "(status = 'queued' OR (status = 'running' AND lease_until < ?))"


@dataclass(frozen=True)
class JobRecord:
    """One row of the store, as read.

    ``request`` is the job's body as it was accepted (JSON text); ``result`` and
    ``error`` are decoded JSON (or None).
    """

    id: str
    kind: str
    request: str
    status: StoreStatus
    progress: float
    phase: str | None
    result: Any
    error: dict[str, Any] | None
    error_status: int | None
    attempts: int
    lease_owner: str | None
    lease_until: float | None
    cancel_requested: bool
    created: float
    updated: float
    finished: float | None

    @property
    def done(self) -> bool:
        """Whether the job has finished (done, failed or cancelled)."""
        return self.status in FINISHED


@dataclass(frozen=True)
class Beat:
    """What :meth:`JobStore.heartbeat` reports for one running job of its owner.

    Attributes
    ----------
    held : bool
        The owner still holds the job's lease (renewed).  False: the lease was lost
        (it expired and another replica claimed the job, or the job was finished or
        removed): the owner must stop and write nothing more.
    cancel_requested : bool
        ``DELETE /v1/jobs/{id}`` asked the job to stop.
    """

    held: bool
    cancel_requested: bool


class JobStore(ABC):
    """The jobs of every replica sharing one database.

    Parameters
    ----------
    max_attempts : int
        How many times a job may be started; a claim beyond it fails the job with
        ``Interrupted``.
    """

    dialect: str = ""

    def __init__(self, max_attempts: int = 3) -> None:
        if max_attempts < 1:
            raise ValueError("max_attempts must be at least 1")
        self.max_attempts = max_attempts
        self._local = threading.local()
        self._all: list[Any] = []
        self._all_lock = threading.Lock()
        self._schema_ready = False

    # --- connections: one per thread, opened on first use
    @abstractmethod
    def _connect(self) -> Any:
        """A new DB-API connection in autocommit mode."""

    def _conn(self) -> Any:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = self._connect()
            except Exception as exc:  # a data directory or database that cannot be opened
                raise StoreUnavailable(f"the job database cannot be opened: {exc}") from None
            self._local.conn = conn
            with self._all_lock:
                self._all.append(conn)
            if not self._schema_ready:
                # a store whose first open failed (the database was away) opens on first use
                self._schema_ready = True
                try:
                    self.open()
                except Exception:
                    self._schema_ready = False
                    raise
        return conn

    def _drop_conn(self) -> None:
        conn = getattr(self._local, "conn", None)
        self._local.conn = None
        if conn is not None:
            with self._all_lock:
                if conn in self._all:
                    self._all.remove(conn)
            try:
                conn.close()
            except Exception:
                pass

    @abstractmethod
    @contextmanager
    def _write(self) -> Iterator[Any]:
        """A cursor inside a transaction that may write (committed on exit)."""

    def _sql(self, text: str) -> str:
        return text

    def _fetchall(self, sql: str, params: Sequence[Any] = ()) -> list[Any]:
        cur = self._conn().cursor()
        try:
            cur.execute(self._sql(sql), tuple(params))
            return list(cur.fetchall())
        finally:
            cur.close()

    def close(self) -> None:
        """Close every connection this store opened (in any thread)."""
        with self._all_lock:
            conns, self._all = self._all, []
        for conn in conns:
            try:
                conn.close()
            except Exception:
                pass
        self._local = threading.local()

    def open(self) -> None:
        """Create the table and indexes when missing (safe on a shared database)."""
        with self._write() as cur:
            for statement in _SCHEMA:
                cur.execute(self._sql(statement))
        self._schema_ready = True

    # --- the life of a job
    def create(self, job_id: str, kind: str, request: str, *,
               now: float | None = None) -> JobRecord:
        """Write a ``queued`` job; ``request`` is its accepted body (JSON text)."""
        t = time.time() if now is None else now
        with self._write() as cur:
            cur.execute(self._sql(
                "INSERT INTO surfplan_jobs (id, kind, request, status, created, updated) "
                "VALUES (?, ?, ?, 'queued', ?, ?)"), (job_id, kind, request, t, t))
        record = self.get(job_id)
        assert record is not None
        return record

    def get(self, job_id: str) -> JobRecord | None:
        """The job ``job_id``, or None when there is none."""
        rows = self._fetchall(f"SELECT {_COLUMNS} FROM surfplan_jobs WHERE id = ?", (job_id,))
        return _record(rows[0]) if rows else None

    def count(self) -> int:
        """Jobs kept (unfinished and finished)."""
        return int(self._fetchall("SELECT COUNT(*) FROM surfplan_jobs")[0][0])

    def claimable(self, *, now: float | None = None) -> bool:
        """Whether some job waits to be claimed (a cheap read, no lock)."""
        t = time.time() if now is None else now
        return bool(self._fetchall(f"SELECT 1 FROM surfplan_jobs WHERE {_CLAIMABLE} LIMIT 1",
                                   (t,)))

    def claim(self, owner: str, lease_s: float, *,
              now: float | None = None) -> JobRecord | None:
        """Take the oldest claimable job for ``owner`` under a lease of ``lease_s``.

        A claimable job already started ``max_attempts`` times is failed with
        ``Interrupted`` on the way (and the next one looked at).  Returns the claimed
        job (``running``, ``attempts`` counted), or None when none is claimable.
        """
        t = time.time() if now is None else now
        with self._write() as cur:
            while True:
                cur.execute(self._sql(
                    f"SELECT id, attempts FROM surfplan_jobs WHERE {_CLAIMABLE} "
                    f"ORDER BY created LIMIT 1{self._lock_clause()}"), (t,))
                row = cur.fetchone()
                if row is None:
                    return None
                job_id, attempts = str(row[0]), int(row[1])
                if attempts < self.max_attempts:
                    break
                cur.execute(self._sql(
                    "UPDATE surfplan_jobs SET status = 'failed', error = ?, error_status = 503, "
                    "lease_owner = NULL, lease_until = NULL, updated = ?, finished = ? "
                    "WHERE id = ?"), (json.dumps(_interrupted(attempts)), t, t, job_id))
            cur.execute(self._sql(
                "UPDATE surfplan_jobs SET status = 'running', attempts = attempts + 1, "
                "lease_owner = ?, lease_until = ?, updated = ? WHERE id = ?"),
                (owner, t + lease_s, t, job_id))
        return self.get(job_id)

    def _lock_clause(self) -> str:
        return ""

    def heartbeat(self, owner: str, beats: dict[str, tuple[float, str | None]],
                  lease_s: float, *, now: float | None = None) -> dict[str, Beat]:
        """Renew ``owner``'s leases and write its jobs' progress back.

        ``beats`` maps a running job's id to its ``(progress, phase)``; the stored
        progress never decreases.  Returns, for each of them, whether the lease is
        still held and whether a cancel was requested.
        """
        t = time.time() if now is None else now
        answer: dict[str, Beat] = {}
        if not beats:
            return answer
        with self._write() as cur:
            for job_id, (progress, phase) in beats.items():
                cur.execute(self._sql(
                    "UPDATE surfplan_jobs SET progress = CASE WHEN progress > ? THEN progress "
                    "ELSE ? END, phase = COALESCE(?, phase), lease_until = ?, updated = ? "
                    "WHERE id = ? AND lease_owner = ? AND status = 'running'"),
                    (progress, progress, phase, t + lease_s, t, job_id, owner))
                held = cur.rowcount == 1
                cancel = False
                if held:
                    cur.execute(self._sql(
                        "SELECT cancel_requested FROM surfplan_jobs WHERE id = ?"), (job_id,))
                    row = cur.fetchone()
                    cancel = bool(row and row[0])
                answer[job_id] = Beat(held, cancel)
        return answer

    def cancel_flags(self, owner: str) -> set[str]:
        """The ids of ``owner``'s running jobs whose cancel was requested (a read)."""
        rows = self._fetchall("SELECT id FROM surfplan_jobs WHERE lease_owner = ? AND "
                              "status = 'running' AND cancel_requested = 1", (owner,))
        return {str(row[0]) for row in rows}

    def finish(self, job_id: str, owner: str, status: StoreStatus, *,
               result: Any = None, error: dict[str, Any] | None = None,
               error_status: int | None = None, progress: float | None = None,
               phase: str | None = None, now: float | None = None) -> bool:
        """Record the end of ``owner``'s job: ``done`` (with ``result``), ``failed``
        (with ``error``) or ``cancelled``; ``progress`` and ``phase`` as last seen.  False
        (nothing written) when ``owner`` no longer holds the job."""
        if status not in FINISHED:
            raise ValueError(f"{status!r} is not a final status")
        t = time.time() if now is None else now
        keep = -1.0 if progress is None else float(progress)  # never lowers the stored one
        with self._write() as cur:
            cur.execute(self._sql(
                "UPDATE surfplan_jobs SET status = ?, result = ?, error = ?, error_status = ?, "
                "progress = CASE WHEN progress > ? THEN progress ELSE ? END, "
                "phase = COALESCE(?, phase), lease_owner = NULL, lease_until = NULL, "
                "updated = ?, finished = ? "
                "WHERE id = ? AND lease_owner = ? AND status = 'running'"),
                (status, None if result is None else json.dumps(result),
                 None if error is None else json.dumps(error), error_status,
                 keep, keep, phase, t, t, job_id, owner))
            return bool(cur.rowcount == 1)

    def release(self, job_id: str, owner: str, *, count_attempt: bool = True,
                now: float | None = None) -> bool:
        """Hand ``owner``'s running job back: ``queued`` again, the lease cleared (the
        replica is stopping, or could not start it).  With ``count_attempt=False`` the
        start does not count towards ``max_attempts``.  False when not held."""
        t = time.time() if now is None else now
        with self._write() as cur:
            cur.execute(self._sql(
                "UPDATE surfplan_jobs SET status = 'queued', lease_owner = NULL, "
                "lease_until = NULL, updated = ?, attempts = attempts - ? "
                "WHERE id = ? AND lease_owner = ? AND status = 'running'"),
                (t, 0 if count_attempt else 1, job_id, owner))
            return bool(cur.rowcount == 1)

    def request_cancel(self, job_id: str, *, now: float | None = None) -> JobRecord | None:
        """Ask ``job_id`` to stop: a queued job (or one whose lease expired) is
        ``cancelled`` at once, a running one gets its cancel flag for its replica to
        see.  A finished job is left as it is.  Returns the job, None when unknown."""
        t = time.time() if now is None else now
        with self._write() as cur:
            cur.execute(self._sql(
                f"UPDATE surfplan_jobs SET status = 'cancelled', cancel_requested = 1, "
                f"lease_owner = NULL, lease_until = NULL, updated = ?, finished = ? "
                f"WHERE id = ? AND {_CLAIMABLE}"), (t, t, job_id, t))
            if cur.rowcount == 0:
                cur.execute(self._sql(
                    "UPDATE surfplan_jobs SET cancel_requested = 1, updated = ? "
                    "WHERE id = ? AND status = 'running'"), (t, job_id))
        return self.get(job_id)

    def prune(self, retention_s: float, *, now: float | None = None) -> int:
        """Remove the jobs that finished more than ``retention_s`` ago; returns how many."""
        t = time.time() if now is None else now
        with self._write() as cur:
            cur.execute(self._sql("DELETE FROM surfplan_jobs WHERE finished IS NOT NULL "
                                  "AND finished < ?"), (t - retention_s,))
            return max(int(cur.rowcount), 0)


class SqliteJobStore(JobStore):
    """The jobs in one SQLite file (WAL mode), shared by the replicas on that directory.

    Parameters
    ----------
    path : Path
        The database file (created with its directory when missing).
    max_attempts : int
        See :class:`JobStore`.
    busy_timeout_s : float
        How long a statement waits for another writer's lock before it fails.
    """

    dialect = "sqlite"

    def __init__(self, path: Path, max_attempts: int = 3, busy_timeout_s: float = 10.0) -> None:
        super().__init__(max_attempts)
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s

    def _connect(self) -> sqlite3.Connection:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(self.path, timeout=self.busy_timeout_s, isolation_level=None,
                               check_same_thread=True)
        conn.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_s * 1000)}")
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute("PRAGMA synchronous = NORMAL")  # durable at every commit in WAL mode
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Cursor]:
        conn = self._conn()
        cur = conn.cursor()
        # IMMEDIATE takes the write lock at once: a claim reads and updates with no
        # other replica's write in between
        cur.execute("BEGIN IMMEDIATE")
        try:
            yield cur
        except BaseException:
            conn.rollback()
            raise
        else:
            conn.commit()
        finally:
            cur.close()


class PostgresJobStore(JobStore):
    """The jobs in PostgreSQL (psycopg 3), for replicas on several hosts.

    Parameters
    ----------
    url : str
        A libpq connection string or URL (``postgresql://user@host/db``).
    max_attempts : int
        See :class:`JobStore`.
    connect_timeout_s : float
        How long a connection attempt may take.
    """

    dialect = "postgresql"

    def __init__(self, url: str, max_attempts: int = 3, connect_timeout_s: float = 10.0) -> None:
        super().__init__(max_attempts)
        self.url = url
        self.connect_timeout_s = connect_timeout_s

    def _connect(self) -> Any:
        import psycopg

        return psycopg.connect(self.url, autocommit=True,
                               connect_timeout=max(1, int(self.connect_timeout_s)),
                               application_name="surfplan")

    def _sql(self, text: str) -> str:
        return text.replace("?", "%s")

    def _lock_clause(self) -> str:
        return " FOR UPDATE SKIP LOCKED"

    def _fetchall(self, sql: str, params: Sequence[Any] = ()) -> list[Any]:
        try:
            return super()._fetchall(sql, params)
        except Exception as exc:
            self._forget_broken(exc)
            raise

    def open(self) -> None:
        # CREATE ... IF NOT EXISTS races between replicas starting together: one
        # transaction-scoped advisory lock orders them
        with self._write() as cur:
            cur.execute("SELECT pg_advisory_xact_lock(4207581103)")
            for statement in _SCHEMA:
                cur.execute(statement)

    @contextmanager
    def _write(self) -> Iterator[Any]:
        conn = self._conn()
        try:
            with conn.transaction(), conn.cursor() as cur:
                yield cur
        except Exception as exc:
            self._forget_broken(exc)
            raise

    def _forget_broken(self, exc: Exception) -> None:
        """After a lost connection, the next call in this thread opens a fresh one."""
        import psycopg

        conn = getattr(self._local, "conn", None)
        if isinstance(exc, psycopg.OperationalError) or (conn is not None and conn.closed):
            self._drop_conn()


def open_job_store(data_dir: Path, database_url: str | None = None, *,
                   max_attempts: int = 3) -> JobStore:
    """The store the settings name: PostgreSQL at ``database_url`` when given, else
    SQLite in ``data_dir / "jobs.sqlite3"``; its table is created when missing.

    Raises
    ------
    ValueError
        ``database_url`` is not a ``postgresql://`` (or ``postgres://``) URL.
    """
    store: JobStore
    if database_url:
        if not database_url.startswith(("postgresql://", "postgres://")):
            raise ValueError("SURFPLAN_DATABASE_URL must be a postgresql:// URL")
        store = PostgresJobStore(database_url, max_attempts)
    else:
        store = SqliteJobStore(Path(data_dir) / "jobs.sqlite3", max_attempts)
    try:
        store.open()
    except StoreUnavailable as exc:
        # the service still starts (``/readyz`` says what is wrong); jobs answer 503
        # StoreUnavailable until the database can be opened
        log.error("cannot open the job store: %s", exc.message)
    return store


def _interrupted(attempts: int) -> dict[str, Any]:
    return {"code": INTERRUPTED,
            "message": f"the job was stopped {attempts} times before it could finish "
                       "(its replica stopped or was restarted); it is not run again",
            "detail": {"attempts": attempts}}


def _record(row: Sequence[Any]) -> JobRecord:
    (job_id, kind, request, status, progress, phase, result, error, error_status, attempts,
     lease_owner, lease_until, cancel, created, updated, finished) = row
    return JobRecord(
        id=str(job_id), kind=str(kind), request=str(request), status=status,
        progress=float(progress), phase=phase,
        result=None if result is None else json.loads(result),
        error=None if error is None else json.loads(error),
        error_status=None if error_status is None else int(error_status),
        attempts=int(attempts), lease_owner=lease_owner,
        lease_until=None if lease_until is None else float(lease_until),
        cancel_requested=bool(cancel), created=float(created), updated=float(updated),
        finished=None if finished is None else float(finished))
