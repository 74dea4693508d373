"""The worker pool: saturation answers 503 at once, slow work times out, health stays fast."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import anyio
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.compute.workers import WorkerPool
from service.core.errors import Timeout


@pytest.fixture
def gate() -> Iterator[threading.Event]:
    event = threading.Event()
    yield event
    event.set()


def occupy(client: TestClient, gate: threading.Event, n: int) -> None:
    """Fill ``n`` slots of the app's pool with computations that wait for ``gate``."""
    pool: WorkerPool = client.app.state.services.pool  # type: ignore[attr-defined]
    before = pool.in_flight
    for _ in range(n):
        client.portal.start_task_soon(pool.run, 30.0, gate.wait)  # type: ignore[union-attr]
    for _ in range(100):
        if pool.in_flight == before + n:
            return
        time.sleep(0.01)
    raise AssertionError("the pool did not fill up")


def test_saturated_pool_answers_503_with_retry_after(make_app, body, gate, error) -> None:
    with TestClient(make_app(workers=1, queue_size=0, retry_after_s=7)) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
        occupy(c, gate, 1)
        started = time.perf_counter()
        r = c.post(f"/v1/maps/{mid}/route", json={"from": [1, 1], "to": [5, 5]})
        assert time.perf_counter() - started < 1.0  # refused at once, not queued
        assert error(r, 503, "Timeout")["detail"]["reason"] == "overloaded"
        assert r.headers["retry-after"] == "7"
        health = time.perf_counter()
        assert c.get("/healthz").json() == {"status": "ok"}
        assert time.perf_counter() - health < 0.5
        assert "surfplan_worker_rejections_total 1.0" in c.get("/metrics").text
        gate.set()
        for _ in range(50):
            if c.app.state.services.pool.in_flight == 0:  # type: ignore[attr-defined]
                break
            time.sleep(0.02)
        r = c.post(f"/v1/maps/{mid}/route", json={"from": [1, 1], "to": [5, 5]})
        assert r.status_code == 200


def test_queued_request_times_out(make_app, body, gate, error) -> None:
    with TestClient(make_app(workers=1, queue_size=4, compute_timeout_s=0.3)) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
        occupy(c, gate, 1)
        r = c.post(f"/v1/maps/{mid}/route", json={"from": [1, 1], "to": [5, 5]})
        assert error(r, 503, "Timeout")["detail"]["reason"] == "time_bound"
        assert "retry-after" in r.headers


def test_pool_unit() -> None:
    async def main() -> None:
        pool = WorkerPool(1, 1)
        release = threading.Event()
        results: list[object] = []

        async def call(fn, timeout: float = 5.0) -> None:
            try:
                results.append(await pool.run(timeout, fn))
            except Timeout as exc:
                results.append(exc.detail["reason"])

        async with anyio.create_task_group() as tg:
            tg.start_soon(call, release.wait)
            await anyio.sleep(0.05)
            tg.start_soon(call, lambda: "queued")
            await anyio.sleep(0.05)
            tg.start_soon(call, lambda: "third")  # beyond workers + queue
            await anyio.sleep(0.05)
            release.set()
        assert sorted(map(str, results)) == ["True", "overloaded", "queued"]
        assert pool.in_flight == 0
        assert await pool.run(1.0, lambda x: x * 2, 21) == 42
        pool.shutdown()

    anyio.run(main)


def test_regression_pool_reopens_when_the_lifespan_runs_again(make_app, body) -> None:
    """A second start-up of the same app (a new test client) must not find the pool shut."""
    app = make_app()
    with TestClient(app) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
    with TestClient(app) as c:
        r = c.post(f"/v1/maps/{mid}/route", json={"from": [0.5, 0.5], "to": [2.5, 2.0]})
        assert r.status_code == 200, r.text
        assert r.json()["distance"] > 0


def _rough(size: int, seed: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    return np.round(rng.uniform(0.0, 3.0, (size, size)), 1).tolist()


def test_timed_out_matrix_stops_and_frees_its_worker(make_app, error) -> None:
    """The exact search reads its cancel flag: a matrix past its bound stops at once, so the
    only worker is free for the next request (a matrix left running would hold it for
    seconds, and the short route behind it would time out too)."""
    body = {"name": "rough", "heightmap": {"z": _rough(97, 3), "spacing": 1.0}}
    route = {"from": [2, 2], "to": [6, 5]}
    with TestClient(make_app()) as c:  # stored and prepared without the short bound
        mid = c.post("/v1/maps", json=body).json()["map_id"]
        assert c.post(f"/v1/maps/{mid}/route", json=route).status_code == 200
    with TestClient(make_app(workers=1, queue_size=2, compute_timeout_s=0.6)) as c:
        assert c.post(f"/v1/maps/{mid}/route", json=route).status_code == 200  # cached
        points = np.random.default_rng(5).uniform(1.0, 95.0, (120, 2)).tolist()
        r = c.post(f"/v1/maps/{mid}/matrix", json={"sources": points})
        assert error(r, 503, "Timeout")["detail"]["reason"] == "time_bound"
        follow = c.post(f"/v1/maps/{mid}/route", json=route)
        assert follow.status_code == 200, follow.text
        assert c.app.state.services.pool.in_flight == 0  # type: ignore[attr-defined]


def test_a_solver_process_starts_its_plan_helpers() -> None:
    """A plan's helper search must not spend its first plan starting its process."""
    from planner import parallel
    from service.compute.workers import descendants

    pool = WorkerPool(1, 1, plan_helpers=1)
    try:
        pool.warm_processes()
        solver = pool._idle[0].pid
        helpers: list[int] = []
        for _ in range(1000):  # the solver process starts its helper in the background
            helpers = descendants(solver)
            if helpers:
                break
            time.sleep(0.02)
        assert len(helpers) >= 1
        pool.in_process(parallel.warm, 1)  # a call there uses that helper, no new one
        assert descendants(solver) == helpers
    finally:
        pool.shutdown()
