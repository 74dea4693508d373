"""The error envelope for every kind of failure, the body limit, content type, API key."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient


def test_routing_errors_use_the_envelope(client: TestClient, error) -> None:
    error(client.get("/nope"), 404, "NotFound")
    error(client.get("/v1/maps/m_0123456789ab/route"), 405, "MethodNotAllowed")
    r = client.put("/v1/maps")
    error(r, 405, "MethodNotAllowed")
    assert "allow" in r.headers


@pytest.mark.parametrize("path", ["/v1/maps", "/v1/maps/m_0123456789ab/route", "/v1/plan"])
def test_malformed_json(client: TestClient, path: str, error) -> None:
    r = client.post(path, content=b'{"from": [1, 2],', headers={"content-type": "application/json"})
    body = error(r, 422, "InvalidInput")
    assert body["detail"][0]["type"] == "json_invalid"


@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded",
                                          "multipart/form-data; boundary=x"])
def test_non_json_content_type(client: TestClient, map_id: str, content_type, error) -> None:
    headers = {} if content_type is None else {"content-type": content_type}
    for path in ("/v1/maps", f"/v1/maps/{map_id}/route"):
        r = client.post(path, content=b'{"from": [1, 1], "to": [2, 2]}', headers=headers)
        body = error(r, 422, "InvalidInput")
        assert "Content-Type" in body["message"]
    ok = client.post(f"/v1/maps/{map_id}/route", content=b'{"from": [1, 1], "to": [2, 2]}',
                     headers={"content-type": "application/json; charset=utf-8"})
    assert ok.status_code == 200


def test_uncaught_exception_is_a_500_envelope(make_app, error, caplog) -> None:
    app = make_app()

    @app.get("/boom")
    async def boom() -> None:
        raise RuntimeError("secret internals")

    with TestClient(app, raise_server_exceptions=False) as c, caplog.at_level(logging.ERROR):
        r = c.get("/boom")
        body = error(r, 500, "InternalError")
        assert "secret" not in r.text and "Traceback" not in r.text
        assert body["detail"] is None
        assert any("secret internals" in (rec.exc_text or str(rec.exc_info))
                   for rec in caplog.records if rec.levelno >= logging.ERROR)
        assert c.get("/healthz").status_code == 200  # still serving


def test_declared_body_too_large(make_app, body, error) -> None:
    with TestClient(make_app(max_body_bytes=1000)) as c:
        r = c.post("/v1/maps", json=body())  # about 7 kB
        assert error(r, 413, "TooBig")["detail"] == {"limit_bytes": 1000}
        assert c.get("/v1/maps").json() == {"maps": []}
        small = c.post("/v1/maps", json={"heightmap": {"z": [[0, 0], [0, 1]], "spacing": 1}})
        assert small.status_code == 201


def test_streamed_body_too_large(make_app, body, error) -> None:
    """A chunked body without Content-Length is counted while it streams."""
    import json

    payload = json.dumps(body()).encode()

    def chunks() -> Iterator[bytes]:
        for i in range(0, len(payload), 512):
            yield payload[i:i + 512]

    with TestClient(make_app(max_body_bytes=2000)) as c:
        r = c.post("/v1/maps", content=chunks(), headers={"content-type": "application/json"})
        assert "content-length" not in r.request.headers
        error(r, 413, "TooBig")
        r = c.post("/v1/plan", content=chunks(), headers={"content-type": "application/json"})
        error(r, 413, "TooBig")
        assert c.get("/v1/maps").json() == {"maps": []}


def test_bad_content_length(client: TestClient, error) -> None:
    r = client.post("/v1/maps", content=b"{}", headers={"content-type": "application/json",
                                                         "content-length": "many"})
    error(r, 400, "InvalidInput")


class TestApiKey:
    KEY = "s3cret-key"

    @pytest.fixture
    def secured(self, make_app) -> Iterator[TestClient]:
        with TestClient(make_app(api_key=self.KEY)) as c:
            yield c

    def test_v1_needs_the_key(self, secured: TestClient, body, error) -> None:
        error(secured.get("/v1/maps"), 401, "Unauthorized")
        error(secured.get("/v1/maps", headers={"X-API-Key": "wrong"}), 401, "Unauthorized")
        error(secured.get("/v1/maps", headers={"X-API-Key": ""}), 401, "Unauthorized")
        error(secured.post("/v1/maps", json=body()), 401, "Unauthorized")
        error(secured.post("/v1/plan", json={}), 401, "Unauthorized")
        error(secured.get("/v1/nothing-here"), 401, "Unauthorized")  # no route probing
        assert secured.get("/v1/maps").status_code == 401

    def test_right_key_passes(self, secured: TestClient, body) -> None:
        h = {"X-API-Key": self.KEY}
        r = secured.post("/v1/maps", json=body(), headers=h)
        assert r.status_code == 201
        assert secured.get("/v1/maps", headers=h).json()["maps"][0]["map_id"] == r.json()["map_id"]

    def test_key_checked_before_the_body_is_read(self, make_app, body, error) -> None:
        with TestClient(make_app(api_key=self.KEY, max_body_bytes=100)) as c:
            error(c.post("/v1/maps", json=body()), 401, "Unauthorized")

    @pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics", "/docs", "/openapi.json"])
    def test_operations_stay_open(self, secured: TestClient, path: str) -> None:
        assert secured.get(path).status_code == 200

    def test_docs_declare_the_scheme(self, secured: TestClient) -> None:
        schema = secured.get("/openapi.json").json()
        schemes = schema["components"]["securitySchemes"]
        assert any(s.get("name") == "X-API-Key" for s in schemes.values())
