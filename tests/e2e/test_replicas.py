"""Two real ``surfplan serve`` replicas on one data directory, with and without a
real Dask ``LocalCluster`` behind them."""

from __future__ import annotations

import os
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from local_cluster import local_cluster
from numpy.testing import assert_allclose
from server_process import Server, console_script, free_port

from service.compute.solvers import SolverCache
from service.core.metrics import Metrics
from service.store.maps import MapStore

SOURCES = [[1, 1], [2, 15], [17, 3], [15, 16], [9.5, 12], [4, 9], [18, 18], [12, 2]]


@pytest.fixture
def replicas(tmp_path: Path) -> Iterator[tuple[Server, Server]]:
    """Two embedded replicas sharing ``tmp_path / "data"``."""
    pair = _start_pair(tmp_path, {})
    yield pair
    for srv in pair:
        srv.kill()


def _start_pair(tmp_path: Path, env: dict[str, str]) -> tuple[Server, Server]:
    data = tmp_path / "data"
    a = Server(data, tmp_path / "a", env=env)
    b = Server(data, tmp_path / "b", env=env)
    for srv in (a, b):
        srv.log_dir.mkdir()
    threads = [threading.Thread(target=srv.start) for srv in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for srv in (a, b):
        if srv.proc is None or srv.proc.poll() is not None:
            raise AssertionError(f"replica did not start: {srv.log_path.read_text()}")
    return a, b


def test_replicas_serve_each_others_maps_and_deletions(replicas: tuple[Server, Server],
                                                       terrain: dict) -> None:
    a, b = replicas
    with a.client() as ca, b.client() as cb:
        up = ca.post("/v1/maps", json=terrain)
        assert up.status_code == 201, up.text
        mid = up.json()["map_id"]
        assert cb.get(f"/v1/maps/{mid}").json() == up.json()
        assert [m["map_id"] for m in cb.get("/v1/maps").json()["maps"]] == [mid]
        assert cb.get("/readyz").json()["maps"] == 1
        body = {"sources": SOURCES}
        from_a = ca.post(f"/v1/maps/{mid}/matrix", json=body)
        from_b = cb.post(f"/v1/maps/{mid}/matrix", json=body)
        assert from_b.status_code == 200 and from_b.json() == from_a.json()
        # both now hold a prepared solver; a deletion on b is seen by a at once
        assert cb.delete(f"/v1/maps/{mid}").status_code == 204
        assert ca.get(f"/v1/maps/{mid}").json()["code"] == "MapNotFound"
        gone = ca.post(f"/v1/maps/{mid}/matrix", json=body)
        assert gone.status_code == 404 and gone.json()["code"] == "MapNotFound"
        route = ca.post(f"/v1/maps/{mid}/route", json={"from": [1, 1], "to": [18, 17]})
        assert route.status_code == 404
        assert ca.get("/v1/maps").json() == {"maps": []}
        # uploaded again through b, a serves it again
        assert cb.post("/v1/maps", json=terrain).status_code == 201
        assert ca.post(f"/v1/maps/{mid}/matrix", json=body).json() == from_a.json()


def test_the_same_upload_to_two_replicas_at_once_stores_one_map(
        replicas: tuple[Server, Server], big_terrain: dict) -> None:
    a, b = replicas
    answers: dict[str, Any] = {}
    gate = threading.Barrier(2)

    def post(srv: Server) -> None:
        with srv.client() as c:
            gate.wait()
            answers[srv.log_dir.name] = c.post("/v1/maps", json=big_terrain)

    threads = [threading.Thread(target=post, args=(srv,)) for srv in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ra, rb = answers["a"], answers["b"]
    assert sorted([ra.status_code, rb.status_code]) == [200, 201], (ra.text, rb.text)
    assert ra.json() == rb.json()  # one stored map: same id, same metadata
    files = os.listdir(a.data_dir / "maps")
    assert files == [f"{ra.json()['map_id']}.map"]
    mid = ra.json()["map_id"]
    meta, _ = MapStore(a.data_dir).load_arrays(mid)  # intact: checksums verified
    assert meta.model_dump(mode="json") == ra.json()
    with a.client() as ca, b.client() as cb:
        for c in (ca, cb):
            assert c.get(f"/v1/maps/{mid}").json() == ra.json()


def test_clustered_replicas_answer_like_the_embedded_engine(tmp_path: Path,
                                                            terrain: dict) -> None:
    with local_cluster(2) as (cluster, _):
        env = {"SURFPLAN_DASK_SCHEDULER": cluster.scheduler_address,
               "SURFPLAN_DASK_MIN_CELLS": "4"}
        a, b = _start_pair(tmp_path, env)
        try:
            with a.client() as ca, b.client() as cb:
                mid = ca.post("/v1/maps", json=terrain).json()["map_id"]
                body = {"sources": SOURCES, "destinations": SOURCES[2:]}
                answer = cb.post(f"/v1/maps/{mid}/matrix", json=body)
                assert answer.status_code == 200, answer.text
                square = ca.post(f"/v1/maps/{mid}/matrix", json={"sources": SOURCES})
                assert square.status_code == 200, square.text
                for c in (ca, cb):
                    assert "surfplan_cluster_matrices_total 1.0" in c.get("/metrics").text
        finally:
            for srv in (a, b):
                srv.kill()
        # the embedded engine on the same store, in this process
        cache = SolverCache(MapStore(tmp_path / "data"), 1, Metrics())
        solver = cache.get(mid)
        for got, (src, dst) in ((answer, (SOURCES, SOURCES[2:])), (square, (SOURCES, None))):
            s = solver.locate(src)
            d = None if dst is None else solver.locate(dst)
            expected = solver.matrix(s, d)
            answered = np.array(got.json()["distances"], dtype=float)  # null -> nan
            assert_allclose(answered, np.where(np.isfinite(expected), expected, np.nan),
                            rtol=1e-12, atol=1e-12)  # rows or pairs: the same up to rounding
        assert np.isfinite(expected).all()


def test_serve_exits_with_a_message_when_the_scheduler_is_unreachable(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
    env.update({"SURFPLAN_DASK_SCHEDULER": address, "SURFPLAN_DASK_CONNECT_TIMEOUT_S": "1"})
    done = subprocess.run([console_script(), "serve", "--port", str(free_port()),
                           "--data-dir", str(tmp_path / "data")], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert f"cannot reach the Dask scheduler at {address}" in done.stderr
