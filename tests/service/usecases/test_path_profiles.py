"""``/route`` and ``/matrix`` with an inline robot ``profile``, through the real app."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

from planner.terrain import FaceLocator, face_slopes_deg, terrain_from_heightmap

# The conftest map's rock, [8, 11]^2 on the 20x20 wave (repeated: tests do not import
# conftest).
ROCK = shapely.box(8.0, 8.0, 11.0, 11.0)

# A ridge along x = 5 on [0, 10]^2 (spacing 0.5), up to 67 degrees steep, fading out north
# of y = 7: over it on the map, round it through the north for a slope-limited robot.
RIDGE_AX = 0.5 * np.arange(21)
RIDGE_Z = 2.0 * np.exp(-(RIDGE_AX[None, :] - 5.0) ** 2 / 0.5) / \
    (1.0 + np.exp(4.0 * (RIDGE_AX[:, None] - 7.0)))
RIDGE_BODY = {"name": "ridge",
              "heightmap": {"z": np.round(RIDGE_Z, 9).tolist(), "spacing": 0.5}}
FLANK = [4.6, 2.0]  # on the ridge's flank: passable on the map, too steep at 20 degrees


def coords(answer: dict[str, Any]) -> np.ndarray:
    return np.asarray(answer["geometry"]["coordinates"], dtype=np.float64)


def route(client: TestClient, map_id: str, **body: Any) -> Any:
    return client.post(f"/v1/maps/{map_id}/route", json=body)


@pytest.fixture
def ridge_id(client: TestClient) -> str:
    r = client.post("/v1/maps", json=RIDGE_BODY)
    assert r.status_code == 201, r.text
    return str(r.json()["map_id"])


def test_route_keeps_the_clearance_and_is_longer(client: TestClient, map_id: str) -> None:
    ends = {"from": [5.0, 9.5], "to": [14.0, 9.5]}
    plain = route(client, map_id, **ends).json()
    r = route(client, map_id, **ends, profile={"clearance": 1.5})
    assert r.status_code == 200, r.text
    answer = r.json()
    pts = coords(answer)
    assert shapely.distance(shapely.LineString(coords(plain)[:, :2]), ROCK) < 1e-9
    assert shapely.distance(shapely.LineString(pts[:, :2]), ROCK) >= 1.5 - 1e-7
    assert answer["distance"] > plain["distance"] + 0.5
    assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), answer["distance"],
                    rtol=1e-9)


def test_route_detours_round_a_steep_face(client: TestClient, ridge_id: str) -> None:
    ends = {"from": [1.0, 2.0], "to": [9.0, 2.0]}
    plain = route(client, ridge_id, **ends).json()
    r = route(client, ridge_id, **ends, profile={"max_slope_deg": 20})
    assert r.status_code == 200, r.text
    answer = r.json()
    assert answer["distance"] > plain["distance"] + 1.0
    # every point of the path lies on a face of the map no steeper than 20 degrees
    terrain = terrain_from_heightmap(RIDGE_BODY["heightmap"]["z"], 0.5)
    gentle = face_slopes_deg(terrain.vertices, terrain.faces) <= 20.0 + 1e-9
    pts = coords(answer)[:, :2]
    t = np.linspace(0.0, 1.0, 7)[None, :, None]
    samples = (pts[:-1, None] + t * (pts[1:] - pts[:-1])[:, None]).reshape(-1, 2)
    assert FaceLocator(terrain.vertices, terrain.faces, gentle).locate(samples).passable.all()
    plain_pts = coords(plain)[:, :2]
    plain_samples = (plain_pts[:-1, None] + t * (plain_pts[1:] - plain_pts[:-1])[:, None])
    on_map = FaceLocator(terrain.vertices, terrain.faces, gentle).locate(
        plain_samples.reshape(-1, 2))
    assert not on_map.passable.all()  # the map's own path climbs the ridge


def test_start_passable_for_the_map_but_not_the_profile(client: TestClient, ridge_id: str,
                                                        map_id: str, error) -> None:
    assert route(client, ridge_id, **{"from": FLANK, "to": [9.0, 2.0]}).status_code == 200
    body = error(route(client, ridge_id, **{"from": FLANK, "to": [9.0, 2.0]},
                       profile={"max_slope_deg": 20}), 422, "InObstacle")
    assert body["detail"]["field"] == "from" and body["detail"]["profile"] is True
    assert "profile" in body["message"]
    # within the clearance of the rock: the same, for a destination of a matrix
    m = client.post(f"/v1/maps/{map_id}/matrix",
                    json={"sources": [[2.0, 2.0]], "destinations": [[15.0, 15.0], [12.0, 9.0]],
                          "profile": {"clearance": 1.5}})
    body = error(m, 422, "InObstacle")
    assert body["detail"] == {"field": "destinations", "index": 1, "profile": True}
    assert body["message"].startswith("destinations[1] [12.0, 9.0] is passable on the map")
    # inside the rock itself it is the map's own obstacle, profile or not
    body = error(route(client, map_id, **{"from": [9.5, 9.5], "to": [2.0, 2.0]},
                       profile={"clearance": 1.5}), 422, "InObstacle")
    assert "profile" not in body["detail"]
    error(route(client, map_id, **{"from": [-1.0, 2.0], "to": [2.0, 2.0]},
                profile={"clearance": 1.5}), 422, "OutsideMap")


@pytest.mark.parametrize("method", ["extended", "dijkstra"])
def test_matrix_with_a_profile_matches_its_routes(client: TestClient, ridge_id: str,
                                                  method: str) -> None:
    profile = {"max_slope_deg": 20.0}
    sources = [[1.0, 2.0], [1.5, 8.0]]
    destinations = [[9.0, 2.0], [8.5, 9.5], [2.0, 4.0]]
    m = client.post(f"/v1/maps/{ridge_id}/matrix",
                    json={"sources": sources, "destinations": destinations, "method": method,
                          "profile": profile})
    assert m.status_code == 200, m.text
    dist = np.asarray(m.json()["distances"], dtype=np.float64)
    plain = client.post(f"/v1/maps/{ridge_id}/matrix",
                        json={"sources": sources, "destinations": destinations,
                              "method": method}).json()
    assert (dist >= np.asarray(plain["distances"]) - 1e-9).all()
    assert dist[0, 0] > plain["distances"][0][0] + 1.0  # round the ridge
    for i, a in enumerate(sources):
        for j, b in enumerate(destinations):
            r = route(client, ridge_id, **{"from": a, "to": b}, method=method, profile=profile)
            assert r.status_code == 200, r.text
            assert_allclose(r.json()["distance"], dist[i, j], rtol=1e-6)


def test_unreachable_for_the_profile(client: TestClient, error) -> None:
    # two rocks from rim to rim with a lane 2 wide between them: open on the map and for
    # clearance 0.9, closed for clearance 1.5
    rocks = [{"id": "west", "polygon": [[-1, 5], [9, 5], [9, 14], [-1, 14]]},
             {"id": "east", "polygon": [[11, 5], [20, 5], [20, 14], [11, 14]]}]
    z = np.zeros((20, 20)).tolist()
    r = client.post("/v1/maps", json={"heightmap": {"z": z, "spacing": 1.0},
                                      "obstacles": rocks})
    mid = r.json()["map_id"]
    ends = {"from": [10.0, 19.0], "to": [10.0, 0.0]}
    assert route(client, mid, **ends).json()["distance"] == pytest.approx(19.0)
    assert route(client, mid, **ends, profile={"clearance": 0.9}).json()["distance"] == \
        pytest.approx(19.0)
    error(route(client, mid, **ends, profile={"clearance": 1.5}), 422, "Unreachable")
    m = client.post(f"/v1/maps/{mid}/matrix",
                    json={"sources": [ends["from"], ends["to"]], "profile": {"clearance": 1.5}})
    assert m.status_code == 200, m.text
    assert m.json()["distances"] == [[0.0, None], [None, 0.0]]


def test_a_profile_that_restricts_nothing_answers_like_the_map(client: TestClient,
                                                               map_id: str) -> None:
    ends = {"from": [1.0, 1.0], "to": [18.0, 17.0]}
    plain = route(client, map_id, **ends).json()
    for profile in ({}, {"max_slope_deg": None, "clearance": 0}, {"max_slope_deg": 90}):
        r = route(client, map_id, **ends, profile=profile)
        assert r.status_code == 200, r.text
        assert r.json() == plain
    assert len(client.app.state.services.solvers) == 1  # type: ignore[attr-defined]


@pytest.mark.parametrize("profile", [
    {"max_slope_deg": 0}, {"max_slope_deg": -3}, {"max_slope_deg": 90.5},
    {"max_slope_deg": "12"}, {"max_slope_deg": True}, {"clearance": -0.5},
    {"clearance": None}, {"clearance": "1"}, {"radius": 1.0}, [12, 1.5], "hauler",
], ids=lambda p: str(p))
def test_invalid_profiles(client: TestClient, map_id: str, profile: Any, error) -> None:
    ends = {"from": [1.0, 1.0], "to": [18.0, 17.0]}
    body = error(route(client, map_id, **ends, profile=profile), 422, "InvalidInput")
    assert "profile" in str(body["detail"])
    error(client.post(f"/v1/maps/{map_id}/matrix",
                      json={"sources": [[1.0, 1.0]], "profile": profile}), 422, "InvalidInput")


def test_non_finite_profile_values(client: TestClient, map_id: str, error) -> None:
    for raw in ('{"max_slope_deg": NaN}', '{"clearance": Infinity}', '{"clearance": 1e999}'):
        content = '{"from": [1, 1], "to": [3, 3], "profile": ' + raw + '}'
        error(client.post(f"/v1/maps/{map_id}/route", content=content,
                          headers={"content-type": "application/json"}), 422, "InvalidInput")
