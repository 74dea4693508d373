"""Jobs that survive: real ``surfplan serve`` processes killed (SIGKILL), stopped
(SIGTERM) and restarted mid-job, and two replicas sharing their jobs, with the job
store in SQLite (the data directory) and in a real PostgreSQL.

A job accepted with 202 is never lost: it finishes after the restart, or fails with a
reason (``Interrupted`` once it was stopped ``SURFPLAN_JOB_ATTEMPTS`` times).
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pg_server import postgres, postgres_url  # noqa: F401  (fixtures)
from server_process import Server

from service.compute.workers import descendants

LEASE_S = "2"
_TICK = 100.0  # os.sysconf("SC_CLK_TCK") on Linux
_IDLE_SHARE = 0.3  # CPU seconds per second allowed once a cancel has had 1 s


def _tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` and its live descendants."""
    import os

    tick = os.sysconf("SC_CLK_TCK") or _TICK
    total = 0.0
    for p in [pid, *descendants(pid)]:
        try:
            text = Path(f"/proc/{p}/stat").read_text()
        except OSError:
            continue
        fields = text[text.rfind(")") + 2:].split()
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


@pytest.fixture(params=["sqlite", "postgresql"])
def store_env(request: pytest.FixtureRequest) -> dict[str, str]:
    """The environment of a replica: the job store's backend, a short lease."""
    env = {"SURFPLAN_JOB_LEASE_S": LEASE_S}
    if request.param == "postgresql":
        env["SURFPLAN_DATABASE_URL"] = request.getfixturevalue("postgres_url")
    return env


def _server(tmp_path: Path, name: str, env: dict[str, str]) -> Server:
    log_dir = tmp_path / name
    log_dir.mkdir()
    return Server(tmp_path / "data", log_dir, env=env)


@pytest.fixture
def started() -> Iterator[list[Server]]:
    """Servers a test starts; each is killed at the end."""
    servers: list[Server] = []
    yield servers
    for srv in servers:
        srv.kill()


def _rough_map(size: int = 97, seed: int = 3) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    z = np.round(rng.uniform(0.0, 3.0, (size, size)), 1).tolist()
    return {"name": "rough", "heightmap": {"z": z, "spacing": 1.0}}


def _matrix_job(c: Any, n: int = 60, seed: int = 5) -> tuple[str, dict[str, Any], str]:
    """Upload the rough map and submit an exact matrix job of ``n`` sources (several
    seconds of work on 2 workers); returns ``(map_id, request, job_id)``."""
    map_id = c.post("/v1/maps", json=_rough_map()).json()["map_id"]
    points = np.random.default_rng(seed).uniform(1.0, 95.0, (n, 2)).round(3).tolist()
    request = {"sources": points}
    made = c.post("/v1/jobs", json={"kind": "matrix", "map_id": map_id, "request": request})
    assert made.status_code == 202, made.text
    assert made.headers["location"] == f"/v1/jobs/{made.json()['job_id']}"
    return map_id, request, made.json()["job_id"]


def _in_flight(c: Any) -> float:
    """The server's computations running or waiting (its ``/metrics`` gauge)."""
    for line in c.get("/metrics").text.splitlines():
        if line.startswith("surfplan_worker_in_flight "):
            return float(line.split()[1])
    raise AssertionError("no surfplan_worker_in_flight in /metrics")


def _wait(c: Any, job_id: str, until: Any, timeout_s: float = 180.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    view: dict[str, Any] = {}
    while time.monotonic() < deadline:
        got = c.get(f"/v1/jobs/{job_id}")
        assert got.status_code == 200, got.text  # never lost, whatever happened
        view = got.json()
        if until(view):
            return view
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} never got there: {view}")


def _running_with_progress(view: dict[str, Any]) -> bool:
    return view["status"] == "running" and view["progress"] > 0.1 and view["phase"] == "matrix"


def _finished(view: dict[str, Any]) -> bool:
    return view["status"] not in ("queued", "running")


def _same_matrix(c: Any, map_id: str, request: dict[str, Any], result: dict[str, Any]) -> None:
    direct = c.post(f"/v1/maps/{map_id}/matrix", json=request)
    assert direct.status_code == 200, direct.text
    answer, expected = dict(result), direct.json()
    # exact either way: the job's matrix is its replica's first and the direct one a
    # later one, which may search some pairs from opposite ends
    got, want = np.array(answer.pop("distances")), np.array(expected.pop("distances"))
    assert got.shape == want.shape and np.isfinite(got).all()
    assert_allclose(got, want, rtol=1e-9)
    assert answer == expected


def test_a_job_whose_server_was_killed_finishes_after_the_restart(
        tmp_path: Path, store_env: dict[str, str], started: list[Server]) -> None:
    srv = _server(tmp_path, "a", store_env)
    started.append(srv)
    srv.start()
    with srv.client() as c:
        map_id, request, job_id = _matrix_job(c)
        seen = _wait(c, job_id, _running_with_progress)
    assert srv.proc is not None
    srv.proc.send_signal(signal.SIGKILL)
    srv.proc.wait(timeout=30)
    srv.start()  # the same data directory (and database)
    with srv.client() as c:
        again = c.get(f"/v1/jobs/{job_id}").json()
        assert again["status"] in ("running", "queued", "done")
        assert again["progress"] >= seen["progress"]  # never goes back
        view = _wait(c, job_id, _finished)
        assert view["status"] == "done", view
        assert view["progress"] == 1.0 and view["error"] is None
        _same_matrix(c, map_id, request, view["result"])


def test_a_job_stopped_too_often_fails_interrupted(tmp_path: Path,
                                                   started: list[Server]) -> None:
    env = {"SURFPLAN_JOB_LEASE_S": LEASE_S, "SURFPLAN_JOB_ATTEMPTS": "1"}
    srv = _server(tmp_path, "a", env)
    started.append(srv)
    srv.start()
    with srv.client() as c:
        _, _, job_id = _matrix_job(c)
        _wait(c, job_id, _running_with_progress)
    assert srv.proc is not None
    srv.proc.send_signal(signal.SIGKILL)
    srv.proc.wait(timeout=30)
    srv.start()
    with srv.client() as c:
        view = _wait(c, job_id, _finished)
    assert view["status"] == "failed", view
    assert view["error"]["code"] == "Interrupted"
    assert view["error"]["detail"] == {"attempts": 1}
    assert view["finished_at"] is not None and view["result"] is None


def test_sigterm_lets_the_running_job_and_requests_finish(tmp_path: Path,
                                                          started: list[Server]) -> None:
    srv = _server(tmp_path, "a", {"SURFPLAN_JOB_LEASE_S": LEASE_S,
                                  "SURFPLAN_SHUTDOWN_GRACE_S": "60"})
    started.append(srv)
    srv.start()
    answers: dict[str, Any] = {}
    with srv.client() as c:
        map_id, request, job_id = _matrix_job(c, n=40)
        _wait(c, job_id, _running_with_progress)

        def synchronous() -> None:  # the job's matrix again: seconds of work, as the job
            with srv.client() as c2:
                answers["sync"] = c2.post(f"/v1/maps/{map_id}/matrix", json=request)

        sync = threading.Thread(target=synchronous)
        sync.start()
        deadline = time.monotonic() + 60
        while True:  # until the synchronous request is computing (beside the job, if running)
            computing = _in_flight(c)
            job_running = c.get(f"/v1/jobs/{job_id}").json()["status"] == "running"
            if computing >= 1 + job_running:
                break
            assert time.monotonic() < deadline and sync.is_alive(), "request never admitted"
            time.sleep(0.02)
        assert srv.proc is not None
        srv.proc.send_signal(signal.SIGTERM)
        sync.join(timeout=60)
        srv.proc.wait(timeout=90)
    assert answers["sync"].status_code == 200, answers["sync"].text
    log = srv.log_path.read_text()
    assert "job runner stopping" in log and "job finished" in log
    srv.start()
    with srv.client() as c:
        view = c.get(f"/v1/jobs/{job_id}").json()
        assert view["status"] == "done", view  # finished before the first process exited
        _same_matrix(c, map_id, request, view["result"])


def test_sigterm_past_the_grace_hands_the_job_back(tmp_path: Path,
                                                   started: list[Server]) -> None:
    srv = _server(tmp_path, "a", {"SURFPLAN_JOB_LEASE_S": "30",
                                  "SURFPLAN_SHUTDOWN_GRACE_S": "0.5"})
    started.append(srv)
    srv.start()
    with srv.client() as c:
        map_id, request, job_id = _matrix_job(c)
        _wait(c, job_id, _running_with_progress)
    assert srv.proc is not None
    began = time.monotonic()
    srv.proc.send_signal(signal.SIGTERM)
    srv.proc.wait(timeout=60)
    stopped_in = time.monotonic() - began
    log = srv.log_path.read_text()
    assert "job handed back" in log and job_id in log, log[-3000:]
    assert stopped_in < 20, stopped_in  # the grace, the hand-back, the process exit
    # handed back, not left under a 30 s lease: the restarted server takes it at once
    srv.start()
    with srv.client() as c:
        view = _wait(c, job_id, _finished, timeout_s=120)
        assert view["status"] == "done", view
        _same_matrix(c, map_id, request, view["result"])


def test_replicas_read_and_cancel_each_others_jobs(tmp_path: Path, store_env: dict[str, str],
                                                  started: list[Server]) -> None:
    a, b = _server(tmp_path, "a", store_env), _server(tmp_path, "b", store_env)
    started += [a, b]
    threads = [threading.Thread(target=srv.start) for srv in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with a.client() as ca, b.client() as cb:
        _, _, job_id = _matrix_job(ca, n=120)
        seen = _wait(cb, job_id, _running_with_progress)  # progress read through B
        assert ca.get(f"/v1/jobs/{job_id}").json()["progress"] >= seen["progress"]
        r = cb.delete(f"/v1/jobs/{job_id}")
        answered = time.monotonic()
        assert r.status_code == 200, r.text
        view = r.json()
        assert view["status"] == "cancelled", view
        assert view["result"] is None and view["error"] is None
        assert ca.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"
        # from 1 s after the answer, neither replica's process tree works on it
        time.sleep(max(0.0, answered + 1.0 - time.monotonic()))
        pids = [srv.proc.pid for srv in (a, b) if srv.proc is not None]
        before = [_tree_cpu_s(pid) for pid in pids]
        t0 = time.monotonic()
        time.sleep(1.0)
        used = [(_tree_cpu_s(pid) - b0) / (time.monotonic() - t0)
                for pid, b0 in zip(pids, before, strict=True)]
        assert max(used) < _IDLE_SHARE, used
        # a job made on B is answered by A, and it runs to the end
        made = cb.post("/v1/jobs", json={"kind": "map", "request": _rough_map(33, seed=1)})
        assert made.status_code == 202, made.text
        done = _wait(ca, made.json()["job_id"], _finished)
        assert done["status"] == "done" and done["result"]["map_id"].startswith("m_")
        assert cb.get(f"/v1/maps/{done['result']['map_id']}").status_code == 200
        assert cb.get("/v1/jobs/j_0123456789abcdef").json()["code"] == "JobNotFound"


def test_the_cli_follows_a_job_across_a_restart(tmp_path: Path, started: list[Server]) -> None:
    from server_process import console_script

    srv = _server(tmp_path, "a", {"SURFPLAN_JOB_LEASE_S": LEASE_S})
    started.append(srv)
    srv.start()
    with srv.client() as c:
        map_id = c.post("/v1/maps", json=_rough_map()).json()["map_id"]
    points = np.random.default_rng(5).uniform(1.0, 95.0, (60, 2)).round(3).tolist()
    request = tmp_path / "matrix.json"
    import json

    request.write_text(json.dumps({"map_id": map_id, "sources": points}))
    cli = subprocess.Popen([console_script(), "matrix", str(request), "--url", srv.url,
                            "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with srv.client() as c:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            running = [v for v in _all_running(srv)]
            if running:
                break
            time.sleep(0.05)
    port = srv.port
    assert srv.proc is not None
    srv.proc.send_signal(signal.SIGKILL)
    srv.proc.wait(timeout=30)
    srv.start(port=port)
    out, err = cli.communicate(timeout=180)
    assert cli.returncode == 0, err.decode()
    answer = json.loads(out)
    with srv.client() as c:
        _same_matrix(c, map_id, {"sources": points}, answer)


def _all_running(srv: Server) -> list[str]:
    """The ids of the jobs the server's store holds as running (read from its SQLite)."""
    import sqlite3

    path = srv.data_dir / "jobs.sqlite3"
    if not path.exists():
        return []
    with sqlite3.connect(path) as conn:
        return [r[0] for r in conn.execute(
            "SELECT id FROM surfplan_jobs WHERE status = 'running' AND progress > 0.1")]
