"""``/v1/maps``: upload, idempotency, validation, limits, list/get/delete, restarts."""

from __future__ import annotations

import json
import re

import pytest
from fastapi.testclient import TestClient

META_KEYS = {"map_id", "name", "vertices", "faces", "passable_faces", "obstacles", "bounds",
             "created_at"}


def test_upload_answers_metadata(client: TestClient, body) -> None:
    r = client.post("/v1/maps", json=body())
    assert r.status_code == 201, r.text
    meta = r.json()
    assert META_KEYS <= set(meta)
    assert re.fullmatch(r"m_[0-9a-f]{12}", meta["map_id"])
    assert meta["name"] == "wave"
    assert meta["vertices"] >= 400 and meta["faces"] >= 2 * 19 * 19
    assert 0 < meta["passable_faces"] < meta["faces"]  # the rock is impassable
    assert meta["obstacles"] == 1
    assert meta["bounds"]["min"][:2] == [0.0, 0.0]
    assert meta["bounds"]["max"][:2] == [19.0, 19.0]
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", meta["created_at"])


def test_upload_is_idempotent(client: TestClient, body) -> None:
    first = client.post("/v1/maps", json=body())
    second = client.post("/v1/maps", json=body())
    assert (first.status_code, second.status_code) == (201, 200)
    assert first.json() == second.json()
    assert len(client.get("/v1/maps").json()["maps"]) == 1


def test_id_follows_canonical_content(client: TestClient, body) -> None:
    base = body(obstacles=False)
    as_ints = json.loads(json.dumps(base))
    as_ints["heightmap"]["spacing"] = [1, 1]  # 1 == 1.0, scalar == [dx, dy]
    del as_ints["heightmap"]["origin"]  # the default origin
    a = client.post("/v1/maps", json=base).json()["map_id"]
    b = client.post("/v1/maps", json=as_ints)
    assert b.status_code == 200 and b.json()["map_id"] == a
    other = client.post("/v1/maps", json=body(obstacles=False, max_slope_deg=30.0))
    assert other.status_code == 201 and other.json()["map_id"] != a


def test_points_and_mesh_uploads(client: TestClient) -> None:
    points = [[float(x), float(y), 0.1 * x] for x in range(5) for y in range(5)]
    r = client.post("/v1/maps", json={"points": points})
    assert r.status_code == 201, r.text
    assert r.json()["vertices"] == 25 and r.json()["source"] == "points"
    mesh = {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]],
            "faces": [[0, 1, 2], [1, 3, 2]]}
    r = client.post("/v1/maps", json={"name": "quad", "mesh": mesh})
    assert r.status_code == 201, r.text
    assert (r.json()["vertices"], r.json()["faces"]) == (4, 2)


def test_list_get_delete(client: TestClient, map_id: str, error) -> None:
    listed = client.get("/v1/maps").json()["maps"]
    assert [m["map_id"] for m in listed] == [map_id]
    assert client.get(f"/v1/maps/{map_id}").json() == listed[0]
    r = client.delete(f"/v1/maps/{map_id}")
    assert r.status_code == 204 and r.content == b""
    error(client.get(f"/v1/maps/{map_id}"), 404, "MapNotFound")
    error(client.delete(f"/v1/maps/{map_id}"), 404, "MapNotFound")
    error(client.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [2, 2]}),
          404, "MapNotFound")
    assert client.get("/v1/maps").json() == {"maps": []}


@pytest.mark.parametrize("bad_id", ["m_123", "M_0123456789ab", "m_0123456789aX", "...",
                                    "m_0123456789ab%00", "m_0123456789ab.map", "x" * 300])
def test_invalid_ids_are_not_found(client: TestClient, bad_id: str, error) -> None:
    error(client.get(f"/v1/maps/{bad_id}"), 404, "MapNotFound")
    error(client.delete(f"/v1/maps/{bad_id}"), 404, "MapNotFound")
    error(client.post(f"/v1/maps/{bad_id}/matrix", json={"sources": [[1, 1]]}),
          404, "MapNotFound")


@pytest.mark.parametrize(
    "raw",
    [
        '{"heightmap": {"z": [[0, NaN], [0, 0]], "spacing": 1}}',
        '{"heightmap": {"z": [[0, 1e999], [0, 0]], "spacing": 1}}',
        '{"heightmap": {"z": [[0, -Infinity], [0, 0]], "spacing": 1}}',
        '{"heightmap": {"z": [[0, "1"], [0, 0]], "spacing": 1}}',
        '{"heightmap": {"z": [[0, 1], [0]], "spacing": 1}}',
        '{"heightmap": {"z": [[0, 1], [0, 0]], "spacing": 0}}',
        '{"heightmap": {"z": [[0, 1], [0, 0]], "spacing": 1}, "points": [[0,0,0],[1,0,0],[0,1,0]]}',
        '{"name": "nothing"}',
        '{"heightmap": {"z": [[0, 1], [0, 0]], "spacing": 1}, "colour": "red"}',
        '{"mesh": {"vertices": [[0,0,0],[1,0,0],[0,1,0]], "faces": [[0,1,-2]]}}',
        '{"points": [[0,0],[1,0],[0,1]]}',
        '{"heightmap": {"z": [[0, 1], [0, 0]], "spacing": 1}, "max_slope_deg": 120}',
        '{"heightmap": {"z": [[0, 1], [0, 0]], "spacing": 1},'
        ' "obstacles": [{"id": "a", "polygon": [[0,0],[1,0],[1,1]]},'
        ' {"id": "a", "polygon": [[0,0],[1,0],[1,1]]}]}',
        '{"heightmap": ',
        '[]',
    ],
)
def test_invalid_uploads(client: TestClient, raw: str, error) -> None:
    r = client.post("/v1/maps", content=raw, headers={"content-type": "application/json"})
    body = error(r, 422, "InvalidInput")
    assert isinstance(body["detail"], list) and body["detail"][0]["loc"][0] == "body"
    assert client.get("/v1/maps").json() == {"maps": []}  # nothing stored


@pytest.mark.parametrize(
    "geometry",
    [
        {"mesh": {"vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "faces": [[0, 1, 2]]}},
        {"mesh": {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 7]]}},
        {"points": [[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 0]]},
        {"heightmap": {"z": [[0, 0, 0], [0, 0, 0], [0, 0, 0]], "spacing": 1},
         "obstacles": [{"polygon": [[0.2, 0.2], [1.8, 1.8], [1.8, 0.2], [0.2, 1.8]]}]},
    ],
    ids=["degenerate-face", "index-out-of-range", "collinear-points", "bow-tie-obstacle"],
)
def test_bad_geometry_is_invalid_input(client: TestClient, geometry: dict, error) -> None:
    error(client.post("/v1/maps", json=geometry), 422, "InvalidInput")
    assert client.get("/v1/maps").json() == {"maps": []}


def test_map_vertex_limit(make_app, body, error) -> None:
    with TestClient(make_app(max_map_vertices=100)) as c:
        r = c.post("/v1/maps", json=body())
        detail = error(r, 413, "TooBig")["detail"]
        assert detail["limit"] == "max_map_vertices" and detail["max"] == 100
        small = {"heightmap": {"z": [[0, 0, 0]] * 3, "spacing": 1.0}}
        assert c.post("/v1/maps", json=small).status_code == 201


def test_maps_survive_a_restart(make_app, body) -> None:
    with TestClient(make_app()) as c:
        meta = c.post("/v1/maps", json=body()).json()
        route = c.post(f"/v1/maps/{meta['map_id']}/route", json={"from": [1, 1], "to": [18, 17]})
        assert route.status_code == 200
    with TestClient(make_app()) as c:  # a new process on the same data directory
        assert c.get("/v1/maps").json() == {"maps": [meta]}
        again = c.post(f"/v1/maps/{meta['map_id']}/route", json={"from": [1, 1], "to": [18, 17]})
        assert again.json() == route.json()
        assert c.post("/v1/maps", json=body()).status_code == 200
