"""``/v1/jobs`` on a real app: results equal the synchronous answers, progress grows."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from server_process import wait_for

from service.jobs.registry import JobCancelled, JobProgress

ROBOTS = [{"id": "r1", "start": [1, 1]}, {"id": "r2", "start": [18, 18],
                                          "return_to_start": True}]
TARGETS = [{"id": "t1", "location": [3, 16]}, {"id": "t2", "location": [16, 3]},
           {"id": "t3", "location": [15, 15]}, {"id": "in-rock", "location": [9.5, 9.5]}]
MATRIX = {"sources": [[1, 1], [2, 15], [17, 3]], "destinations": [[15, 16], [9.5, 12.5]]}


def follow(client: TestClient, job_id: str, timeout_s: float = 60.0) -> list[dict[str, Any]]:
    """Poll a job until it finishes; every answer seen, in order."""
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        seen.append(r.json())
        if seen[-1]["status"] in ("done", "failed", "cancelled"):
            return seen
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} did not finish: {seen[-1]}")


def submit(client: TestClient, kind: str, request: dict[str, Any], **extra: Any
           ) -> dict[str, Any]:
    r = client.post("/v1/jobs", json={"kind": kind, "request": request, **extra})
    assert r.status_code == 202, r.text
    answer: dict[str, Any] = r.json()
    assert r.headers["location"] == f"/v1/jobs/{answer['job_id']}"
    assert answer["status"] in ("queued", "running") and 0.0 <= answer["progress"] <= 1.0
    return answer


def without_timings(plan: dict[str, Any]) -> dict[str, Any]:
    return {**plan, "summary": {k: v for k, v in plan["summary"].items() if k != "timings_ms"}}


def test_plan_job_answers_what_the_plan_endpoint_answers(client: TestClient,
                                                         map_id: str) -> None:
    request = {"map_id": map_id, "robots": ROBOTS, "targets": TARGETS, "time_limit_ms": 1500}
    seen = follow(client, submit(client, "plan", request)["job_id"])
    final = seen[-1]
    assert final["status"] == "done", final
    assert final["progress"] == 1.0 and final["error"] is None
    sync = client.post("/v1/plan", json=request)
    assert sync.status_code == 200
    # the same body, the same answer (the solver's timings aside)
    assert without_timings(final["result"]) == without_timings(sync.json())
    assert set(final["result"]["summary"]["timings_ms"]) == {"matrix", "solve", "geometry"}
    progress = [s["progress"] for s in seen]
    assert progress == sorted(progress)
    phases = [s["phase"] for s in seen if s["phase"] is not None]
    order = ["preparing", "matrix", "solving", "geometry"]
    assert phases == sorted(phases, key=order.index)  # phases only move forward
    assert phases[-1] == "geometry"


def test_matrix_job_equals_the_matrix_endpoint(client: TestClient, map_id: str) -> None:
    final = follow(client, submit(client, "matrix", MATRIX, map_id=map_id)["job_id"])[-1]
    assert final["status"] == "done", final
    sync = client.post(f"/v1/maps/{map_id}/matrix", json=MATRIX).json()
    assert final["result"] == sync
    inner = follow(client, submit(client, "matrix", {**MATRIX, "map_id": map_id})["job_id"])
    assert inner[-1]["result"] == sync  # map_id inside the request works too


def test_map_job_stores_the_map_the_upload_would(client: TestClient, body) -> None:
    upload = body("job-wave")
    final = follow(client, submit(client, "map", upload)["job_id"])[-1]
    assert final["status"] == "done", final
    assert final["phase"] == "meshing"
    meta = final["result"]
    assert client.get(f"/v1/maps/{meta['map_id']}").json() == meta
    again = client.post("/v1/maps", json=upload)
    assert again.status_code == 200 and again.json() == meta


def test_failed_job_carries_the_endpoints_error(client: TestClient, map_id: str, error) -> None:
    request = {"map_id": map_id, "robots": [{"id": "r1", "start": [-4, 1]}], "targets": TARGETS}
    final = follow(client, submit(client, "plan", request)["job_id"])[-1]
    assert final["status"] == "failed" and final["result"] is None
    sync = client.post("/v1/plan", json=request)
    assert error(sync, 422, "OutsideMap") == final["error"]
    assert final["error_status"] == 422
    gone = follow(client, submit(client, "matrix", MATRIX, map_id="m_000000000000")["job_id"])
    assert gone[-1]["error"]["code"] == "MapNotFound" and gone[-1]["error_status"] == 404


@pytest.mark.parametrize("job, code, status, where", [
    ({"kind": "route", "request": {}}, "InvalidInput", 422, ["body", "kind"]),
    ({"kind": "plan"}, "InvalidInput", 422, ["body", "request"]),
    ({"kind": "plan", "request": {"map_id": "m_1", "robots": []}}, "InvalidInput", 422,
     ["body", "request", "robots"]),
    ({"kind": "matrix", "request": {"sources": [[0, 0]]}}, "InvalidInput", 422, None),
    ({"kind": "map", "request": {"name": "no terrain"}}, "InvalidInput", 422,
     ["body", "request"]),
    ({"kind": "plan", "request": {"map_id": "m_1", "robots": [{"id": "r", "start": [0, 0]}],
                                  "time_limit_ms": 10**9}}, "TooBig", 413, None),
])
def test_bad_job_is_refused_before_it_is_queued(client: TestClient, error, job: dict,
                                                code: str, status: int,
                                                where: list[str] | None) -> None:
    body = error(client.post("/v1/jobs", json=job), status, code)
    if where is not None:
        assert body["detail"][0]["loc"][:len(where)] == where
    assert client.app.state.services.jobs.jobs.count() == 0  # type: ignore[attr-defined]


def test_unknown_job_is_404(client: TestClient, error) -> None:
    error(client.get("/v1/jobs/j_0123456789abcdef"), 404, "JobNotFound")
    error(client.delete("/v1/jobs/j_0123456789abcdef"), 404, "JobNotFound")


def test_finished_jobs_are_kept_for_the_retention_time(client: TestClient, map_id: str) -> None:
    job_id = submit(client, "matrix", MATRIX, map_id=map_id)["job_id"]
    final = follow(client, job_id)[-1]
    store = client.app.state.services.jobs.jobs  # type: ignore[attr-defined]
    retention = client.app.state.services.settings.job_retention_s  # type: ignore[attr-defined]
    finished = store.get(job_id).finished
    store.prune(retention, now=finished + 599.0)  # 10 minutes is the contract's minimum
    assert client.get(f"/v1/jobs/{job_id}").json() == final
    store.prune(retention, now=finished + retention + 1.0)
    assert client.get(f"/v1/jobs/{job_id}").status_code == 404


def test_progress_never_decreases_and_cancel_stops_reports() -> None:
    progress = JobProgress("plan")
    assert progress.value == 0.0 and progress.current_phase is None
    progress.phase("preparing")
    progress.phase("matrix")
    progress.advance(0.5)
    half = progress.value
    assert 0.1 < half < 0.5
    progress.advance(0.2)  # a late report from another thread
    assert progress.value == half
    progress.phase("solving", expected_s=0.05)
    entered = time.monotonic()
    # the clock fills the solving span (polled, however slow the machine) ...
    wait_for(lambda: progress.value > 0.5, "the solving clock to move", timeout_s=30,
             interval_s=0.01)
    # ... and never all of it, however long past the expected time
    while time.monotonic() < entered + 0.25:
        assert progress.value < 0.9
        time.sleep(0.01)
    assert progress.value < 0.9
    progress.phase("geometry")
    assert progress.value >= 0.88
    stopped = []
    progress.on_cancel(lambda: stopped.append(True))
    progress.cancel()
    assert stopped == [True]
    with pytest.raises(JobCancelled):
        progress.advance(0.9)
    with pytest.raises(JobCancelled):
        progress.phase("geometry")  # a phase change too
    assert progress.value >= 0.88  # nothing moves once cancelled


def test_cancelled_jobs_stop_running_and_queued(make_app, body) -> None:
    """With one worker: a long matrix job runs, a second job waits; both cancel, and the
    worker is free for the next request."""
    import numpy as np

    with TestClient(make_app(workers=1, queue_size=4)) as c:
        rough = np.round(np.random.default_rng(3).uniform(0.0, 3.0, (97, 97)), 1).tolist()
        mid = c.post("/v1/maps", json={"name": "rough", "heightmap": {"z": rough,
                                                                     "spacing": 1.0}}).json()
        points = np.random.default_rng(5).uniform(1.0, 95.0, (120, 2)).round(3).tolist()
        long = submit(c, "matrix", {"sources": points}, map_id=mid["map_id"])
        for _ in range(3000):
            if c.get(f"/v1/jobs/{long['job_id']}").json()["phase"] == "matrix":
                break
            time.sleep(0.01)
        waiting = submit(c, "matrix", MATRIX, map_id=mid["map_id"])
        assert c.get(f"/v1/jobs/{waiting['job_id']}").json()["status"] == "queued"
        gone = c.delete(f"/v1/jobs/{waiting['job_id']}").json()
        assert (gone["status"], gone["phase"], gone["result"]) == ("cancelled", None, None)
        stopped = c.delete(f"/v1/jobs/{long['job_id']}").json()
        assert (stopped["status"], stopped["phase"]) == ("cancelled", "matrix")
        route = c.post(f"/v1/maps/{mid['map_id']}/route", json={"from": [2, 2], "to": [6, 5]})
        assert route.status_code == 200, route.text
        assert c.delete(f"/v1/jobs/{long['job_id']}").json() == c.get(
            f"/v1/jobs/{long['job_id']}").json()  # a finished job stays as it is
