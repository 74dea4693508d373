"""``POST /v1/maps/import``: terrain files written here with the libraries made for them.

Each file is compared with the JSON upload of the same terrain: same map id, same
stored mesh.  Broken or unsupported files are 422 ``InvalidInput`` and store nothing.
"""

from __future__ import annotations

import io
import json
from typing import Any

import laspy
import numpy as np
import pytest
import rasterio
import trimesh
from fastapi.testclient import TestClient
from rasterio.transform import Affine

ROWS, COLS = 12, 15
DX, DY = 0.5, 0.25
ORIGIN = (10.0, 20.0)
OPTIONS = {"name": "dem", "obstacles": [{"id": "rock", "polygon": [[12, 21], [13, 21],
                                                                    [13, 22]]}],
           "max_slope_deg": 40.0}


def heights(rows: int = ROWS, cols: int = COLS) -> np.ndarray:
    """``z[row][col]`` of a smooth terrain, exactly representable in float32 and in text."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    z = 0.5 * np.sin(c / 3.0) * np.cos(r / 4.0) + 0.01 * r
    return np.round(z * 256) / 256  # 8 decimals at most: exact in an OBJ file too


def geotiff(z: np.ndarray, *, north_up: bool = True, nodata: float | None = None,
            dtype: str = "float64") -> bytes:
    """A GeoTIFF of heights ``z`` in the contract's convention (row 0 at ``ORIGIN[1]``)."""
    rows, cols = z.shape
    west = ORIGIN[0] - DX / 2
    if north_up:  # the usual DEM: row 0 is the north edge, pixel height negative
        band = z[::-1]
        transform = Affine(DX, 0.0, west, 0.0, -DY, ORIGIN[1] + (rows - 1) * DY + DY / 2)
    else:
        band = z
        transform = Affine(DX, 0.0, west, 0.0, DY, ORIGIN[1] - DY / 2)
    memory = rasterio.MemoryFile()
    with memory.open(driver="GTiff", width=cols, height=rows, count=1, dtype=dtype,
                     transform=transform, crs="EPSG:32633", nodata=nodata) as ds:
        ds.write(band.astype(dtype), 1)
    return bytes(memory.read())


def mesh_body() -> tuple[np.ndarray, np.ndarray]:
    """A small terrain mesh: vertices (N, 3), faces (M, 3)."""
    z = heights(6, 7)
    rows, cols = z.shape
    yy, xx = np.meshgrid(np.arange(rows) * DY, np.arange(cols) * DX, indexing="ij")
    vertices = np.column_stack([xx.ravel(), yy.ravel(), z.ravel()])
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + cols + 1], 1),
                            np.stack([a, a + cols + 1, a + cols], 1)])
    return vertices, faces


def post_file(client: TestClient, name: str, data: bytes, options: Any = None) -> Any:
    form = {} if options is None else {"options": json.dumps(options)}
    return client.post("/v1/maps/import", files={"file": (name, data)}, data=form)


def stored(client: TestClient, map_id: str) -> dict[str, np.ndarray]:
    _, arrays = client.app.state.services.store.load_arrays(map_id)  # type: ignore[attr-defined]
    return dict(arrays)


def assert_same_as_json(client: TestClient, imported: Any, json_body: dict[str, Any]) -> None:
    """The imported map equals the JSON upload's: id, metadata and stored arrays."""
    assert imported.status_code == 201, imported.text
    meta = imported.json()
    arrays = stored(client, meta["map_id"])
    assert client.delete(f"/v1/maps/{meta['map_id']}").status_code == 204
    again = client.post("/v1/maps", json=json_body)
    assert again.status_code == 201, again.text
    other = again.json()
    assert {k: v for k, v in other.items() if k != "created_at"} == \
        {k: v for k, v in meta.items() if k != "created_at"}
    json_arrays = stored(client, other["map_id"])
    assert set(arrays) == set(json_arrays)
    for key, value in arrays.items():
        np.testing.assert_array_equal(value, json_arrays[key], err_msg=key)


@pytest.mark.parametrize("north_up", [True, False])
def test_geotiff_equals_the_json_heightmap(client: TestClient, north_up: bool) -> None:
    z = heights()
    r = post_file(client, "dem.tif", geotiff(z, north_up=north_up), OPTIONS)
    assert r.json()["source"] == "heightmap"
    assert r.json()["bounds"]["min"][:2] == list(ORIGIN)
    body = {**OPTIONS, "heightmap": {"z": z.tolist(), "spacing": [DX, DY],
                                     "origin": list(ORIGIN)}}
    assert_same_as_json(client, r, body)


def test_geotiff_nodata_cells_are_impassable(client: TestClient) -> None:
    z = heights().astype(np.float32).astype(np.float64)
    hole = z.copy()
    hole[4:7, 5:9] = -9999.0  # a block of nodata cells, away from the rim
    r = post_file(client, "hole.tiff", geotiff(hole, nodata=-9999.0, dtype="float32"))
    assert r.status_code == 201, r.text
    meta = r.json()
    full = post_file(client, "full.tiff", geotiff(z, dtype="float32")).json()
    assert full["map_id"] != meta["map_id"]
    # exactly the faces touching one of the 3x4 nodata nodes are impassable
    assert meta["faces"] == full["faces"] == 2 * (ROWS - 1) * (COLS - 1)
    arrays = stored(client, meta["map_id"])
    vertices, faces = arrays["vertices"], arrays["faces"]
    row = np.rint((vertices[:, 1] - ORIGIN[1]) / DY).astype(int)
    col = np.rint((vertices[:, 0] - ORIGIN[0]) / DX).astype(int)
    nodata = (hole == -9999.0)[row, col]
    np.testing.assert_array_equal(arrays["passable"], ~nodata[faces].any(axis=1))
    assert full["passable_faces"] == full["faces"]
    assert 2 * 6 < full["faces"] - meta["passable_faces"] <= 2 * 20
    # nodata heights do not leak into the map: they were filled from their neighbours
    assert meta["bounds"]["min"][2] >= z.min()
    x = ORIGIN[0] + 6.5 * DX
    y = ORIGIN[1] + 5.0 * DY
    inside = client.post(f"/v1/maps/{meta['map_id']}/route",
                         json={"from": [ORIGIN[0], ORIGIN[1]], "to": [x, y]})
    assert inside.status_code == 422 and inside.json()["code"] == "InObstacle", inside.text
    around = client.post(f"/v1/maps/{meta['map_id']}/route",
                         json={"from": [ORIGIN[0], ORIGIN[1] + 5 * DY],
                               "to": [ORIGIN[0] + 14 * DX, ORIGIN[1] + 5 * DY]})
    assert around.status_code == 200, around.text
    direct = client.post(f"/v1/maps/{full['map_id']}/route",
                         json={"from": [ORIGIN[0], ORIGIN[1] + 5 * DY],
                               "to": [ORIGIN[0] + 14 * DX, ORIGIN[1] + 5 * DY]})
    assert around.json()["distance"] > direct.json()["distance"]


@pytest.mark.parametrize("file_type", ["ply", "obj", "stl"])
def test_mesh_files_equal_the_json_mesh(client: TestClient, file_type: str) -> None:
    vertices, faces = mesh_body()
    exported = trimesh.Trimesh(vertices, faces, process=False).export(file_type=file_type)
    data = exported.encode() if isinstance(exported, str) else exported
    if file_type == "stl":
        # STL stores each facet's corners; equal corners merge, numbered by first use
        first = np.unique(faces.ravel(), return_index=True)[1]
        order = faces.ravel()[np.sort(first)]
        rank = np.empty(len(vertices), dtype=np.int64)
        rank[order] = np.arange(len(order))
        vertices, faces = vertices[order], rank[faces]
    r = post_file(client, f"site.{file_type.upper()}", data, {"name": "mesh"})
    assert r.json()["source"] == "mesh"
    body = {"name": "mesh", "mesh": {"vertices": vertices.tolist(), "faces": faces.tolist()}}
    assert_same_as_json(client, r, body)


@pytest.mark.parametrize("suffix", ["las", "laz"])
def test_point_clouds_equal_the_json_points(client: TestClient, suffix: str) -> None:
    rng = np.random.default_rng(7)
    xy = rng.uniform(0.0, 20.0, size=(300, 2))
    z = np.sin(xy[:, 0] / 4.0) + 0.1 * xy[:, 1]
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([0.0, 0.0, 0.0])
    cloud = laspy.LasData(header)
    cloud.x, cloud.y, cloud.z = xy[:, 0], xy[:, 1], z
    buffer = io.BytesIO()
    cloud.write(buffer, do_compress=suffix == "laz")
    r = post_file(client, f"scan.{suffix}", buffer.getvalue(), {"max_slope_deg": 60.0})
    assert r.json()["source"] == "points"
    back = laspy.read(io.BytesIO(buffer.getvalue()))
    points = np.column_stack([back.x, back.y, back.z])
    np.testing.assert_allclose(points[:, :2], xy, atol=0.001)  # the file's own precision
    assert_same_as_json(client, r, {"points": points.tolist(), "max_slope_deg": 60.0})


def _bad_files() -> list[tuple[str, bytes, str]]:
    tif = geotiff(heights())
    vertices, faces = mesh_body()
    ply = trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply")
    return [
        ("dem.tif", tif[: len(tif) // 2], "cannot be read"),
        ("dem.tif", b"", "empty"),
        ("dem.tif", bytes(ply), "cannot be read"),
        ("dem.txt", tif, "unsupported"),
        ("dem", tif, "unsupported"),
        ("site.ply", bytes(ply)[: len(ply) // 3], "cannot be read"),
        ("site.obj", b"this is not a mesh\n", "no triangles"),
        ("site.stl", b"", "empty"),
        ("scan.las", b"LASF" + bytes(200), "cannot be read"),
        ("scan.laz", tif, "cannot be read"),
    ]


@pytest.mark.parametrize(("name", "data", "says"), _bad_files(),
                         ids=[f"{n}-{i}" for i, (n, _, _) in enumerate(_bad_files())])
def test_broken_files_are_invalid_input_and_store_nothing(client: TestClient, error, name: str,
                                                         data: bytes, says: str) -> None:
    body = error(post_file(client, name, data), 422, "InvalidInput")
    assert says in body["message"], body
    assert client.get("/v1/maps").json() == {"maps": []}


@pytest.mark.parametrize("options", ['{"name": 3}', "not json", '{"colour": "red"}',
                                     '{"max_slope_deg": 100}'])
def test_bad_options_are_invalid_input(client: TestClient, error, options: str) -> None:
    r = client.post("/v1/maps/import", files={"file": ("dem.tif", geotiff(heights()))},
                    data={"options": options})
    error(r, 422, "InvalidInput")
    assert client.get("/v1/maps").json() == {"maps": []}


def test_import_needs_a_form_and_a_file(client: TestClient, error) -> None:
    error(client.post("/v1/maps/import", json={"file": "dem.tif"}), 422, "InvalidInput")
    no_file = client.post("/v1/maps/import", files={"options": (None, "{}")})
    assert "file" in json.dumps(error(no_file, 422, "InvalidInput")["detail"])
    error(client.post("/v1/maps/import", content=b"not a form",
                      headers={"content-type": "multipart/form-data; boundary=x"}),
          400, "InvalidInput")
    assert client.get("/v1/maps").json() == {"maps": []}


def test_import_is_idempotent(client: TestClient) -> None:
    data = geotiff(heights())
    first, second = post_file(client, "a.tif", data), post_file(client, "b.tif", data)
    assert (first.status_code, second.status_code) == (201, 200)
    assert first.json() == second.json()


def test_a_real_dem_equals_its_json_heightmap(client: TestClient) -> None:
    """matplotlib's Jacksboro fault DEM (SRTM, 3 arc-seconds), written as a metric GeoTIFF."""
    from matplotlib import cbook

    dem = cbook.get_sample_data("jacksboro_fault_dem.npz")
    elevation = np.asarray(dem["elevation"], dtype=np.int16)  # row 0 is the north edge
    rows, cols = elevation.shape
    lat = np.radians(36.6)
    dx = float(dem["dx"]) * 111_320.0 * np.cos(lat)  # degrees to metres, near enough
    dy = float(dem["dy"]) * 110_574.0
    memory = rasterio.MemoryFile()
    with memory.open(driver="GTiff", width=cols, height=rows, count=1, dtype="int16",
                     transform=Affine(dx, 0.0, 0.0, 0.0, -dy, rows * dy), nodata=-32768) as ds:
        ds.write(elevation, 1)
    r = post_file(client, "jacksboro.tif", bytes(memory.read()), {"name": "jacksboro"})
    assert r.status_code == 201, r.text
    meta = r.json()
    assert (meta["vertices"], meta["passable_faces"]) == (rows * cols, meta["faces"])
    assert meta["bounds"]["min"][2] == elevation.min()
    assert meta["bounds"]["max"][2] == elevation.max()
    body = {"name": "jacksboro", "heightmap": {
        "z": elevation[::-1].astype(float).tolist(), "spacing": [dx, dy],
        "origin": [dx / 2, rows * dy - dy * (rows - 0.5)]}}
    assert_same_as_json(client, r, body)


@pytest.mark.parametrize("name", ["dem.tif", "scan.las"])
def test_too_many_samples_is_too_big(make_app, error, name: str) -> None:
    if name.endswith(".tif"):
        data = geotiff(heights())
    else:
        cloud = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
        xy = np.random.default_rng(1).uniform(0, 5, size=(200, 2))
        cloud.x, cloud.y, cloud.z = xy[:, 0], xy[:, 1], xy[:, 0] * 0.1
        buffer = io.BytesIO()
        cloud.write(buffer)
        data = buffer.getvalue()
    with TestClient(make_app(max_map_vertices=100)) as c:
        error(post_file(c, name, data), 413, "TooBig")
        assert c.get("/v1/maps").json() == {"maps": []}
