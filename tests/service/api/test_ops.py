"""Health, readiness, metrics, request logs, docs and OpenAPI."""

from __future__ import annotations

import dataclasses
import json
import logging
import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.compute.kernels import KernelGate
from service.core.logs import JsonFormatter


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
                "/metrics": {"get"}, "/v1/maps/import": {"post"}}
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


def test_import_is_a_documented_form(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    body = schema["paths"]["/v1/maps/import"]["post"]["requestBody"]["content"]
    ref = body["multipart/form-data"]["schema"]["$ref"].split("/")[-1]
    form = schema["components"]["schemas"][ref]
    assert form["required"] == ["file"] and {"file", "options"} == set(form["properties"])


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_every_asset_from_the_service(client: TestClient, page: str) -> None:
    html = client.get(page)
    assert html.status_code == 200
    urls = re.findall(r"""(?:src|href|spec-url)\s*=\s*["']([^"']+)["']""", html.text)
    urls += re.findall(r"""url\s*:\s*["']([^"']+)["']""", html.text)
    assert urls and "/openapi.json" in urls
    assets = [u for u in urls if u != "/openapi.json"]
    assert len(assets) >= 2  # script (and style) plus favicon
    for url in urls:
        assert url.startswith("/") and not url.startswith("//"), url  # nothing off-site
        assert client.get(url).status_code == 200, url
    assert "http://" not in html.text and "https://" not in html.text
    if page == "/docs":
        assert '"validatorUrl": null' in html.text  # no online validator badge


def test_docs_assets_come_from_the_pinned_package(client: TestClient) -> None:
    from importlib.metadata import version
    from pathlib import Path as P

    import fastapi_offline

    assert version("fastapi-offline") == "1.7.7"
    static = P(fastapi_offline.__file__).parent / "static"
    served = client.get("/static-offline-docs/swagger-ui-bundle.js")
    assert served.content == (static / "swagger-ui-bundle.js").read_bytes()


def test_computations_wait_for_the_kernels(make_app, body, error) -> None:
    """Until the path kernels are ready: /readyz 503 NotReady, a route 503 Timeout with
    Retry-After once its time bound passes; uploads and reads go on; then it answers."""
    app = make_app(compute_timeout_s=0.3)
    gate = KernelGate(ready=False)  # not started: not ready until it is marked
    app.state.services = dataclasses.replace(app.state.services, kernels=gate)
    app.state.services.pool.kernels = gate
    with TestClient(app) as c:
        assert c.get("/healthz").status_code == 200
        ready = error(c.get("/readyz"), 503, "NotReady")
        assert ready["detail"] == {"reason": "kernels"} and "kernels" in ready["message"]
        map_id = c.post("/v1/maps", json=body()).json()["map_id"]
        assert c.get(f"/v1/maps/{map_id}").status_code == 200
        early = c.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [18, 17]})
        waited = error(early, 503, "Timeout")
        assert waited["detail"]["reason"] == "not_ready" and early.headers["Retry-After"]
        plan = {"map_id": map_id, "robots": [{"id": "r", "start": [1, 1]}],
                "targets": [{"id": "t", "location": [18, 17]}], "time_limit_ms": 1}
        error(c.post("/v1/plan", json=plan), 503, "Timeout")
        gate.mark_ready()
        assert c.get("/readyz").status_code == 200
        late = c.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [18, 17]})
        assert late.status_code == 200, late.text


def test_a_waiting_computation_goes_on_when_the_kernels_are_ready(make_app, body) -> None:
    import threading

    app = make_app(compute_timeout_s=60)
    gate = KernelGate(ready=False)
    app.state.services = dataclasses.replace(app.state.services, kernels=gate)
    app.state.services.pool.kernels = gate
    with TestClient(app) as c:
        map_id = c.post("/v1/maps", json=body()).json()["map_id"]
        threading.Timer(0.5, gate.mark_ready).start()
        r = c.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [18, 17]})
        assert r.status_code == 200 and gate.ready, r.text
