"""The job store on both backends: SQLite in a temporary directory and a real PostgreSQL
(started by the ``postgres`` fixture).  Several store objects on one database stand
for several replicas: each has its own connections, so they contend for real locks."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from service.jobs.store import (
    INTERRUPTED,
    JobStore,
    PostgresJobStore,
    SqliteJobStore,
    open_job_store,
)

LEASE = 10.0
T0 = 1_800_000_000.0  # a fixed clock: leases expire by the arguments, not by waiting
BODY = json.dumps({"kind": "plan", "request": {"map_id": "m_0", "robots": [], "targets": []}})

Opener = Callable[[], JobStore]


@pytest.fixture(params=["sqlite", "postgresql"])
def opener(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Opener]:
    """Opens a store (one more "replica") on one database per test."""
    if request.param == "sqlite":
        def make() -> JobStore:
            return open_job_store(tmp_path / "data", None)
    else:
        url = request.getfixturevalue("postgres_url")

        def make() -> JobStore:
            return open_job_store(tmp_path / "unused", url)
    opened: list[JobStore] = []

    def tracked() -> JobStore:
        opened.append(make())
        return opened[-1]

    yield tracked
    for store in opened:
        store.close()


def test_open_picks_the_backend_from_the_url(tmp_path: Path, postgres_url: str) -> None:
    lite = open_job_store(tmp_path, None)
    assert isinstance(lite, SqliteJobStore) and lite.path == tmp_path / "jobs.sqlite3"
    pg = open_job_store(tmp_path, postgres_url)
    assert isinstance(pg, PostgresJobStore)
    for store in (lite, pg):
        store.close()
    with pytest.raises(ValueError, match="postgresql://"):
        open_job_store(tmp_path, "mysql://somewhere/db")


def test_sqlite_is_in_wal_mode_with_a_busy_timeout(tmp_path: Path) -> None:
    store = open_job_store(tmp_path, None)
    conn = store._conn()  # the store's own connection: what its statements run under
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("PRAGMA busy_timeout").fetchone()[0] >= 1000
    store.close()


def test_a_created_job_reads_back_queued_from_another_replica(opener: Opener) -> None:
    a, b = opener(), opener()
    made = a.create("j_1", "plan", BODY, now=T0)
    seen = b.get("j_1")
    assert seen == made
    assert (seen.status, seen.progress, seen.attempts, seen.cancel_requested) == (
        "queued", 0.0, 0, False)
    assert seen.request == BODY and seen.created == T0 and not seen.done
    assert b.get("j_missing") is None
    assert b.count() == 1


def test_claims_take_the_oldest_job_once(opener: Opener) -> None:
    a, b = opener(), opener()
    for k in range(3):
        a.create(f"j_{k}", "plan", BODY, now=T0 + k)
    assert b.claimable(now=T0 + 5)
    first = b.claim("B", LEASE, now=T0 + 5)
    second = a.claim("A", LEASE, now=T0 + 5)
    assert first is not None and second is not None
    assert (first.id, first.status, first.lease_owner, first.attempts) == ("j_0", "running", "B", 1)
    assert first.lease_until == T0 + 5 + LEASE
    assert second.id == "j_1"
    assert a.claim("A", LEASE, now=T0 + 5).id == "j_2"  # type: ignore[union-attr]
    assert a.claim("A", LEASE, now=T0 + 5) is None
    assert not b.claimable(now=T0 + 5)


def test_replicas_claiming_at_once_never_share_a_job(opener: Opener) -> None:
    n_jobs, n_replicas = 60, 4
    setup = opener()
    for k in range(n_jobs):
        setup.create(f"j_{k:03d}", "plan", BODY, now=T0 + k)
    stores = [opener() for _ in range(n_replicas)]
    claimed: dict[str, list[str]] = {f"R{k}": [] for k in range(n_replicas)}
    gate = threading.Barrier(n_replicas)

    def replica(k: int) -> None:
        gate.wait()
        while (job := stores[k].claim(f"R{k}", LEASE, now=T0 + 100)) is not None:
            claimed[f"R{k}"].append(job.id)

    threads = [threading.Thread(target=replica, args=(k,)) for k in range(n_replicas)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    every = [job_id for ids in claimed.values() for job_id in ids]
    assert sorted(every) == [f"j_{k:03d}" for k in range(n_jobs)]  # each exactly once
    for owner, ids in claimed.items():
        for job_id in ids:
            row = setup.get(job_id)
            assert row is not None and (row.lease_owner, row.attempts) == (owner, 1)


def test_heartbeat_renews_the_lease_and_keeps_progress_rising(opener: Opener) -> None:
    a, b = opener(), opener()
    a.create("j_1", "plan", BODY, now=T0)
    a.claim("A", LEASE, now=T0)
    beat = a.heartbeat("A", {"j_1": (0.4, "matrix")}, LEASE, now=T0 + 8)
    assert beat["j_1"].held and not beat["j_1"].cancel_requested
    row = b.get("j_1")
    assert row is not None
    assert (row.progress, row.phase, row.lease_until) == (0.4, "matrix", T0 + 8 + LEASE)
    # a lower value (a re-run starting over) never lowers what readers saw
    a.heartbeat("A", {"j_1": (0.1, None)}, LEASE, now=T0 + 9)
    row = b.get("j_1")
    assert row is not None and (row.progress, row.phase) == (0.4, "matrix")
    # renewed: not claimable at the old expiry
    assert b.claim("B", LEASE, now=T0 + LEASE + 1) is None
    assert a.heartbeat("B", {"j_1": (0.5, None)}, LEASE, now=T0 + 9)["j_1"].held is False


def test_a_cancel_reaches_the_owner_through_its_heartbeat(opener: Opener) -> None:
    a, b = opener(), opener()
    a.create("j_run", "plan", BODY, now=T0)
    a.create("j_wait", "plan", BODY, now=T0 + 1)
    a.claim("A", LEASE, now=T0 + 2)
    running = b.request_cancel("j_run", now=T0 + 3)
    assert running is not None and (running.status, running.cancel_requested) == ("running", True)
    assert a.cancel_flags("A") == {"j_run"} and a.cancel_flags("B") == set()
    assert a.heartbeat("A", {"j_run": (0.2, "solving")}, LEASE, now=T0 + 3)["j_run"] \
        .cancel_requested
    assert a.finish("j_run", "A", "cancelled", now=T0 + 4)
    row = b.get("j_run")
    assert row is not None and (row.status, row.finished, row.lease_owner) == (
        "cancelled", T0 + 4, None)
    # a queued job is cancelled at once: nobody will claim it
    waiting = b.request_cancel("j_wait", now=T0 + 5)
    assert waiting is not None and (waiting.status, waiting.finished) == ("cancelled", T0 + 5)
    assert a.claim("A", LEASE, now=T0 + 6) is None
    # a finished job stays as it finished; an unknown one is None
    assert b.request_cancel("j_run", now=T0 + 7) == row
    assert b.request_cancel("j_nope") is None


def test_a_job_whose_lease_expired_runs_again_then_fails_interrupted(opener: Opener) -> None:
    a, b = opener(), opener()
    assert a.max_attempts == 3
    a.create("j_1", "plan", BODY, now=T0)
    t = T0
    owners = ["A", "B", "A"]
    for attempt, owner in enumerate(owners, start=1):
        store = a if owner == "A" else b
        job = store.claim(owner, LEASE, now=t)
        assert job is not None and (job.id, job.attempts, job.lease_owner) == (
            "j_1", attempt, owner)
        t += LEASE + 1  # the owner died: nobody renewed the lease
    assert a.get("j_1").status == "running"  # type: ignore[union-attr]
    # the third lease expired too: the next claim gives up on it
    assert b.claim("B", LEASE, now=t) is None
    row = a.get("j_1")
    assert row is not None and row.status == "failed" and row.finished == t
    assert row.error is not None and row.error["code"] == INTERRUPTED
    assert row.error["detail"] == {"attempts": 3} and "3 times" in row.error["message"]
    assert row.error_status == 503
    # the owner of the last attempt, back from a pause, can no longer write
    assert not a.finish("j_1", "A", "done", result={"late": True}, now=t + 1)
    assert a.heartbeat("A", {"j_1": (0.9, None)}, LEASE, now=t + 1)["j_1"].held is False
    assert a.get("j_1") == row


def test_a_lost_lease_is_not_written_by_its_old_owner(opener: Opener) -> None:
    a, b = opener(), opener()
    a.create("j_1", "plan", BODY, now=T0)
    a.claim("A", LEASE, now=T0)
    taken = b.claim("B", LEASE, now=T0 + LEASE + 1)
    assert taken is not None and (taken.lease_owner, taken.attempts) == ("B", 2)
    assert not a.finish("j_1", "A", "failed", error={"code": "X", "message": "late"})
    assert not a.release("j_1", "A")
    assert b.finish("j_1", "B", "done", result={"ok": [1, 2]}, progress=1.0,
                    now=T0 + LEASE + 5)
    row = a.get("j_1")
    assert row is not None
    assert (row.status, row.result, row.error, row.progress) == ("done", {"ok": [1, 2]}, None, 1.0)


def test_a_released_job_is_queued_again(opener: Opener) -> None:
    a, b = opener(), opener()
    a.create("j_1", "plan", BODY, now=T0)
    a.claim("A", LEASE, now=T0)
    assert a.release("j_1", "A", now=T0 + 1)
    row = b.get("j_1")
    assert row is not None and (row.status, row.lease_owner, row.lease_until, row.attempts) == (
        "queued", None, None, 1)
    # claimed at once by another replica, without waiting for a lease to expire
    again = b.claim("B", LEASE, now=T0 + 2)
    assert again is not None and again.attempts == 2
    # a start that could not begin (the replica was saturated) does not count
    assert b.release("j_1", "B", count_attempt=False, now=T0 + 3)
    assert b.get("j_1").attempts == 1  # type: ignore[union-attr]


def test_finish_records_results_and_errors(opener: Opener) -> None:
    a = opener()
    for k in range(2):
        a.create(f"j_{k}", "matrix", BODY, now=T0)
        a.claim("A", LEASE, now=T0)
    error = {"code": "MapNotFound", "message": "no map 'm_0'", "detail": {"map_id": "m_0"}}
    assert a.finish("j_0", "A", "failed", error=error, error_status=404, now=T0 + 1)
    assert a.finish("j_1", "A", "done", result={"distances": [[0.0, 1.5]]}, now=T0 + 1)
    failed, done = a.get("j_0"), a.get("j_1")
    assert failed is not None and (failed.error, failed.error_status) == (error, 404)
    assert done is not None and done.result == {"distances": [[0.0, 1.5]]} and done.done
    with pytest.raises(ValueError, match="final"):
        a.finish("j_0", "A", "running")  # type: ignore[arg-type]


def test_prune_removes_only_jobs_finished_before_the_retention(opener: Opener) -> None:
    a = opener()
    for k in range(3):
        a.create(f"j_{k}", "plan", BODY, now=T0)
    a.claim("A", LEASE, now=T0)  # j_0
    a.finish("j_0", "A", "done", result={}, now=T0 + 10)
    a.request_cancel("j_1", now=T0 + 700)
    assert a.prune(600.0, now=T0 + 609) == 0
    assert a.prune(600.0, now=T0 + 611) == 1  # j_0 only
    assert a.get("j_0") is None
    assert {a.get("j_1").status, a.get("j_2").status} == {"cancelled", "queued"}  # type: ignore[union-attr]
    assert a.prune(600.0, now=T0 + 10_000) == 1  # j_1; the queued one stays
    assert a.count() == 1


def test_a_store_reconnects_after_postgresql_drops_its_connection(postgres_url: str,
                                                                   tmp_path: Path) -> None:
    import psycopg

    store = open_job_store(tmp_path, postgres_url)
    store.create("j_1", "plan", BODY)
    pid = store._conn().info.backend_pid  # the connection this thread uses
    with psycopg.connect(postgres_url, autocommit=True) as admin:
        admin.execute("SELECT pg_terminate_backend(%s)", (pid,))
    with pytest.raises(psycopg.OperationalError):
        store.get("j_1")
    row = store.get("j_1")  # a fresh connection
    assert row is not None and row.status == "queued"
    store.close()
