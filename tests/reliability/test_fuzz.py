"""Schemathesis against the app's own OpenAPI schema: never a 5xx, every 4xx an envelope."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from rel_helpers import terrain

from service.app import create_app
from service.core.settings import Settings

_DATA = Path(tempfile.mkdtemp(prefix="surfplan-fuzz-")) / "data"
APP = create_app(Settings(data_dir=_DATA, workers=2, max_body_bytes=200_000,
                          max_matrix_cells=400, max_plan_robots=5, max_plan_targets=20,
                          max_time_limit_ms=500, compute_timeout_s=20))
# No ``with``: the lifespan's shutdown stops the worker pool, and the app is reused below.
_r = TestClient(APP).post("/v1/maps", json=terrain("fuzz"))
assert _r.status_code == 201, _r.text
MAP_ID = _r.json()["map_id"]



async def asgi(scope: dict[str, Any], receive: Any, send: Any) -> None:
    """``APP`` with its lifespan run by nobody: schemathesis opens a TestClient (start-up
    and shutdown) per call, and the app's shutdown stops its worker pool for good."""
    if scope["type"] == "lifespan":
        while True:
            message = await receive()
            kind = message["type"].rsplit(".", 1)[-1]
            await send({"type": f"{message['type']}.complete"})
            if kind == "shutdown":
                return
    else:
        await APP(scope, receive, send)


schema = schemathesis.openapi.from_asgi("/openapi.json", asgi)


@schema.parametrize()
@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
def test_no_server_errors_and_envelopes(case: schemathesis.Case) -> None:
    params = case.path_parameters or {}
    if "map_id" in params and len(repr(case.body)) % 2 == 0:
        params["map_id"] = MAP_ID  # exercise the real map half of the time
    if isinstance(case.body, dict) and "map_id" in case.body and len(repr(case.body)) % 3 == 0:
        case.body["map_id"] = MAP_ID
    response = case.call()
    where = f"{case.method} {case.formatted_path} body={str(case.body)[:300]}"
    # 503 Timeout is the contract's answer to an exhausted time bound; anything else >= 500
    # is a server error.
    assert response.status_code < 500 or (
        response.status_code == 503 and json.loads(response.text).get("code") == "Timeout"
    ), f"{where} -> {response.status_code} {response.text[:300]}"
    if response.status_code >= 400:
        assert response.headers.get("content-type", [""])[0].startswith("application/json") \
            if isinstance(response.headers.get("content-type"), list) \
            else str(response.headers.get("content-type", "")).startswith("application/json"), where
        body = json.loads(response.text)
        assert isinstance(body, dict), where
        assert isinstance(body.get("code"), str) and body["code"], f"{where}: {body}"
        assert isinstance(body.get("message"), str) and body["message"], f"{where}: {body}"
