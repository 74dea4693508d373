"""Survey-size DEMs on a real app: ``max_error`` TINs, ``resolution``, the grid limits.

The limits are set small here (``max_map_vertices`` 4000, ``max_grid_cells`` 20000), so
a 100 x 120 grid is "larger than the limit" and goes in only as a TIN or resampled.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from matplotlib.tri import LinearTriInterpolator, Triangulation
from rasterio.transform import Affine

ROWS, COLS = 100, 120
CELL = 0.2
WEST, SOUTH = 400_000.0, 5_600_000.0
LIMITS = {"max_map_vertices": 4000, "max_grid_cells": 20_000}


def survey(rows: int = ROWS, cols: int = COLS, seed: int = 2) -> np.ndarray:
    """Row 0 south; smooth relief plus 3 cm noise, float32-exact."""
    r, c = np.meshgrid(np.arange(rows) * CELL, np.arange(cols) * CELL, indexing="ij")
    z = 1.5 * np.sin(c / 3.0) * np.cos(r / 4.0) + 0.05 * c
    z = z + np.random.default_rng(seed).normal(0, 0.03, z.shape)
    return z.astype(np.float32).astype(np.float64)


def geotiff(z: np.ndarray, nodata: float | None = None) -> bytes:
    rows, cols = z.shape
    memory = rasterio.MemoryFile()
    with memory.open(driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                     crs="EPSG:32633", nodata=nodata, tiled=True, blockxsize=16, blockysize=16,
                     transform=Affine(CELL, 0, WEST, 0, -CELL, SOUTH + rows * CELL)) as ds:
        ds.write(z[::-1].astype(np.float32), 1)
    return bytes(memory.read())


def post_file(client: TestClient, data: bytes, options: dict[str, Any] | None = None) -> Any:
    form = {} if options is None else {"options": json.dumps(options)}
    return client.post("/v1/maps/import", files={"file": ("survey.tif", data)}, data=form)


def stored(client: TestClient, map_id: str) -> dict[str, np.ndarray]:
    _, arrays = client.app.state.services.store.load_arrays(map_id)  # type: ignore[attr-defined]
    return dict(arrays)


def surface_at(arrays: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray,
               passable_only: bool = False) -> np.ndarray:
    """Heights of the stored surface at ``(x, y)`` (matplotlib's linear interpolation on
    the stored triangles), nan off the (passable) surface."""
    v, f = arrays["vertices"], arrays["faces"]
    tri = Triangulation(v[:, 0] - WEST, v[:, 1] - SOUTH, f,
                        mask=~arrays["passable"] if passable_only else None)
    # points on the rim, a micrometre inside (matplotlib masks the rim itself)
    lo, hi = v[:, :2].min(axis=0) + 1e-6, v[:, :2].max(axis=0) - 1e-6
    x, y = np.clip(x, lo[0], hi[0]), np.clip(y, lo[1], hi[1])
    values = LinearTriInterpolator(tri, v[:, 2])(x - WEST, y - SOUTH)
    return np.ma.filled(values, np.nan)


def node_xy(rows: int = ROWS, cols: int = COLS) -> tuple[np.ndarray, np.ndarray]:
    cc, rr = np.meshgrid(np.arange(cols), np.arange(rows))
    return WEST + (cc + 0.5) * CELL, SOUTH + (rr + 0.5) * CELL


@pytest.fixture
def small(make_app) -> Any:
    with TestClient(make_app(**LIMITS)) as c:
        yield c


def test_a_grid_above_the_vertex_limit_names_what_fits(small: TestClient, error) -> None:
    body = error(post_file(small, geotiff(survey())), 413, "TooBig")
    assert "max_error" in body["message"] and "resolution" in body["message"]
    assert body["detail"]["limit"] == "max_map_vertices"
    fit = body["detail"]["fits_with"]["resolution"]
    assert small.get("/v1/maps").json() == {"maps": []}
    # the resolution it names does fit
    r = post_file(small, geotiff(survey()), {"resolution": fit})
    assert r.status_code == 201, r.text
    assert r.json()["vertices"] <= LIMITS["max_map_vertices"]


@pytest.mark.parametrize("max_error", [0.06, 0.15])
def test_max_error_bounds_every_cell(small: TestClient, max_error: float) -> None:
    z = survey()
    r = post_file(small, geotiff(z), {"max_error": max_error, "name": "tin"})
    assert r.status_code == 201, r.text
    meta = r.json()
    assert meta["max_error"] == max_error and meta["resolution"] is None
    assert meta["crs"] == {"source": "EPSG:32633", "frame": "EPSG:32633"}
    assert meta["vertices"] <= LIMITS["max_map_vertices"] < z.size
    arrays = stored(small, meta["map_id"])
    x, y = node_xy()
    surface = surface_at(arrays, x, y)
    assert np.isfinite(surface).all()
    assert float(np.abs(surface - z).max()) <= max_error + 1e-5
    # the TIN's vertices are grid nodes with their own heights
    v = arrays["vertices"]
    col = np.rint((v[:, 0] - WEST) / CELL - 0.5).astype(int)
    row = np.rint((v[:, 1] - SOUTH) / CELL - 0.5).astype(int)
    np.testing.assert_array_equal(v[:, 2], z[row, col])


def test_a_tin_answers_exact_routes_close_to_the_grid(make_app) -> None:
    z = survey()
    a, b = [WEST + 2.0, SOUTH + 2.5], [WEST + 21.0, SOUTH + 17.0]
    with TestClient(make_app()) as c:
        full = post_file(c, geotiff(z)).json()
        tin = post_file(c, geotiff(z), {"max_error": 0.1}).json()
        assert tin["map_id"] != full["map_id"] and tin["vertices"] < full["vertices"] / 3
        on_full = c.post(f"/v1/maps/{full['map_id']}/route", json={"from": a, "to": b}).json()
        on_tin = c.post(f"/v1/maps/{tin['map_id']}/route", json={"from": a, "to": b}).json()
        assert on_tin["distance"] == pytest.approx(on_full["distance"], rel=0.01)
        # the geometry lies on the stored TIN: its length is the distance
        pts = np.array(on_tin["geometry"]["coordinates"])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        assert length == pytest.approx(on_tin["distance"], rel=1e-9)


def test_resolution_averages_down(small: TestClient) -> None:
    z = survey()
    r = post_file(small, geotiff(z), {"resolution": 0.4})  # 2 x 2 cells per cell
    assert r.status_code == 201, r.text
    meta = r.json()
    assert meta["resolution"] == pytest.approx(0.4)
    assert meta["vertices"] == (ROWS // 2) * (COLS // 2)
    arrays = stored(small, meta["map_id"])
    means = z.reshape(ROWS // 2, 2, COLS // 2, 2).mean(axis=(1, 3))
    v = arrays["vertices"]
    col = np.rint((v[:, 0] - WEST) / 0.4 - 0.5).astype(int)
    row = np.rint((v[:, 1] - SOUTH) / 0.4 - 0.5).astype(int)
    np.testing.assert_allclose(v[:, 2], means[row, col], atol=1e-5)


def test_a_heightmap_takes_max_error_and_resolution(small: TestClient) -> None:
    z = survey()
    heightmap = {"z": z.tolist(), "spacing": CELL, "origin": [0.0, 0.0]}
    tin = small.post("/v1/maps", json={"heightmap": heightmap, "max_error": 0.1})
    assert tin.status_code == 201, tin.text
    assert tin.json()["max_error"] == 0.1 and tin.json()["vertices"] <= 4000
    coarse = small.post("/v1/maps", json={"heightmap": heightmap, "resolution": 0.4})
    assert coarse.status_code == 201, coarse.text
    assert coarse.json()["vertices"] == (ROWS // 2) * (COLS // 2)


def test_a_grid_above_max_grid_cells_needs_resolution(small: TestClient, error) -> None:
    z = survey(160, 150)  # 24,000 cells > max_grid_cells
    body = error(post_file(small, geotiff(z), {"max_error": 0.1}), 413, "TooBig")
    assert body["detail"]["limit"] == "max_grid_cells"
    assert "resolution" in body["message"]
    r = post_file(small, geotiff(z), {"max_error": 0.1,
                                      "resolution": body["detail"]["fits_with"]["resolution"]})
    assert r.status_code == 201, r.text


def test_a_tin_above_the_vertex_limit_names_what_fits(small: TestClient, error) -> None:
    body = error(post_file(small, geotiff(survey()), {"max_error": 0.005}), 413, "TooBig")
    assert "max_error" in body["message"] and body["detail"]["limit"] == "max_map_vertices"
    assert small.get("/v1/maps").json() == {"maps": []}


def test_nodata_on_a_tin(small: TestClient, error) -> None:
    z = survey()
    hole = z.copy()
    hole[40:60, 30:70] = -9999.0
    r = post_file(small, geotiff(hole, nodata=-9999.0), {"max_error": 0.1})
    assert r.status_code == 201, r.text
    meta = r.json()
    arrays = stored(small, meta["map_id"])
    v, f, passable = arrays["vertices"], arrays["faces"], arrays["passable"]
    # a face is passable exactly when its corners have data
    col = np.rint((v[:, 0] - WEST) / CELL - 0.5).astype(int)
    row = np.rint((v[:, 1] - SOUTH) / CELL - 0.5).astype(int)
    data = hole[row, col] != -9999.0
    np.testing.assert_array_equal(passable, data[f].all(axis=1))
    # no passable face covers a nodata cell, and the data cells keep the bound
    x, y = node_xy()
    on_passable = surface_at(arrays, x, y, passable_only=True)
    assert np.isnan(on_passable[hole == -9999.0]).all()
    kept = np.isfinite(on_passable)
    assert kept.sum() > 0.9 * (hole != -9999.0).sum()
    assert float(np.abs(on_passable - z)[kept].max()) <= 0.1 + 1e-5
    assert meta["bounds"]["min"][2] >= z.min() - 1e-6
    # a route into the hole is refused, one around it goes around
    inside = small.post(f"/v1/maps/{meta['map_id']}/route",
                        json={"from": [WEST + 1, SOUTH + 1], "to": [WEST + 10, SOUTH + 10]})
    assert error(inside, 422, "InObstacle")
    around = small.post(f"/v1/maps/{meta['map_id']}/route",
                        json={"from": [WEST + 3, SOUTH + 10], "to": [WEST + 20, SOUTH + 10]})
    assert around.status_code == 200, around.text
    xy = np.array(around.json()["geometry"]["coordinates"])[:, :2] - [WEST, SOUTH]
    in_hole = (xy[:, 0] > 30.5 * CELL) & (xy[:, 0] < 69.5 * CELL) & \
        (xy[:, 1] > 40.5 * CELL) & (xy[:, 1] < 59.5 * CELL)
    assert not in_hole.any()
    assert around.json()["distance"] > 17.5  # the straight line crosses the hole


def test_obstacles_and_slopes_on_a_tin(small: TestClient) -> None:
    rock = [[WEST + 8, SOUTH + 6], [WEST + 12, SOUTH + 6], [WEST + 12, SOUTH + 14],
            [WEST + 8, SOUTH + 14]]
    r = post_file(small, geotiff(survey()), {"max_error": 0.1, "max_slope_deg": 60.0,
                                             "obstacles": [{"id": "rock", "polygon": rock}]})
    assert r.status_code == 201, r.text
    meta = r.json()
    assert meta["obstacles"] == 1 and meta["passable_faces"] < meta["faces"]
    a, b = [WEST + 5, SOUTH + 10], [WEST + 15, SOUTH + 10]
    around = small.post(f"/v1/maps/{meta['map_id']}/route", json={"from": a, "to": b}).json()
    xy = np.array(around["geometry"]["coordinates"])[:, :2]
    inside = (xy[:, 0] > WEST + 8 + 1e-6) & (xy[:, 0] < WEST + 12 - 1e-6) & \
        (xy[:, 1] > SOUTH + 6 + 1e-6) & (xy[:, 1] < SOUTH + 14 - 1e-6)
    assert not inside.any() and around["distance"] > 10.0 + 1.0


@pytest.mark.parametrize("options", [{"max_error": 0}, {"max_error": -1}, {"resolution": 0},
                                     {"max_error": "big"}])
def test_bad_survey_options(small: TestClient, error, options: dict[str, Any]) -> None:
    error(post_file(small, geotiff(survey(20, 20)), options), 422, "InvalidInput")
    assert small.get("/v1/maps").json() == {"maps": []}
