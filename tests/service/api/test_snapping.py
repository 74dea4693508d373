"""Points where operators put them, on a real app: snapping, causes, the point readout."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose
from rasterio.transform import Affine

from planner.terrain import face_slopes_deg, terrain_from_heightmap

# the conftest's wave map: 20 x 20 unit cells, a square rock on x, y in [8, 11]
IN_ROCK = [8.4, 9.7]  # 0.4 west of the rock's west side, nearer than any other side
ROCK_WEST = [8.0, 9.7]


def wave() -> np.ndarray:
    x = np.arange(20, dtype=float)
    return np.round(0.8 * np.sin(x[None, :] / 3.0) * np.cos(x[:, None] / 4.0), 6)


def steep_point(limit: float, *, gentlest: bool = False) -> list[float]:
    """The centre of the wave's steepest face (steeper than ``limit``), or of its gentlest
    (less steep than it)."""
    t = terrain_from_heightmap(wave(), 1.0)
    slopes = face_slopes_deg(t.vertices, t.faces)
    f = int(np.argmin(slopes) if gentlest else np.argmax(slopes))
    assert (slopes[f] < limit) if gentlest else (slopes[f] > limit)
    return t.vertices[t.faces[f]][:, :2].mean(axis=0).round(9).tolist()


def test_a_route_from_the_rock_starts_at_the_nearest_passable_point(
        client: TestClient, map_id: str, error: Any) -> None:
    body = error(client.post(f"/v1/maps/{map_id}/route", json={"from": IN_ROCK, "to": [2, 2]}),
                 422, "InObstacle")
    assert body["detail"]["cause"] == "obstacle"
    near = error(client.post(f"/v1/maps/{map_id}/route",
                             json={"from": IN_ROCK, "to": [2, 2], "snap_radius": 0.39}),
                 422, "InObstacle")
    assert near["detail"]["cause"] == "obstacle"
    r = client.post(f"/v1/maps/{map_id}/route",
                    json={"from": IN_ROCK, "to": [2, 2], "snap_radius": 0.41})
    assert r.status_code == 200, r.text
    snapped = r.json()
    direct = client.post(f"/v1/maps/{map_id}/route", json={"from": ROCK_WEST, "to": [2, 2]}).json()
    assert_allclose(snapped["from"], direct["from"], atol=1e-9)
    assert_allclose(snapped["from"][:2], ROCK_WEST, atol=1e-9)
    assert snapped["distance"] == pytest.approx(direct["distance"], rel=1e-9)
    # a passable point does not move, whatever the radius
    same = client.post(f"/v1/maps/{map_id}/route",
                       json={"from": [2, 2], "to": [5, 3], "snap_radius": 5.0}).json()
    assert same["from"][:2] == [2, 2]


def test_a_matrix_answers_the_points_it_used(client: TestClient, map_id: str) -> None:
    r = client.post(f"/v1/maps/{map_id}/matrix",
                    json={"sources": [IN_ROCK, [2, 2]], "snap_radius": 1.0})
    assert r.status_code == 200, r.text
    m = r.json()
    assert_allclose(m["sources"][0][:2], ROCK_WEST, atol=1e-9)
    assert m["sources"][1][:2] == [2, 2]
    assert m["distances"][0][1] > 0


def test_a_plan_lists_every_point_it_moved(client: TestClient, map_id: str,
                                           error: Any) -> None:
    request: dict[str, Any] = {
        "map_id": map_id, "time_limit_ms": 5000,
        "robots": [{"id": "r1", "start": IN_ROCK}, {"id": "r2", "start": [18, 18]}],
        "targets": [{"id": "t1", "location": [10.8, 8.5]}, {"id": "t2", "location": [3, 3]},
                    {"id": "deep", "location": [9.5, 9.45]}]}
    refused = error(client.post("/v1/plan", json=request), 422, "InObstacle")
    assert refused["detail"]["robot"] == "r1" and refused["detail"]["cause"] == "obstacle"
    r = client.post("/v1/plan", json={**request, "snap_radius": 1.0})
    assert r.status_code == 200, r.text
    plan = r.json()
    snapped = {s["id"]: s for s in plan["summary"]["snapped"]}
    assert set(snapped) == {"r1", "t1"}
    assert snapped["r1"]["from"] == IN_ROCK
    assert_allclose(snapped["r1"]["to"][:2], ROCK_WEST, atol=1e-9)
    assert snapped["r1"]["distance"] == pytest.approx(0.4, abs=1e-9)
    assert_allclose(snapped["t1"]["to"][:2], [11.0, 8.5], atol=1e-9)
    assert snapped["t1"]["distance"] == pytest.approx(0.2, abs=1e-9)
    # the legs start and end at the moved points, on the surface
    legs = {(leg["from"], leg["to"]): leg for route in plan["routes"] for leg in route["legs"]}
    starts = [leg["geometry"]["coordinates"][0] for key, leg in legs.items() if key[0] == "r1"]
    assert all(np.allclose(p, snapped["r1"]["to"], atol=1e-9) for p in starts)
    ends = [leg["geometry"]["coordinates"][-1] for key, leg in legs.items() if key[1] == "t1"]
    assert ends and all(np.allclose(p, snapped["t1"]["to"], atol=1e-9) for p in ends)
    # "deep" lies 1.45 from the rock's rim: beyond the radius, the v1 answer stands
    assert plan["unassigned"] == [{"target": "deep", "reason": "in_obstacle",
                                   "cause": "obstacle"}]


def test_nothing_moves_without_a_radius(client: TestClient, map_id: str) -> None:
    request = {"map_id": map_id, "robots": [{"id": "r1", "start": [2, 2]}],
               "targets": [{"id": "t1", "location": IN_ROCK}, {"id": "t2", "location": [5, 4]}]}
    plan = client.post("/v1/plan", json=request).json()
    assert plan["summary"].get("snapped") in (None, [])
    assert plan["unassigned"] == [{"target": "t1", "reason": "in_obstacle", "cause": "obstacle"}]


def test_the_cause_of_closed_ground(client: TestClient, body: Any, error: Any) -> None:
    steep = client.post("/v1/maps", json=body("steep", obstacles=False,
                                              max_slope_deg=8.0)).json()["map_id"]
    point = steep_point(8.0)
    answer = error(client.post(f"/v1/maps/{steep}/route",
                               json={"from": point, "to": steep_point(8.0, gentlest=True)}),
                   422, "InObstacle")
    assert answer["detail"]["cause"] == "slope"
    assert "steep" in answer["message"]
    gentle = steep_point(8.0, gentlest=True)
    r = client.post("/v1/plan", json={"map_id": steep, "robots": [{"id": "r", "start": gentle}],
                                      "targets": [{"id": "t", "location": point}]})
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["unassigned"] == [{"target": "t", "reason": "in_obstacle", "cause": "slope"}]
    # a profile's own limit
    flat = client.post("/v1/maps", json=body("open", obstacles=False)).json()["map_id"]
    answer = error(client.post(f"/v1/maps/{flat}/route",
                               json={"from": point, "to": [0, 0],
                                     "profile": {"max_slope_deg": 8.0}}), 422, "InObstacle")
    assert answer["detail"]["cause"] == "profile"
    answer = error(client.post("/v1/plan", json={
        "map_id": flat, "profiles": [{"id": "hauler", "max_slope_deg": 8.0}],
        "robots": [{"id": "r", "start": point, "profile": "hauler"}], "targets": []}),
        422, "InObstacle")
    assert answer["detail"]["cause"] == "profile" and answer["detail"]["robot"] == "r"


def geotiff_with_a_hole() -> bytes:
    """A 12 x 15 GeoTIFF (cells 1 m, origin 0, 0) with a block of nodata cells."""
    r, c = np.meshgrid(np.arange(12), np.arange(15), indexing="ij")
    z = (0.2 * np.sin(c / 3.0) * np.cos(r / 4.0)).astype(np.float32)
    z[4:7, 5:9] = -9999.0
    memory = rasterio.MemoryFile()
    with memory.open(driver="GTiff", width=15, height=12, count=1, dtype="float32",
                     transform=Affine(1.0, 0.0, -0.5, 0.0, -1.0, 11.5), crs="EPSG:32633",
                     nodata=-9999.0) as ds:
        ds.write(z[::-1], 1)
    return bytes(memory.read())


def test_nodata_is_named(client: TestClient, error: Any) -> None:
    r = client.post("/v1/maps/import", files={"file": ("hole.tif", geotiff_with_a_hole())})
    assert r.status_code == 201, r.text
    hole = r.json()["map_id"]
    answer = error(client.post(f"/v1/maps/{hole}/route", json={"from": [6.5, 5.0], "to": [0, 0]}),
                   422, "InObstacle")
    assert answer["detail"]["cause"] == "nodata"
    info = client.get(f"/v1/maps/{hole}/point", params={"x": 6.5, "y": 5.0}).json()
    assert info["status"] == "in_obstacle" and info["cause"] == "nodata"


def test_the_point_readout(client: TestClient, map_id: str, error: Any) -> None:
    route = client.post(f"/v1/maps/{map_id}/route", json={"from": [3.3, 4.6], "to": [2, 2]}).json()
    info = client.get(f"/v1/maps/{map_id}/point", params={"x": 3.3, "y": 4.6}).json()
    assert info["status"] == "ok" and info["cause"] is None and info["snapped"] is None
    assert_allclose(info["point"], route["from"], atol=1e-12)
    t = terrain_from_heightmap(wave(), 1.0)
    cell = t.faces[np.all(np.abs(t.vertices[t.faces][:, :, :2].mean(axis=1) - [3.3, 4.6])
                          < 1.0, axis=1)]
    slopes = face_slopes_deg(t.vertices, cell)
    assert slopes.min() - 1e-9 <= info["slope_deg"] <= slopes.max() + 1e-9
    assert info["lonlat"] is None  # a map in a local frame
    rock = client.get(f"/v1/maps/{map_id}/point",
                      params={"x": IN_ROCK[0], "y": IN_ROCK[1], "snap_radius": 1.0}).json()
    assert rock["status"] == "in_obstacle" and rock["cause"] == "obstacle"
    assert_allclose(rock["snapped"]["to"][:2], ROCK_WEST, atol=1e-9)
    assert rock["snapped"]["distance"] == pytest.approx(0.4, abs=1e-9)
    outside = client.get(f"/v1/maps/{map_id}/point", params={"x": -5, "y": 3}).json()
    assert outside["status"] == "outside_map" and outside["point"] is None
    error(client.get(f"/v1/maps/{map_id}/point", params={"x": "west", "y": 3}), 422,
          "InvalidInput")
    error(client.get(f"/v1/maps/{map_id}/point", params={"x": 1, "y": 3, "snap_radius": -1}),
          422, "InvalidInput")
    error(client.get("/v1/maps/m_000000000000/point", params={"x": 1, "y": 3}), 404,
          "MapNotFound")


def test_legs_and_routes_carry_the_terrain_along_them(client: TestClient,
                                                      map_id: str) -> None:
    request = {"map_id": map_id, "time_limit_ms": 5000,
               "robots": [{"id": "r1", "start": [1, 1], "return_to_start": True}],
               "targets": [{"id": f"t{k}", "location": p}
                           for k, p in enumerate([[4, 15], [16, 17], [15, 3]])]}
    plan = client.post("/v1/plan", json=request).json()
    route = plan["routes"][0]
    assert len(route["legs"]) == 4
    for leg in route["legs"]:
        pts = np.array(leg["geometry"]["coordinates"])
        dz = np.diff(pts[:, 2])
        assert leg["climb"] == pytest.approx(dz[dz > 0].sum(), abs=1e-12)
        assert leg["descent"] == pytest.approx(-dz[dz < 0].sum(), abs=1e-12)
        step = np.diff(pts, axis=0)
        run = np.hypot(step[:, 0], step[:, 1])
        grade = np.degrees(np.arctan2(np.abs(step[run > 0, 2]), run[run > 0]))
        assert leg["max_slope_deg"] == pytest.approx(grade.max(), abs=1e-9)
    assert route["climb"] == pytest.approx(sum(leg["climb"] for leg in route["legs"]))
    assert route["descent"] == pytest.approx(sum(leg["descent"] for leg in route["legs"]))
    assert route["climb"] == pytest.approx(route["descent"], abs=1e-9)  # back at the start
    assert route["max_slope_deg"] == max(leg["max_slope_deg"] for leg in route["legs"])
    one = client.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [16, 17]}).json()
    pts = np.array(one["geometry"]["coordinates"])
    dz = np.diff(pts[:, 2])
    assert one["climb"] == pytest.approx(dz[dz > 0].sum(), abs=1e-12)
    assert one["descent"] == pytest.approx(-dz[dz < 0].sum(), abs=1e-12)
    assert one["max_slope_deg"] > 0


def test_legs_carry_the_terrain_without_geometry_too(client: TestClient, map_id: str) -> None:
    request = {"map_id": map_id, "time_limit_ms": 5000,
               "robots": [{"id": "r1", "start": [1, 1], "return_to_start": True},
                          {"id": "idle", "start": [2, 2], "max_targets": 0}],
               "targets": [{"id": f"t{k}", "location": p}
                           for k, p in enumerate([[4, 15], [16, 17], [15, 3]])]}
    drawn = client.post("/v1/plan", json=request).json()
    bare = client.post("/v1/plan", json={**request, "geometry": False}).json()
    assert [r["targets"] for r in bare["routes"]] == [r["targets"] for r in drawn["routes"]]
    for with_geometry, without in zip(drawn["routes"], bare["routes"], strict=True):
        assert len(without["legs"]) == len(with_geometry["legs"])
        for full, leg in zip(with_geometry["legs"], without["legs"], strict=True):
            assert leg["geometry"] is None
            # the same exact path, measured the same way: the terrain the geometry shows
            pts = np.array(full["geometry"]["coordinates"])
            dz = np.diff(pts[:, 2])
            assert leg["climb"] == pytest.approx(dz[dz > 0].sum(), abs=1e-9)
            assert leg["descent"] == pytest.approx(-dz[dz < 0].sum(), abs=1e-9)
            assert leg["max_slope_deg"] == pytest.approx(full["max_slope_deg"], abs=1e-9)
            assert leg["distance"] == pytest.approx(full["distance"], rel=1e-12)
        for name in ("climb", "descent", "max_slope_deg"):
            assert without[name] == pytest.approx(with_geometry[name], abs=1e-9)
    busy, idle = bare["routes"]
    assert busy["legs"] and busy["climb"] > 0 and busy["max_slope_deg"] > 0
    assert busy["climb"] == pytest.approx(sum(leg["climb"] for leg in busy["legs"]))
    assert (idle["legs"], idle["climb"], idle["descent"], idle["max_slope_deg"]) == \
        ([], 0.0, 0.0, 0.0)
