"""``/route`` and ``/matrix`` on a real stored map."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

METHODS = ["extended", "dijkstra"]


def polyline_length(coords: list[list[float]]) -> float:
    pts = np.asarray(coords)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


@pytest.mark.parametrize("method", METHODS)
def test_route_geometry_is_consistent(client: TestClient, map_id: str, method: str) -> None:
    r = client.post(f"/v1/maps/{map_id}/route",
                    json={"from": [1.0, 1.0], "to": [18.0, 17.0, 99.0], "method": method})
    assert r.status_code == 200, r.text
    route = r.json()
    assert route["method"] == method
    coords = route["geometry"]["coordinates"]
    assert route["geometry"]["type"] == "LineString"
    assert coords[0] == route["from"] and coords[-1] == route["to"]
    assert route["from"][:2] == [1.0, 1.0] and route["to"][:2] == [18.0, 17.0]
    assert route["to"][2] != 99.0  # z is dropped onto the surface
    assert_allclose(polyline_length(coords), route["distance"], rtol=1e-9)
    straight = np.linalg.norm(np.subtract(route["to"], route["from"]))
    assert route["distance"] >= straight - 1e-9


def test_extended_is_not_longer_than_dijkstra(client: TestClient, map_id: str) -> None:
    d = {m: client.post(f"/v1/maps/{map_id}/route",
                        json={"from": [1, 2], "to": [17, 18], "method": m}).json()["distance"]
         for m in METHODS}
    assert d["extended"] <= d["dijkstra"] + 1e-9


@pytest.mark.parametrize(
    ("points", "code", "field"),
    [
        ({"from": [-3.0, 4.0], "to": [5, 5]}, "OutsideMap", "from"),
        ({"from": [3.0, 4.0], "to": [9.5, 9.5]}, "InObstacle", "to"),
    ],
)
def test_route_point_errors(client: TestClient, map_id: str, points, code, field, error) -> None:
    body = error(client.post(f"/v1/maps/{map_id}/route", json=points), 422, code)
    assert body["detail"]["field"] == field


@pytest.mark.parametrize("to", [[19.0, 19.0], [19.0, 5.5], [8.0, 9.5]],
                         ids=["map-corner", "map-rim", "rock-rim"])
def test_points_on_a_rim_are_inside(client: TestClient, map_id: str, to: list[float]) -> None:
    r = client.post(f"/v1/maps/{map_id}/route", json={"from": [0, 0], "to": to})
    assert r.status_code == 200, r.text


def test_unreachable(client: TestClient, error) -> None:
    # Two triangles that share no edge: no passable path joins them.
    mesh = {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [4, 0, 0], [3, 1, 0]],
            "faces": [[0, 1, 2], [3, 4, 5]]}
    r = client.post("/v1/maps", json={"mesh": mesh})
    assert r.status_code == 201, r.text
    mid = r.json()["map_id"]
    error(client.post(f"/v1/maps/{mid}/route", json={"from": [0.2, 0.2], "to": [3.2, 0.2]}),
          422, "Unreachable")
    m = client.post(f"/v1/maps/{mid}/matrix", json={"sources": [[0.2, 0.2], [3.2, 0.2]]})
    assert m.status_code == 200, m.text
    dist = m.json()["distances"]
    assert dist[0][1] is None and dist[1][0] is None
    assert dist[0][0] == 0.0 and dist[1][1] == 0.0


@pytest.mark.parametrize("method", METHODS)
def test_matrix_matches_routes(client: TestClient, map_id: str, method: str) -> None:
    sources = [[1.0, 1.0], [2.0, 15.0]]
    destinations = [[17.0, 3.0], [15.0, 16.0], [5.0, 5.0, 3.0]]
    r = client.post(f"/v1/maps/{map_id}/matrix",
                    json={"sources": sources, "destinations": destinations, "method": method})
    assert r.status_code == 200, r.text
    m = r.json()
    assert m["method"] == method
    assert len(m["distances"]) == 2 and all(len(row) == 3 for row in m["distances"])
    assert [p[:2] for p in m["sources"]] == sources
    assert [p[:2] for p in m["destinations"]] == [p[:2] for p in destinations]
    for i, a in enumerate(sources):
        for j, b in enumerate(destinations):
            route = client.post(f"/v1/maps/{map_id}/route",
                                json={"from": a, "to": b, "method": method}).json()
            assert_allclose(m["distances"][i][j], route["distance"], rtol=1e-6)


def test_matrix_defaults_to_square(client: TestClient, map_id: str) -> None:
    pts = [[1, 1], [5, 18], [18, 2]]
    m = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": pts}).json()
    d = np.array(m["distances"], dtype=float)
    assert d.shape == (3, 3)
    assert_allclose(np.diag(d), 0.0, atol=1e-12)
    assert_allclose(d, d.T, rtol=1e-6)
    assert m["destinations"] == m["sources"]


def test_matrix_point_errors_name_the_index(client: TestClient, map_id: str, error) -> None:
    body = error(client.post(f"/v1/maps/{map_id}/matrix",
                             json={"sources": [[1, 1], [40, 1]]}), 422, "OutsideMap")
    assert body["detail"] == {"field": "sources", "index": 1}
    body = error(client.post(f"/v1/maps/{map_id}/matrix",
                             json={"sources": [[1, 1]], "destinations": [[2, 2], [10, 10]]}),
                 422, "InObstacle")
    assert body["detail"] == {"field": "destinations", "index": 1}


def test_matrix_cell_limit(make_app, body, error) -> None:
    with TestClient(make_app(max_matrix_cells=4)) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
        ok = c.post(f"/v1/maps/{mid}/matrix", json={"sources": [[1, 1], [2, 2]]})
        assert ok.status_code == 200
        big = c.post(f"/v1/maps/{mid}/matrix", json={"sources": [[1, 1], [2, 2], [3, 3]]})
        assert error(big, 413, "TooBig")["detail"]["got"] == 9


@pytest.mark.parametrize(
    "raw",
    [
        '{"from": [1, NaN], "to": [2, 2]}',
        '{"from": [1, 1e999], "to": [2, 2]}',
        '{"from": [1], "to": [2, 2]}',
        '{"from": [1, 2, 3, 4], "to": [2, 2]}',
        '{"from": [1, true], "to": [2, 2]}',
        '{"from": "1,2", "to": [2, 2]}',
        '{"from": [1, 1], "to": [2, 2], "method": "astar"}',
        '{"from": [1, 1]}',
        '{"form": [1, 1], "to": [2, 2]}',
    ],
)
def test_route_validation(client: TestClient, map_id: str, raw: str, error) -> None:
    r = client.post(f"/v1/maps/{map_id}/route", content=raw,
                    headers={"content-type": "application/json"})
    error(r, 422, "InvalidInput")


@pytest.mark.parametrize(
    "payload",
    [{"sources": []}, {"sources": [[1, 1]], "destinations": []}, {"sources": [[1, "x"]]}],
)
def test_matrix_validation(client: TestClient, map_id: str, payload, error) -> None:
    error(client.post(f"/v1/maps/{map_id}/matrix", json=payload), 422, "InvalidInput")


def test_fast_matrix_is_a_true_path_length_close_to_exact(client: TestClient,
                                                          map_id: str, error) -> None:
    pts = [[0.5, 0.5], [3.5, 3.2], [1.0, 3.8], [3.9, 0.4]]
    exact = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": pts}).json()["distances"]
    fast = client.post(f"/v1/maps/{map_id}/matrix",
                       json={"sources": pts, "effort": "fast"}).json()["distances"]
    for row_e, row_f in zip(exact, fast, strict=True):
        for e, f in zip(row_e, row_f, strict=True):
            assert f >= e - 1e-9 * max(e, 1.0)  # never shorter than the exact answer
            assert f <= e * 1.01 + 1e-12
    bad = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": pts, "effort": "quick"})
    error(bad, 422, "InvalidInput")
