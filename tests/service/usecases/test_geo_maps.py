"""Geo-referenced maps on a real app: CRS kept and used, lon/lat in and out.

The reference distances come from independent builds: the same cell centres projected
with pyproj in the test and uploaded as plain metric ``points`` (no CRS).
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import Transformer
from rasterio.transform import Affine

# a small geographic DEM: 3 arc-second cells near lon 10.0, lat 50.0 (UTM 32N)
ROWS, COLS = 30, 36
CELL = 1.0 / 1200.0
WEST, NORTH = 10.0, 50.0
TO_UTM = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True)


def relief(rows: int = ROWS, cols: int = COLS) -> np.ndarray:
    """Heights (row 0 north, as the file holds them), metres, exact in float32."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    z = 300.0 + 25.0 * np.sin(c / 5.0) * np.cos(r / 6.0) + 0.5 * r
    return np.round(z * 64) / 64


def geotiff(z: np.ndarray, *, crs: str | None = "EPSG:4326",
            transform: Affine | None = None, nodata: float | None = None,
            units: str | None = None) -> bytes:
    rows, cols = z.shape
    memory = rasterio.MemoryFile()
    with memory.open(driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                     crs=crs, nodata=nodata,
                     transform=transform or Affine(CELL, 0, WEST, 0, -CELL, NORTH)) as ds:
        ds.write(z.astype(np.float32), 1)
        if units is not None:
            ds.units = (units,)
    return bytes(memory.read())


def post_file(client: TestClient, data: bytes, options: dict[str, Any] | None = None,
              name: str = "dem.tif") -> Any:
    form = {} if options is None else {"options": json.dumps(options)}
    return client.post("/v1/maps/import", files={"file": (name, data)}, data=form)


def centres_lonlat(rows: int = ROWS, cols: int = COLS) -> tuple[np.ndarray, np.ndarray]:
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    return WEST + cc * CELL, NORTH - rr * CELL


def independent_map(client: TestClient, z: np.ndarray) -> str:
    """The same DEM, its cell centres projected here and uploaded as metric points."""
    lon, lat = centres_lonlat(*z.shape)
    x, y = TO_UTM.transform(lon.ravel(), lat.ravel())
    r = client.post("/v1/maps", json={"points": np.column_stack(
        [x, y, z.ravel()]).tolist()})
    assert r.status_code == 201, r.text
    return str(r.json()["map_id"])


A = [WEST + 4.2 * CELL, NORTH - 5.1 * CELL]
B = [WEST + 31.7 * CELL, NORTH - 24.4 * CELL]


@pytest.fixture
def geo_map(client: TestClient) -> dict[str, Any]:
    r = post_file(client, geotiff(relief()), {"name": "lonlat"})
    assert r.status_code == 201, r.text
    meta: dict[str, Any] = r.json()
    return meta


def test_a_geographic_dem_gets_a_utm_frame(client: TestClient, geo_map: dict[str, Any]
                                           ) -> None:
    assert geo_map["crs"] == {"source": "EPSG:4326", "frame": "EPSG:32632"}
    assert geo_map["max_error"] is None and geo_map["resolution"] is None
    assert geo_map["vertices"] == ROWS * COLS  # the grid's own cells, not resampled
    lon, lat = centres_lonlat()
    x, y = TO_UTM.transform(lon.ravel(), lat.ravel())
    np.testing.assert_allclose(geo_map["bounds"]["min"][:2], [x.min(), y.min()], atol=1e-6)
    np.testing.assert_allclose(geo_map["bounds"]["max"][:2], [x.max(), y.max()], atol=1e-6)
    assert client.get(f"/v1/maps/{geo_map['map_id']}").json()["crs"] == geo_map["crs"]


def test_routes_in_lon_lat(client: TestClient, geo_map: dict[str, Any]) -> None:
    map_id = geo_map["map_id"]
    r = client.post(f"/v1/maps/{map_id}/route", json={"from": A, "to": B, "crs": "EPSG:4326"})
    assert r.status_code == 200, r.text
    answer = r.json()
    coords = np.array(answer["geometry"]["coordinates"])
    np.testing.assert_allclose(coords[0, :2], A, atol=1e-10)  # [lon, lat, z]
    np.testing.assert_allclose(coords[-1, :2], B, atol=1e-10)
    assert answer["from"][:2] == pytest.approx(A, abs=1e-10)
    assert (coords[:, 0] > WEST).all() and (coords[:, 1] < NORTH).all()
    # the same route asked in the frame: same metres, geometry in UTM
    ua, ub = (list(TO_UTM.transform(*p)) for p in (A, B))
    framed = client.post(f"/v1/maps/{map_id}/route", json={"from": ua, "to": ub}).json()
    assert framed["distance"] == pytest.approx(answer["distance"], rel=1e-9)
    back = np.column_stack(TO_UTM.transform(coords[:, 0], coords[:, 1]))
    np.testing.assert_allclose(back, np.array(framed["geometry"]["coordinates"])[:, :2],
                               atol=1e-6)
    np.testing.assert_allclose(coords[:, 2], np.array(framed["geometry"]["coordinates"])[:, 2])
    # asked in the frame by name: the frame's answer
    named = client.post(f"/v1/maps/{map_id}/route",
                        json={"from": ua, "to": ub, "crs": "EPSG:32632"}).json()
    assert named == framed
    # an independent metric build agrees
    other = independent_map(client, relief())
    ref = client.post(f"/v1/maps/{other}/route", json={"from": ua, "to": ub}).json()
    assert answer["distance"] == pytest.approx(ref["distance"], rel=5e-3)


def test_matrix_plan_and_jobs_in_lon_lat(client: TestClient, geo_map: dict[str, Any]) -> None:
    map_id = geo_map["map_id"]
    C = [WEST + 20.5 * CELL, NORTH - 10.5 * CELL]
    m = client.post(f"/v1/maps/{map_id}/matrix",
                    json={"sources": [A, B], "destinations": [C], "crs": "EPSG:4326"})
    assert m.status_code == 200, m.text
    np.testing.assert_allclose(np.array(m.json()["sources"])[:, :2], [A, B], atol=1e-10)
    np.testing.assert_allclose(np.array(m.json()["destinations"])[:, :2], [C], atol=1e-10)
    plan = {"map_id": map_id, "crs": "EPSG:4326", "time_limit_ms": 5000,
            "robots": [{"id": "r1", "start": A}],
            "targets": [{"id": "t1", "location": B}, {"id": "t2", "location": C}]}
    p = client.post("/v1/plan", json=plan)
    assert p.status_code == 200, p.text
    legs = p.json()["routes"][0]["legs"]
    assert len(legs) == 2
    first = np.array(legs[0]["geometry"]["coordinates"])
    np.testing.assert_allclose(first[0, :2], A, atol=1e-10)
    ends = {tuple(np.round(np.array(leg["geometry"]["coordinates"])[-1, :2], 10))
            for leg in legs}
    assert ends == {tuple(np.round(B, 10)), tuple(np.round(C, 10))}
    total = p.json()["summary"]["total_distance"]
    framed = {**plan, "crs": None, "robots": [{"id": "r1", "start": list(TO_UTM.transform(*A))}],
              "targets": [{"id": "t1", "location": list(TO_UTM.transform(*B))},
                          {"id": "t2", "location": list(TO_UTM.transform(*C))}]}
    assert client.post("/v1/plan", json=framed).json()["summary"]["total_distance"] == \
        pytest.approx(total, rel=1e-9)
    job = client.post("/v1/jobs", json={"kind": "plan", "request": plan})
    assert job.status_code == 202, job.text
    deadline = time.monotonic() + 60
    while (state := client.get(f"/v1/jobs/{job.json()['job_id']}").json())["status"] not in (
            "done", "failed"):
        assert time.monotonic() < deadline, state
        time.sleep(0.02)
    assert state["status"] == "done", state
    job_legs = state["result"]["routes"][0]["legs"]
    assert [leg["geometry"] for leg in job_legs] == [leg["geometry"] for leg in legs]


def test_a_crs_for_a_map_without_one(client: TestClient, map_id: str, error) -> None:
    body = error(client.post(f"/v1/maps/{map_id}/route",
                             json={"from": [1, 1], "to": [5, 5], "crs": "EPSG:4326"}),
                 422, "InvalidInput")
    assert "no CRS" in body["message"]
    assert client.get(f"/v1/maps/{map_id}").json()["crs"] is None


@pytest.mark.parametrize("where", ["route", "matrix", "plan"])
def test_an_unknown_request_crs_is_named(client: TestClient, geo_map: dict[str, Any], error,
                                         where: str) -> None:
    map_id = geo_map["map_id"]
    crs = "EPSG:99999"
    if where == "route":
        r = client.post(f"/v1/maps/{map_id}/route", json={"from": A, "to": B, "crs": crs})
    elif where == "matrix":
        r = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": [A, B], "crs": crs})
    else:
        r = client.post("/v1/plan", json={"map_id": map_id, "crs": crs,
                                          "robots": [{"id": "r", "start": A}], "targets": []})
    assert crs in error(r, 422, "InvalidInput")["message"]


@pytest.mark.parametrize("point", [[WEST - 0.01, NORTH - 0.01], [12.0, 48.0], [10.01, 95.0]])
def test_lon_lat_outside_the_map(client: TestClient, geo_map: dict[str, Any], error,
                                 point: list[float]) -> None:
    error(client.post(f"/v1/maps/{geo_map['map_id']}/route",
                      json={"from": A, "to": point, "crs": "EPSG:4326"}), 422, "OutsideMap")


def test_a_heightmap_with_a_crs_is_the_geotiff(client: TestClient, geo_map: dict[str, Any]
                                               ) -> None:
    z = relief()[::-1]  # row 0 south
    body = {"name": "lonlat", "crs": "EPSG:4326", "heightmap": {
        "z": z.tolist(), "spacing": CELL, "origin": [WEST + CELL / 2, NORTH - CELL * (ROWS - 0.5)]}}
    r = client.post("/v1/maps", json=body)
    assert r.status_code == 200, r.text  # the same content: the GeoTIFF's map
    assert r.json() == geo_map


@pytest.mark.parametrize(("crs", "near", "frame"), [
    ("EPSG:27700", (-1.5, 52.5), "EPSG:27700"),  # a national grid is kept as the frame
    ("EPSG:32630", (-1.5, 52.5), "EPSG:32630"),
    ("EPSG:4326", (-1.5, 52.5), "EPSG:32630"),
])
def test_points_with_a_crs_round_trip(client: TestClient, crs: str, near: tuple[float, float],
                                      frame: str) -> None:
    rng = np.random.default_rng(4)
    lonlat = np.array(near) + rng.uniform(-0.01, 0.01, (60, 2))
    to_crs = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = to_crs.transform(lonlat[:, 0], lonlat[:, 1])
    z = 50 + 10 * np.sin(lonlat[:, 0] * 300)
    r = client.post("/v1/maps", json={"crs": crs, "points": np.column_stack([x, y, z]).tolist()})
    assert r.status_code == 201, r.text
    assert r.json()["crs"] == {"source": crs, "frame": frame}
    inner = [list(map(float, to_crs.transform(*(np.array(near) + d))))
             for d in ((-0.002, -0.001), (0.003, 0.002))]
    answer = client.post(f"/v1/maps/{r.json()['map_id']}/route",
                         json={"from": inner[0], "to": inner[1], "crs": crs}).json()
    coords = np.array(answer["geometry"]["coordinates"])
    np.testing.assert_allclose(coords[[0, -1], :2], inner, atol=1e-4)
    lonlat_answer = client.post(f"/v1/maps/{r.json()['map_id']}/route", json={
        "from": [near[0] - 0.002, near[1] - 0.001], "to": [near[0] + 0.003, near[1] + 0.002],
        "crs": "EPSG:4326"}).json()
    assert lonlat_answer["distance"] == pytest.approx(answer["distance"], rel=1e-6)


def test_the_crs_survives_a_restart(make_app) -> None:
    with TestClient(make_app()) as c:
        meta = post_file(c, geotiff(relief())).json()
    with TestClient(make_app()) as c:
        assert c.get(f"/v1/maps/{meta['map_id']}").json()["crs"] == meta["crs"]
        r = c.post(f"/v1/maps/{meta['map_id']}/route", json={"from": A, "to": B,
                                                             "crs": "EPSG:4326"})
        assert r.status_code == 200, r.text


def test_heights_in_feet_become_metres(client: TestClient) -> None:
    z = relief()
    feet = post_file(client, geotiff(z, units="ft")).json()
    metres = post_file(client, geotiff(z)).json()
    assert feet["bounds"]["max"][2] == pytest.approx(metres["bounds"]["max"][2] * 0.3048)


def test_a_projected_crs_in_feet_goes_to_metres(client: TestClient) -> None:
    """Texas Central in US feet: the frame is UTM 14N, in metres."""
    to_tx = Transformer.from_crs("EPSG:4326", "EPSG:2277", always_xy=True)
    x0, y0 = to_tx.transform(-97.7, 30.3)
    transform = Affine(100.0, 0, x0, 0, -100.0, y0)  # 100 ftUS cells
    r = post_file(client, geotiff(relief(), crs="EPSG:2277", transform=transform))
    assert r.status_code == 201, r.text
    meta = r.json()
    assert meta["crs"] == {"source": "EPSG:2277", "frame": "EPSG:32614"}
    # the cell centres, projected here: the map's bounds (UTM is turned against the
    # Texas grid, so the box is wider than the grid's 35 x 100 ftUS)
    cc, rr = np.meshgrid(np.arange(COLS) + 0.5, np.arange(ROWS) + 0.5)
    x, y = Transformer.from_crs("EPSG:2277", "EPSG:32614", always_xy=True).transform(
        x0 + 100.0 * cc.ravel(), y0 - 100.0 * rr.ravel())
    np.testing.assert_allclose(meta["bounds"]["min"][:2], [x.min(), y.min()], atol=1e-6)
    np.testing.assert_allclose(meta["bounds"]["max"][:2], [x.max(), y.max()], atol=1e-6)
    assert x.max() - x.min() > (COLS - 1) * 100 * 1200 / 3937  # metres, not feet


def test_a_named_frame(client: TestClient) -> None:
    r = post_file(client, geotiff(relief()), {"frame": "EPSG:25832"})
    assert r.status_code == 201, r.text
    assert r.json()["crs"] == {"source": "EPSG:4326", "frame": "EPSG:25832"}


# -- bad input: clear 422s, nothing stored -------------------------------------------------

@pytest.mark.parametrize(("data", "options", "words"), [
    (geotiff(relief(), crs=None), {"crs": "EPSG:99999"}, "EPSG:99999"),
    (geotiff(relief(), crs=None), {"crs": "EPSG:4978"}, "metric map frame"),
    (geotiff(relief()), {"crs": "EPSG:32632"}, "disagree"),
    (geotiff(relief(), transform=Affine(CELL, CELL / 10, WEST, CELL / 10, -CELL, NORTH)), None,
     "rotated"),
    (geotiff(relief()), {"frame": "EPSG:4326"}, "projected CRS in metres"),
    (geotiff(relief()), {"frame": "nonsense"}, "nonsense"),
])
def test_bad_geo_files_are_refused(client: TestClient, error, data: bytes,
                                   options: dict[str, Any] | None, words: str) -> None:
    body = error(post_file(client, data, options), 422, "InvalidInput")
    assert words in body["message"], body
    assert client.get("/v1/maps").json() == {"maps": []}


@pytest.mark.parametrize(("body", "words"), [
    ({"crs": "EPSG:99999", "points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "EPSG:99999"),
    ({"crs": "EPSG:5703", "points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "metric map frame"),
    ({"frame": "EPSG:32632", "points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "frame needs a crs"),
])
def test_bad_geo_uploads_are_refused(client: TestClient, error, body: dict[str, Any],
                                     words: str) -> None:
    assert words in error(client.post("/v1/maps", json=body), 422, "InvalidInput")["message"]
    assert client.get("/v1/maps").json() == {"maps": []}


def test_the_point_readout_says_lon_lat(client: TestClient, geo_map: dict[str, Any],
                                        map_id: str) -> None:
    """The viewer's readout (``GET /point``) gives ``[lon, lat]`` on a geo-referenced map;
    a map in a local frame has none."""
    to_frame = Transformer.from_crs("EPSG:4326", geo_map["crs"]["frame"], always_xy=True)
    x, y = to_frame.transform(*A)
    info = client.get(f"/v1/maps/{geo_map['map_id']}/point", params={"x": x, "y": y})
    assert info.status_code == 200, info.text
    assert info.json()["lonlat"] == pytest.approx(A, abs=1e-9)
    local = client.get(f"/v1/maps/{map_id}/point", params={"x": 1.0, "y": 1.0})
    assert local.status_code == 200 and local.json()["lonlat"] is None
