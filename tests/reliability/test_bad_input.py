"""A catalogue of bad requests: each is refused with the contract's envelope, changes
nothing in the store and leaves the service serving."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rel_helpers import GOOD_ROUTE, heights, terrain, tree

from service.app import create_app
from service.core.settings import Settings

MAX_BODY = 20_000
MAX_CELLS = 50
MAX_TIME_MS = 10_000
MID = "{mid}"  # replaced by the pre-uploaded map id
JSON = {"content-type": "application/json"}
INVALID = (400, 422)


@dataclass
class Case:
    name: str
    method: str
    path: str
    body: Any = None  # a dict/list is sent as JSON, a str/bytes as raw content
    status: tuple[int, ...] = INVALID
    codes: tuple[str, ...] = ("InvalidInput",)
    headers: dict[str, str] = field(default_factory=lambda: dict(JSON))


def hm(z: Any, spacing: Any = 1.0, **extra: Any) -> dict[str, Any]:
    return {"name": "bad", "heightmap": {"z": z, "spacing": spacing}, **extra}


def mesh(vertices: list[list[float]], faces: list[list[int]]) -> dict[str, Any]:
    return {"name": "bad", "mesh": {"vertices": vertices, "faces": faces}}


def raw_map(z_text: str) -> str:
    return ('{"name": "bad", "heightmap": {"z": [[0, 1, 2], [1, ' + z_text
            + ', 1], [2, 1, 0]], "spacing": 1}}')


def plan(**over: Any) -> dict[str, Any]:
    body: dict[str, Any] = {"map_id": MID, "robots": [{"id": "r1", "start": [1, 1]}],
                            "targets": [{"id": "t1", "location": [10, 10]}],
                            "time_limit_ms": 1000}
    body.update(over)
    return body


SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
GRID = heights(4)
ROUTE = f"/v1/maps/{MID}/route"
MATRIX = f"/v1/maps/{MID}/matrix"
NOT_FOUND = (404,)
NF_CODES = ("MapNotFound", "NotFound")

CASES = [
    # --- POST /v1/maps --------------------------------------------------------------
    Case("malformed-json", "POST", "/v1/maps", '{"name": "x", "heightmap": {'),
    Case("empty-body", "POST", "/v1/maps", ""),
    Case("nan-token", "POST", "/v1/maps", raw_map("NaN")),
    Case("infinity-token", "POST", "/v1/maps", raw_map("Infinity")),
    Case("minus-infinity-token", "POST", "/v1/maps", raw_map("-Infinity")),
    Case("huge-literal-1e999", "POST", "/v1/maps", raw_map("1e999")),
    Case("body-is-array", "POST", "/v1/maps", [1, 2, 3]),
    Case("z-is-string", "POST", "/v1/maps", hm("flat")),
    Case("z-has-strings", "POST", "/v1/maps", hm([["0", "1"], ["1", "0"]])),
    Case("z-has-bools", "POST", "/v1/maps", hm([[True, False], [False, True]])),
    Case("ragged-grid", "POST", "/v1/maps", hm([[0, 1, 2], [1, 2], [2, 1, 0]])),
    Case("grid-1x1", "POST", "/v1/maps", hm([[0.5]])),
    Case("grid-empty", "POST", "/v1/maps", hm([])),
    Case("spacing-zero", "POST", "/v1/maps", hm(GRID, 0.0)),
    Case("spacing-negative", "POST", "/v1/maps", hm(GRID, -1.0)),
    Case("spacing-pair-zero", "POST", "/v1/maps", hm(GRID, [1.0, 0.0])),
    Case("spacing-string", "POST", "/v1/maps", hm(GRID, "1")),
    Case("no-source", "POST", "/v1/maps", {"name": "nothing"}),
    Case("two-sources", "POST", "/v1/maps",
         {**hm(GRID), "points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}),
    Case("unknown-field", "POST", "/v1/maps", hm(GRID, colour="red")),
    Case("face-index-out-of-range", "POST", "/v1/maps", mesh(SQUARE, [[0, 1, 2], [0, 2, 9]])),
    Case("face-index-negative", "POST", "/v1/maps", mesh(SQUARE, [[0, 1, 2], [0, 2, -1]])),
    Case("face-repeated-index", "POST", "/v1/maps", mesh(SQUARE, [[0, 1, 2], [0, 0, 3]])),
    Case("face-wrong-arity", "POST", "/v1/maps", mesh(SQUARE, [[0, 1, 2, 3]])),
    Case("face-zero-area", "POST", "/v1/maps",
         mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 1, 3]])),
    Case("non-manifold-edge", "POST", "/v1/maps",
         mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [1, 1, 1]],
              [[0, 1, 2], [1, 0, 3], [0, 1, 4]])),
    Case("points-collinear", "POST", "/v1/maps",
         {"name": "bad", "points": [[0, 0, 0], [1, 1, 0], [2, 2, 1], [3, 3, 0]]}),
    Case("points-too-few", "POST", "/v1/maps", {"name": "bad", "points": [[0, 0, 0], [1, 0, 0]]}),
    Case("points-2d", "POST", "/v1/maps",
         {"name": "bad", "points": [[0, 0], [1, 0], [0, 1]]}),
    Case("obstacle-self-intersecting", "POST", "/v1/maps",
         {**terrain("bow"), "obstacles": [{"polygon": [[2, 2], [6, 6], [6, 2], [2, 6]]}]}),
    Case("obstacle-two-points", "POST", "/v1/maps",
         {**terrain("two"), "obstacles": [{"polygon": [[2, 2], [6, 6]]}]}),
    Case("obstacle-nan-token", "POST", "/v1/maps",
         json.dumps(terrain("nanrock")).replace('[4.0, 4.0]', '[NaN, 4.0]')),
    Case("max-slope-zero", "POST", "/v1/maps", hm(GRID, max_slope_deg=0)),
    Case("max-slope-over-90", "POST", "/v1/maps", hm(GRID, max_slope_deg=91)),
    Case("max-slope-negative", "POST", "/v1/maps", hm(GRID, max_slope_deg=-10)),
    Case("max-slope-string", "POST", "/v1/maps", hm(GRID, max_slope_deg="steep")),
    Case("content-type-text", "POST", "/v1/maps", json.dumps(hm(GRID)),
         headers={"content-type": "text/plain"}),
    Case("content-type-form", "POST", "/v1/maps", "a=1&b=2",
         headers={"content-type": "application/x-www-form-urlencoded"}),
    Case("oversized-body", "POST", "/v1/maps", terrain("huge", size=60),
         status=(413,), codes=("TooBig",)),
    # --- route ------------------------------------------------------------------------
    Case("route-from-outside", "POST", ROUTE, {"from": [-5, 1], "to": [2, 2]},
         status=(422,), codes=("OutsideMap",)),
    Case("route-to-far-outside", "POST", ROUTE, {"from": [1, 1], "to": [1e6, 2]},
         status=(422,), codes=("OutsideMap",)),
    Case("route-to-in-obstacle", "POST", ROUTE, {"from": [1, 1], "to": [5.5, 5.5]},
         status=(422,), codes=("InObstacle",)),
    Case("route-unknown-method", "POST", ROUTE, {**GOOD_ROUTE, "method": "teleport"}),
    Case("route-one-coordinate", "POST", ROUTE, {"from": [1], "to": [2, 2]}),
    Case("route-four-coordinates", "POST", ROUTE, {"from": [1, 1, 1, 1], "to": [2, 2]}),
    Case("route-missing-to", "POST", ROUTE, {"from": [1, 1]}),
    Case("route-point-string", "POST", ROUTE, {"from": "1,1", "to": [2, 2]}),
    Case("route-nan-token", "POST", ROUTE, '{"from": [NaN, 1], "to": [2, 2]}'),
    Case("route-huge-literal", "POST", ROUTE, '{"from": [1e999, 1], "to": [2, 2]}'),
    Case("route-wrong-content-type", "POST", ROUTE, json.dumps(GOOD_ROUTE),
         headers={"content-type": "text/plain"}),
    Case("route-unknown-map", "POST", "/v1/maps/m_000000000000/route", GOOD_ROUTE,
         status=NOT_FOUND, codes=("MapNotFound",)),
    Case("route-traversal-encoded", "POST", "/v1/maps/..%2F..%2Fetc/route", GOOD_ROUTE,
         status=NOT_FOUND, codes=NF_CODES),
    Case("route-traversal-dots", "POST", "/v1/maps/%2e%2e/route", GOOD_ROUTE,
         status=NOT_FOUND, codes=NF_CODES),
    # --- matrix -----------------------------------------------------------------------
    Case("matrix-empty-sources", "POST", MATRIX, {"sources": []}),
    Case("matrix-sources-not-list", "POST", MATRIX, {"sources": 3}),
    Case("matrix-oversized", "POST", MATRIX,
         {"sources": [[1 + i * 0.1, 1] for i in range(10)]}, status=(413,), codes=("TooBig",)),
    Case("matrix-source-outside", "POST", MATRIX, {"sources": [[1, 1], [20, 20]]},
         status=(422,), codes=("OutsideMap",)),
    Case("matrix-destination-in-obstacle", "POST", MATRIX,
         {"sources": [[1, 1]], "destinations": [[5, 5]]}, status=(422,), codes=("InObstacle",)),
    Case("matrix-unknown-method", "POST", MATRIX, {"sources": [[1, 1]], "method": "astar"}),
    Case("matrix-infinity-token", "POST", MATRIX, '{"sources": [[1, Infinity]]}'),
    # --- plan -------------------------------------------------------------------------
    Case("plan-empty-robots", "POST", "/v1/plan", plan(robots=[])),
    Case("plan-duplicate-robot-ids", "POST", "/v1/plan",
         plan(robots=[{"id": "r", "start": [1, 1]}, {"id": "r", "start": [2, 2]}])),
    Case("plan-duplicate-target-ids", "POST", "/v1/plan",
         plan(targets=[{"id": "t", "location": [2, 2]}, {"id": "t", "location": [3, 3]}])),
    Case("plan-speed-zero", "POST", "/v1/plan",
         plan(robots=[{"id": "r1", "start": [1, 1], "speed": 0}])),
    Case("plan-speed-negative", "POST", "/v1/plan",
         plan(robots=[{"id": "r1", "start": [1, 1], "speed": -2}])),
    Case("plan-time-limit-negative", "POST", "/v1/plan", plan(time_limit_ms=-5)),
    Case("plan-time-limit-zero", "POST", "/v1/plan", plan(time_limit_ms=0)),
    Case("plan-time-limit-over-max", "POST", "/v1/plan", plan(time_limit_ms=MAX_TIME_MS * 10),
         status=(413,), codes=("TooBig",)),
    Case("plan-unknown-objective", "POST", "/v1/plan", plan(objective="fastest")),
    Case("plan-unknown-method", "POST", "/v1/plan", plan(method="magic")),
    Case("plan-max-targets-negative", "POST", "/v1/plan",
         plan(robots=[{"id": "r1", "start": [1, 1], "max_targets": -1}])),
    Case("plan-service-time-negative", "POST", "/v1/plan",
         plan(targets=[{"id": "t1", "location": [2, 2], "service_time": -1}])),
    Case("plan-robot-start-outside", "POST", "/v1/plan",
         plan(robots=[{"id": "r1", "start": [50, 1]}]), status=(422,), codes=("OutsideMap",)),
    Case("plan-robot-start-in-obstacle", "POST", "/v1/plan",
         plan(robots=[{"id": "r1", "start": [5, 6]}]), status=(422,), codes=("InObstacle",)),
    Case("plan-unknown-map", "POST", "/v1/plan", plan(map_id="m_ffffffffffff"),
         status=NOT_FOUND, codes=("MapNotFound",)),
    Case("plan-map-id-traversal", "POST", "/v1/plan", plan(map_id="../etc/passwd"),
         status=NOT_FOUND, codes=("MapNotFound",)),
    Case("plan-robots-not-list", "POST", "/v1/plan", plan(robots={"id": "r1"})),
    Case("plan-wrong-content-type", "POST", "/v1/plan", json.dumps(plan()),
         headers={"content-type": "text/plain"}),
    # --- map resource -----------------------------------------------------------------
    Case("get-traversal-encoded", "GET", "/v1/maps/..%2F..%2Fetc%2Fpasswd",
         status=NOT_FOUND, codes=NF_CODES),
    Case("get-traversal-dotted", "GET", "/v1/maps/%2e%2e%2fetc", status=NOT_FOUND, codes=NF_CODES),
    Case("get-bad-id", "GET", "/v1/maps/m_..etc", status=NOT_FOUND, codes=NF_CODES),
    Case("delete-traversal", "DELETE", "/v1/maps/..%2Fmaps", status=NOT_FOUND, codes=NF_CODES),
    Case("delete-unknown", "DELETE", "/v1/maps/m_123456789abc", status=NOT_FOUND,
         codes=("MapNotFound",)),
]

assert len(CASES) >= 40


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, str, Path]]:
    data = tmp_path_factory.mktemp("bad") / "data"
    app = create_app(Settings(data_dir=data, workers=2, max_body_bytes=MAX_BODY,
                              max_matrix_cells=MAX_CELLS, max_time_limit_ms=MAX_TIME_MS))
    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.post("/v1/maps", json=terrain())
        assert r.status_code == 201, r.text
        yield c, r.json()["map_id"], data
    app.state.services.pool.shutdown()


def _send(c: TestClient, case: Case, mid: str) -> Any:
    path = case.path.replace(MID, mid)
    kwargs: dict[str, Any] = {"headers": case.headers}
    if isinstance(case.body, (dict, list)):
        text = json.dumps(case.body).replace(MID, mid)
        kwargs["content"] = text.encode()
    elif case.body is not None:
        kwargs["content"] = case.body.replace(MID, mid).encode()
    return c.request(case.method, path, **kwargs)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_request_is_refused_cleanly(env: tuple[TestClient, str, Path], case: Case) -> None:
    c, mid, data = env
    maps_before = c.get("/v1/maps").json()
    files_before = tree(data)

    r = _send(c, case, mid)

    assert r.status_code in case.status, f"{r.status_code} {r.text[:300]}"
    assert r.headers["content-type"].startswith("application/json"), r.headers
    body = r.json()
    assert isinstance(body, dict) and {"code", "message"} <= set(body), body
    assert body["code"] in case.codes, body
    assert isinstance(body["message"], str) and body["message"]

    assert c.get("/v1/maps").json() == maps_before
    assert tree(data) == files_before
    assert c.get("/healthz").status_code == 200
    ok = c.post(f"/v1/maps/{mid}/route", json=GOOD_ROUTE)
    assert ok.status_code == 200, ok.text
    assert ok.json()["distance"] > 0
