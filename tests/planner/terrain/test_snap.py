"""Snapping points in closed ground to the nearest passable surface point."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose

from planner.errors import InObstacle
from planner.terrain import FaceLocator, TerrainMesh, face_slopes_deg, terrain_from_heightmap
from planner.terrain.causes import derive_causes
from planner.terrain.snap import PassableSnapper, nearest_on_triangles, place_points

# a 12 x 12 grid of unit cells, hills, a 14-degree limit and a square obstacle
SIZE = 12
OBSTACLE = np.array([[3.3, 3.4], [7.6, 3.1], [7.2, 7.7], [3.6, 6.9]])


@pytest.fixture(scope="module")
def terrain() -> TerrainMesh:
    rng = np.random.default_rng(24)
    ax = np.arange(SIZE, dtype=float)
    z = 0.9 * np.sin(0.8 * ax[None, :]) * np.cos(0.6 * ax[:, None]) + \
        rng.normal(0.0, 0.05, (SIZE, SIZE))
    return terrain_from_heightmap(z, 1.0, obstacles=[OBSTACLE], max_slope_deg=14.0)


def brute_force(terrain: TerrainMesh, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the passable surface and the nearest point, by shapely, face by face."""
    tri = terrain.vertices[terrain.faces[terrain.passable]][:, :, :2]
    polygons = shapely.polygons(np.concatenate([tri, tri[:, :1]], axis=1))
    dist, near = [], []
    for p in xy:
        point = shapely.Point(p)
        d = shapely.distance(polygons, point)
        best = int(np.argmin(d))
        dist.append(float(d[best]))
        near.append(shapely.get_coordinates(shapely.shortest_line(polygons[best], point))[0])
    return np.array(dist), np.array(near)


def plane_z(terrain: TerrainMesh, face: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Height at ``xy`` on the plane of each ``face``."""
    corners = terrain.vertices[terrain.faces[face]]
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    n = np.cross(b - a, c - a)
    return a[:, 2] - (n[:, 0] * (xy[:, 0] - a[:, 0]) + n[:, 1] * (xy[:, 1] - a[:, 1])) / n[:, 2]


def closed_points(terrain: TerrainMesh, n: int, seed: int) -> np.ndarray:
    """``n`` seeded points at the centres of closed faces (obstacle and slope)."""
    closed = np.flatnonzero(~terrain.passable)
    rng = np.random.default_rng(seed)
    pick = rng.choice(closed, size=min(n, len(closed)), replace=False)
    w = rng.dirichlet(np.ones(3), size=len(pick))
    return np.einsum("fk,fkd->fd", w, terrain.vertices[terrain.faces[pick]][:, :, :2])


def test_the_snapped_point_is_the_exact_nearest_passable_point(terrain: TerrainMesh) -> None:
    assert 0 < terrain.n_passable < terrain.n_faces
    xy = closed_points(terrain, 60, seed=1)
    snapper = PassableSnapper(terrain.vertices, terrain.faces, terrain.passable)
    got = snapper.snap(xy, radius=100.0)
    dist, near = brute_force(terrain, xy)
    assert got.found.all()
    assert_allclose(got.distance, dist, rtol=0, atol=1e-9)
    assert_allclose(np.linalg.norm(got.xyz[:, :2] - xy, axis=1), got.distance, atol=1e-12)
    # where the nearest point is unique, it is the brute force's one
    assert_allclose(got.xyz[:, :2], near, atol=1e-7)
    # on the surface: on a passable face, at that face's height
    assert terrain.passable[got.face].all()
    assert_allclose(got.xyz[:, 2], plane_z(terrain, got.face, got.xyz[:, :2]), atol=1e-9)
    # and not merely the nearest vertex of the passable ground
    used = np.unique(terrain.faces[terrain.passable])
    vertex_d = np.min(np.linalg.norm(terrain.vertices[used, None, :2] - xy[None], axis=2), axis=0)
    assert (got.distance < vertex_d - 1e-6).any()


def test_points_beyond_the_radius_stay_where_they_are(terrain: TerrainMesh) -> None:
    xy = closed_points(terrain, 40, seed=2)
    dist, _ = brute_force(terrain, xy)
    radius = float(np.median(dist))
    got = PassableSnapper(terrain.vertices, terrain.faces, terrain.passable).snap(xy, radius)
    assert_allclose(got.found, dist <= radius)
    assert (got.distance[got.found] <= radius).all()
    assert np.isnan(got.xyz[~got.found]).all() and (got.face[~got.found] == -1).all()
    assert np.isinf(got.distance[~got.found]).all()


def test_radius_zero_moves_nothing(terrain: TerrainMesh) -> None:
    xy = closed_points(terrain, 20, seed=3)
    got = PassableSnapper(terrain.vertices, terrain.faces, terrain.passable).snap(xy, 0.0)
    assert not got.found.any()


def test_a_passable_point_stays_put(terrain: TerrainMesh) -> None:
    open_face = np.flatnonzero(terrain.passable)[:5]
    xy = terrain.vertices[terrain.faces[open_face]][:, :, :2].mean(axis=1)
    got = PassableSnapper(terrain.vertices, terrain.faces, terrain.passable).snap(xy, 1.0)
    assert_allclose(got.distance, 0.0, atol=0)
    assert_allclose(got.xyz[:, :2], xy, atol=0)


def test_no_passable_ground_snaps_nothing() -> None:
    flat = terrain_from_heightmap(np.zeros((3, 3)), 1.0)
    got = PassableSnapper(flat.vertices, flat.faces, np.zeros(flat.n_faces, bool)).snap(
        [[1.0, 1.0]], 10.0)
    assert not got.found.any()


def test_nearest_on_triangles_matches_shapely() -> None:
    rng = np.random.default_rng(7)
    tri = rng.uniform(-1.0, 1.0, (200, 3, 2))
    p = rng.uniform(-2.0, 2.0, (200, 2))
    q, bary = nearest_on_triangles(p, tri)
    polygons = shapely.polygons(np.concatenate([tri, tri[:, :1]], axis=1))
    expected = shapely.distance(polygons, shapely.points(p))
    assert_allclose(np.linalg.norm(q - p, axis=1), expected, atol=1e-12)
    assert_allclose(np.einsum("pk,pkd->pd", bary, tri), q, atol=1e-12)
    assert_allclose(bary.sum(axis=1), 1.0) and (bary >= -1e-12).all()


def locator_classify(terrain: TerrainMesh):
    """A surface's classification from its face locator (no obstacle polygon test)."""
    locator = FaceLocator(terrain.vertices, terrain.faces, terrain.passable)

    def classify(xy: np.ndarray):
        loc = locator.locate(xy)
        status = ["outside_map" if f < 0 else "ok" if p else "in_obstacle"
                  for f, p in zip(loc.face, loc.passable, strict=True)]
        xyz = np.where(loc.passable[:, None], loc.xyz, np.nan)
        return loc.face, xyz, status

    return classify


def test_placing_points_names_causes_and_moves_within_the_radius(terrain: TerrainMesh) -> None:
    causes = derive_causes(terrain.vertices, terrain.faces, terrain.passable, terrain.obstacles,
                           face_slopes_deg(terrain.vertices, terrain.faces) > 14.0 + 1e-9)
    open_face = terrain.faces[np.flatnonzero(terrain.passable)[0]]
    xy = np.vstack([closed_points(terrain, 30, seed=4),
                    terrain.vertices[open_face][:, :2].mean(axis=0, keepdims=True),
                    [[-3.0, 2.0]]])
    snapper = PassableSnapper(terrain.vertices, terrain.faces, terrain.passable)
    dist, _ = brute_force(terrain, xy[:30])
    radius = float(np.median(dist))
    placed = place_points(xy, locator_classify(terrain), causes, lambda: snapper, radius)
    assert placed.status[-1] == "outside_map" and placed.cause[-1] is None
    assert placed.status[-2] == "ok" and not placed.moved[-2] and placed.cause[-2] is None
    c = {"obstacle", "slope"}
    assert set(placed.cause[:30]) == c
    assert (placed.moved[:30] == (dist <= radius)).all()
    assert_allclose(placed.distance[:30][placed.moved[:30]], dist[dist <= radius], atol=1e-7)
    assert [s == "ok" for s in placed.status[:30]] == (dist <= radius).tolist()
    with pytest.raises(InObstacle) as error:
        placed.check("points", xy)
    assert error.value.detail["cause"] in c
    nothing = place_points(xy, locator_classify(terrain), causes, lambda: snapper, 0.0)
    assert not nothing.moved.any() and nothing.status[:30] == ["in_obstacle"] * 30
