"""The jobs use case on the shared store, in-process: two real apps on one data
directory stand for two replicas (each its own runner, pool and store connections)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

from service.app import create_app
from service.core.settings import Settings
from service.jobs.store import open_job_store


def _rough(size: int = 97, seed: int = 3) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {"name": "rough",
            "heightmap": {"z": np.round(rng.uniform(0, 3, (size, size)), 1).tolist(),
                          "spacing": 1.0}}


def _matrix(map_id: str, n: int, seed: int = 5) -> dict[str, Any]:
    pts = np.random.default_rng(seed).uniform(1.0, 95.0, (n, 2)).round(3).tolist()
    return {"kind": "matrix", "map_id": map_id, "request": {"sources": pts}}


@pytest.fixture
def apps(tmp_path: Path) -> Iterator[list[FastAPI]]:
    made: list[FastAPI] = []
    yield made
    for app in made:
        app.state.services.pool.shutdown()


def _app(apps: list[FastAPI], tmp_path: Path, **over: Any) -> FastAPI:
    over.setdefault("data_dir", tmp_path / "data")
    over.setdefault("workers", 1)
    app = create_app(Settings(**over))
    apps.append(app)
    return app


def _wait(c: TestClient, job_id: str, until: Any, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        view = c.get(f"/v1/jobs/{job_id}").json()
        if until(view):
            return dict(view)
        time.sleep(0.02)
    raise AssertionError(f"job {job_id}: {view}")


def test_a_job_is_read_and_cancelled_through_the_other_replica(
        apps: list[FastAPI], tmp_path: Path) -> None:
    a = _app(apps, tmp_path)
    b = _app(apps, tmp_path, job_slots=0)  # b runs nothing: the job surely runs on a
    with TestClient(a) as ca, TestClient(b) as cb:
        mid = ca.post("/v1/maps", json=_rough()).json()["map_id"]
        job_id = cb.post("/v1/jobs", json=_matrix(mid, 120)).json()["job_id"]
        seen = _wait(cb, job_id, lambda v: v["status"] == "running" and v["progress"] > 0.1)
        assert seen["phase"] == "matrix"
        view = cb.delete(f"/v1/jobs/{job_id}").json()
        assert view["status"] == "cancelled", view
        assert ca.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"
        assert a.state.services.jobs.runner.running == 0


def test_a_stop_past_its_grace_hands_the_job_back_to_the_next_replica(
        apps: list[FastAPI], tmp_path: Path) -> None:
    a = _app(apps, tmp_path, shutdown_grace_s=0)
    with TestClient(a) as ca:
        mid = ca.post("/v1/maps", json=_rough()).json()["map_id"]
        body = _matrix(mid, 120)
        job_id = ca.post("/v1/jobs", json=body).json()["job_id"]
        _wait(ca, job_id, lambda v: v["status"] == "running" and v["progress"] > 0.1)
    # a's lifespan ended with no grace left: the job is queued again, lease released
    row = open_job_store(tmp_path / "data").get(job_id)
    assert row is not None and (row.status, row.lease_owner, row.attempts) == ("queued", None, 1)
    b = _app(apps, tmp_path)
    with TestClient(b) as cb:
        view = _wait(cb, job_id, lambda v: v["status"] not in ("queued", "running"))
        assert view["status"] == "done", view
    # the same matrix as the first one a fresh replica answers for the same body
    c = _app(apps, tmp_path)
    with TestClient(c) as cc:
        direct = cc.post(f"/v1/maps/{mid}/matrix", json=body["request"]).json()
    assert_allclose(view["result"].pop("distances"), direct.pop("distances"),
                    rtol=1e-12, atol=1e-12)
    assert view["result"] == direct
    assert open_job_store(tmp_path / "data").get(job_id).attempts == 2  # type: ignore[union-attr]


def test_a_stop_within_its_grace_lets_the_job_finish(apps: list[FastAPI],
                                                     tmp_path: Path) -> None:
    a = _app(apps, tmp_path, shutdown_grace_s=60)
    with TestClient(a) as ca:
        mid = ca.post("/v1/maps", json=_rough()).json()["map_id"]
        job_id = ca.post("/v1/jobs", json=_matrix(mid, 30)).json()["job_id"]
        _wait(ca, job_id, lambda v: v["status"] == "running")
    row = open_job_store(tmp_path / "data").get(job_id)
    assert row is not None and row.status == "done" and row.attempts == 1


def test_a_job_too_big_for_the_limits_now_fails_with_the_reason(apps: list[FastAPI],
                                                                tmp_path: Path) -> None:
    a = _app(apps, tmp_path, job_slots=0)
    with TestClient(a) as ca:
        mid = ca.post("/v1/maps", json=_rough()).json()["map_id"]
        job_id = ca.post("/v1/jobs", json=_matrix(mid, 20)).json()["job_id"]
    # restarted with a lower limit: the accepted job is refused when it is run
    b = _app(apps, tmp_path, max_matrix_cells=100)
    with TestClient(b) as cb:
        view = _wait(cb, job_id, lambda v: v["status"] not in ("queued", "running"))
    assert view["status"] == "failed" and view["error"]["code"] == "TooBig"
    assert view["error_status"] == 413
