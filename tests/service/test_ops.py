"""Health, readiness, metrics, request logs, docs and OpenAPI."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from fastapi.testclient import TestClient

from service.logs import JsonFormatter


def test_health_and_readiness(client: TestClient, map_id: str) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready", "maps": 1}


def test_not_ready_when_the_store_is_unusable(make_app, tmp_path: Path, error) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the data directory should be")
    with TestClient(make_app(data_dir=blocker / "data")) as c:
        assert c.get("/healthz").status_code == 200
        error(c.get("/readyz"), 503, "NotReady")


def test_metrics(client: TestClient, map_id: str) -> None:
    route = {"from": [1, 1], "to": [18, 17]}
    for _ in range(3):
        assert client.post(f"/v1/maps/{map_id}/route", json=route).status_code == 200
    client.get("/v1/maps/m_0123456789ab")
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert re.search(r'surfplan_http_requests_total\{method="POST",'
                     r'route="/v1/maps/\{map_id\}/route",status="200"\} 3\.0', text), text
    assert re.search(r'surfplan_http_requests_total\{method="GET",route="/v1/maps/\{map_id\}",'
                     r'status="404"\} 1\.0', text)
    assert re.search(r'surfplan_http_request_duration_seconds_count\{method="POST",'
                     r'route="/v1/maps/\{map_id\}/route"\} 3\.0', text)
    assert "surfplan_solver_cache_misses_total 1.0" in text
    assert "surfplan_solver_cache_hits_total 3.0" in text  # the upload prepared it
    assert "surfplan_maps 1.0" in text
    assert "surfplan_solver_cache_entries 1.0" in text


def test_unmatched_paths_share_one_label(client: TestClient) -> None:
    for i in range(3):
        client.get(f"/random-{i}")
    assert 'route="<unmatched>",status="404"} 3.0' in client.get("/metrics").text


def test_solver_cache_is_bounded(make_app, body) -> None:
    with TestClient(make_app(solver_cache_size=1)) as c:
        a = c.post("/v1/maps", json=body("a")).json()["map_id"]
        b = c.post("/v1/maps", json=body("b", obstacles=False)).json()["map_id"]
        route = {"from": [1, 1], "to": [3, 3]}
        for mid in (a, b, a):
            assert c.post(f"/v1/maps/{mid}/route", json=route).status_code == 200
        text = c.get("/metrics").text
        # each upload also prepares its map in the background: at least the three
        # alternating routes miss, whatever the order
        misses = re.search(r"^surfplan_solver_cache_misses_total (\S+)$", text, re.M)
        assert misses is not None and float(misses.group(1)) >= 3.0
        assert "surfplan_solver_cache_entries 1.0" in text


def test_one_json_log_line_per_request(client: TestClient, caplog) -> None:
    with caplog.at_level(logging.INFO, logger="surfplan.request"):
        client.get("/v1/maps/m_0123456789ab")
    records = [r for r in caplog.records if r.name == "surfplan.request"]
    assert len(records) == 1
    line = json.loads(JsonFormatter().format(records[0]))
    assert line["method"] == "GET" and line["path"] == "/v1/maps/{map_id}"
    assert line["status"] == 404 and line["duration_ms"] >= 0


def test_docs_and_openapi(client: TestClient) -> None:
    docs = client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    expected = {"/v1/maps": {"get", "post"}, "/v1/maps/{map_id}": {"get", "delete"},
                "/v1/maps/{map_id}/route": {"post"}, "/v1/maps/{map_id}/matrix": {"post"},
                "/v1/plan": {"post"}, "/healthz": {"get"}, "/readyz": {"get"},
                "/metrics": {"get"}}
    for path, methods in expected.items():
        assert methods <= set(paths[path]), path
        for method in methods:
            assert paths[path][method].get("description") or paths[path][method].get("summary")
    components = schema["components"]["schemas"]
    assert paths["/v1/maps"]["post"]["requestBody"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/MapCreate"}
    assert {"heightmap", "points", "mesh", "obstacles", "max_slope_deg"} <= set(
        components["MapCreate"]["properties"])
    assert "from" in components["RouteRequest"]["properties"]
    for name in ("RouteRequest", "MatrixRequest", "PlanRequest", "MapMeta"):
        for prop in components[name]["properties"].values():
            assert "description" in prop or "$ref" in prop or "examples" in prop or "enum" in prop \
                or "anyOf" in prop or "type" in prop
    assert paths["/v1/maps/{map_id}/route"]["post"]["responses"]["422"]["content"][
        "application/json"]["schema"] == {"$ref": "#/components/schemas/ErrorBody"}


def test_cors_is_off_by_default_and_configurable(make_app) -> None:
    with TestClient(make_app()) as c:
        r = c.get("/healthz", headers={"Origin": "https://ui.example"})
        assert "access-control-allow-origin" not in r.headers
    with TestClient(make_app(cors_origins=["https://ui.example"])) as c:
        r = c.options("/v1/maps", headers={"Origin": "https://ui.example",
                                           "Access-Control-Request-Method": "POST"})
        assert r.headers["access-control-allow-origin"] == "https://ui.example"
