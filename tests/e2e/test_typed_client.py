"""The typed client (:class:`service.client.SurfplanClient`) end to end against a real
``surfplan serve``: map, route, matrix, plan, job, hillshade and errors, all as models."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from server_process import Server

from schemas.jobs import MatrixJobCreate, MatrixJobRequest
from schemas.maps import QUICK_START_MAP, MapCreate, MapMeta
from schemas.paths import MatrixResponse, RouteRequest, RouteResponse
from schemas.plan import PlanRequest, PlanResponse
from service.client import ClientError, SurfplanClient


@pytest.fixture(scope="module")
def server(module_server: Server) -> Server:
    return module_server


def test_map_route_matrix_plan_and_job_as_models(server: Server, terrain: dict) -> None:
    with SurfplanClient(server.url) as client:
        meta = client.create_map(MapCreate.model_validate(terrain))
        assert isinstance(meta, MapMeta) and meta.source == "heightmap"
        assert client.get_map(meta.map_id) == meta
        assert meta.map_id in [m.map_id for m in client.list_maps()]

        route = client.route(meta.map_id, RouteRequest.model_validate(
            {"from": [1, 1], "to": [18, 17]}))
        assert isinstance(route, RouteResponse)
        length = np.linalg.norm(np.diff(np.array(route.geometry.coordinates), axis=0), axis=1)
        np.testing.assert_allclose(length.sum(), route.distance, rtol=1e-9)

        matrix = client.matrix(meta.map_id, {"sources": [[1, 1], [18, 17]]})
        assert isinstance(matrix, MatrixResponse)
        np.testing.assert_allclose(matrix.distances[0][1], route.distance, rtol=1e-6)
        assert matrix.distances[0][0] == 0.0

        request = PlanRequest.model_validate({
            "map_id": meta.map_id, "robots": [{"id": "r1", "start": [1, 1]}],
            "targets": [{"id": "t1", "location": [18, 17]}, {"id": "t2", "location": [3, 16]}]})
        plan = client.plan(request)
        assert isinstance(plan, PlanResponse)
        assert sorted(plan.routes[0].targets) == ["t1", "t2"]

        seen: list[str] = []
        job = client.wait_job(client.create_job({"kind": "plan", "request": request}),
                              on_progress=lambda view: seen.append(view.status), poll_s=0.05,
                              timeout_s=120)
        assert job.status == "done" and seen[-1] == "done"
        assert isinstance(job.result, PlanResponse)
        assert job.result.routes[0].targets == plan.routes[0].targets
        np.testing.assert_allclose(job.result.summary.total_distance,
                                   plan.summary.total_distance, rtol=1e-9)

        matrix_job = client.wait_job(client.create_job(MatrixJobCreate(
            kind="matrix", map_id=meta.map_id,
            request=MatrixJobRequest.model_validate({"sources": [[1, 1], [18, 17]]}))),
            poll_s=0.05, timeout_s=120)
        assert isinstance(matrix_job.result, MatrixResponse)
        assert matrix_job.result.distances == matrix.distances

        map_job = client.wait_job(client.create_job({"kind": "map", "request": QUICK_START_MAP}),
                                  poll_s=0.05, timeout_s=120)
        assert isinstance(map_job.result, MapMeta) and map_job.result.name == "quarry-north"
        assert client.hillshade(meta.map_id, width=50).startswith(b"\x89PNG\r\n\x1a\n")

        client.delete_map(map_job.result.map_id)
        with pytest.raises(ClientError) as gone:
            client.get_map(map_job.result.map_id)
        assert (gone.value.status, gone.value.code) == (404, "MapNotFound")


def test_errors_carry_the_envelope(server: Server, terrain: dict) -> None:
    with SurfplanClient(server.url) as client:
        meta = client.create_map(terrain)
        with pytest.raises(ClientError) as outside:
            client.route(meta.map_id, {"from": [-5, 1], "to": [3, 3]})
        error: Any = outside.value.error
        assert outside.value.status == 422 and error.code == "OutsideMap"
        assert error.detail["field"] == "from"
        with pytest.raises(ClientError) as missing:
            client.get_job("j_0123456789abcdef")
        assert missing.value.code == "JobNotFound"
        with pytest.raises(ValueError):  # checked by the models before anything is sent
            client.route(meta.map_id, {"from": [0, 0]})
    with SurfplanClient("http://127.0.0.1:9") as nowhere, pytest.raises(ClientError) as down:
        nowhere.get_map("m_000000000000")
    assert down.value.status is None and "cannot reach" in str(down.value)
