"""``hillshade.png`` and the ``/viewer`` page on a real app."""

from __future__ import annotations

import io
import re

import numpy as np
from fastapi.testclient import TestClient
from PIL import Image

from planner.terrain import TerrainMesh, hillshade
from service.usecases.pictures import STATIC_FILES


def picture(response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(response.content)).convert("RGBA"))


def test_hillshade_draws_the_map_and_its_rock(client: TestClient, map_id: str) -> None:
    rgba = picture(client.get(f"/v1/maps/{map_id}/hillshade.png", params={"width": 190}))
    assert rgba.shape == (190, 190, 4)  # the 19 x 19 map is square
    assert (rgba[..., 3] == 255).all()  # the heightmap covers its whole extent
    # the rock spans x, y in [8, 11]: pixels 80..110, rows counted from the north
    rock = rgba[190 - 105:190 - 85, 85:105, :3].astype(int)
    ground = rgba[10:40, 10:40, :3].astype(int)
    assert (rock[..., 0] - rock[..., 1] > 50).all()  # dark red
    assert (np.abs(ground[..., 0] - ground[..., 1]) < 30).all()  # sand, not red


def test_the_png_is_the_direct_rendering_at_every_width(client: TestClient,
                                                        map_id: str) -> None:
    services = client.app.state.services  # type: ignore[attr-defined]
    _, arrays = services.store.load_arrays(map_id)
    terrain = TerrainMesh.from_arrays(arrays)
    # from the store, then from the kept shading, then from the solver's own terrain
    for width in (190, 57, 4096):
        rgba = picture(client.get(f"/v1/maps/{map_id}/hillshade.png", params={"width": width}))
        assert np.array_equal(rgba, hillshade(terrain, width)), width
    assert client.post(f"/v1/maps/{map_id}/route", json={"from": [1, 1], "to": [3, 3]}
                       ).status_code == 200
    assert services.solvers.loaded_terrain(map_id) is not None
    services.hillshades.evict(map_id)
    rgba = picture(client.get(f"/v1/maps/{map_id}/hillshade.png", params={"width": 301}))
    assert np.array_equal(rgba, hillshade(terrain, 301))


def test_steep_faces_are_tinted(client: TestClient, body) -> None:
    steep = client.post("/v1/maps", json=body("steep", obstacles=False, max_slope_deg=8.0))
    meta = steep.json()
    assert 0 < meta["passable_faces"] < meta["faces"]
    rgba = picture(client.get(f"/v1/maps/{meta['map_id']}/hillshade.png",
                              params={"width": 100})).astype(int)
    red = (rgba[..., 0] - rgba[..., 1]) > 40
    share = red.mean()
    expected = 1 - meta["passable_faces"] / meta["faces"]
    assert abs(share - expected) < 0.1  # about the share of impassable faces


def test_hillshade_errors(client: TestClient, map_id: str, error) -> None:
    error(client.get("/v1/maps/m_000000000000/hillshade.png"), 404, "MapNotFound")
    for width in (0, 5000, "wide"):
        error(client.get(f"/v1/maps/{map_id}/hillshade.png", params={"width": width}),
              422, "InvalidInput")


def test_viewer_is_served_with_its_assets_and_nothing_from_outside(client: TestClient,
                                                                   error) -> None:
    page = client.get("/viewer")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert '<script src="/viewer/viewer.js">' in page.text
    for name, media in STATIC_FILES.items():
        r = client.get(f"/viewer/{name}" if name != "viewer.html" else "/viewer")
        assert r.status_code == 200 and r.headers["content-type"] == media
        # no CDN, no font service, no outside URL of any kind (the SVG namespace is a
        # name, never fetched)
        text = r.text.replace("http://www.w3.org/2000/svg", "")
        assert re.findall(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text) == [], name
    error(client.get("/viewer/secrets.txt"), 404, "NotFound")
    error(client.get("/viewer/..%2Fapp.py"), 404, "NotFound")
