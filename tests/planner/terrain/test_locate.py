"""Point location: dropping [x, y] onto the surface (SurfaceSolver.locate / .classify)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose

from planner.errors import InObstacle, OutsideMap
from planner.geodesic import SurfaceSolver
from planner.terrain import (
    FaceLocator,
    TerrainMesh,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)

# The tilted plane z = A x + B y + C on [X0, X0 + 10 DX] x [Y0, Y0 + 8 DY].
A, B, C = 0.3, -0.45, 2.0
X0, Y0, DX, DY = -2.0, 5.0, 0.7, 1.3
X1, Y1 = X0 + 10 * DX, Y0 + 8 * DY
# A rock and a box on the tilted plane; their corners lie on no mesh edge.
ROCK = np.array([[0.13, 7.31], [2.58, 7.02], [2.91, 9.87], [0.42, 10.16]])
BOX = np.array([[3.1, 6.2], [4.25, 6.2], [4.25, 8.1], [3.1, 8.1]])


def plane(xy: np.ndarray) -> np.ndarray:
    return A * xy[:, 0] + B * xy[:, 1] + C


def tilted_grid(**kw: Any) -> TerrainMesh:
    xs = X0 + DX * np.arange(11)
    ys = Y0 + DY * np.arange(9)
    z = A * xs[None, :] + B * ys[:, None] + C
    return terrain_from_heightmap(z, [DX, DY], origin=(X0, Y0), **kw)


def tilted_scatter(**kw: Any) -> TerrainMesh:
    rng = np.random.default_rng(42)
    corners = np.array([[X0, Y0], [X1, Y0], [X1, Y1], [X0, Y1]])
    xy = np.concatenate([corners, np.column_stack([rng.uniform(X0, X1, 150),
                                                   rng.uniform(Y0, Y1, 150)])])
    return terrain_from_points(np.column_stack([xy, plane(xy)]), **kw)


def tilted_mesh(**kw: Any) -> TerrainMesh:
    """A fan of four triangles round the centre, as an explicit mesh."""
    xy = np.array([[X0, Y0], [X1, Y0], [X1, Y1], [X0, Y1], [(X0 + X1) / 2, (Y0 + Y1) / 2]])
    faces = [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]
    return terrain_from_mesh(np.column_stack([xy, plane(xy)]), faces, **kw)


PLANES = {"grid": tilted_grid, "scatter": tilted_scatter, "mesh": tilted_mesh}

# On the rim of the rectangle, including its corners and points 1e-9 outside it.
RIM_POINTS = np.array([
    [X0, 7.7], [X1, 9.1], [0.35, Y0], [1.9, Y1],
    [X0, Y0], [X1, Y0], [X1, Y1], [X0, Y1],
    [X0 - 1e-9, 6.4], [X1 + 1e-9, 11.2], [3.3, Y0 - 1e-9], [-1.1, Y1 + 1e-9],
    [X0 - 1e-9, Y0 - 1e-9], [X1 + 1e-9, Y1 + 1e-9],
])
OUTSIDE_POINTS = np.array([
    [X0 - 1e-3, 7.7], [X1 + 0.5, 9.1], [0.35, Y0 - 0.01], [1.9, Y1 + 2.0],
    [X0 - 1.0, Y0 - 1.0], [100.0, -100.0],
])


def random_inside(rng: np.random.Generator, k: int) -> np.ndarray:
    return np.column_stack([rng.uniform(X0, X1, k), rng.uniform(Y0, Y1, k)])


@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_points_get_the_plane_height(build: Callable[..., TerrainMesh]) -> None:
    solver = SurfaceSolver(build())
    rng = np.random.default_rng(3)
    xy = random_inside(rng, 200)
    xyz = solver.locate(xy)
    assert xyz.shape == (200, 3)
    assert_allclose(xyz[:, :2], xy, atol=1e-12)
    assert_allclose(xyz[:, 2], plane(xy), atol=1e-12)
    # a given z is ignored: points are dropped vertically
    xyz_given = solver.locate(np.column_stack([xy, np.full(200, 99.0)]))
    assert_allclose(xyz_given, xyz, atol=0)


@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_rim_points_are_inside(build: Callable[..., TerrainMesh]) -> None:
    solver = SurfaceSolver(build())
    xyz, status = solver.classify(RIM_POINTS)
    assert status == ["ok"] * len(RIM_POINTS)
    assert_allclose(xyz[:, 2], plane(RIM_POINTS), atol=1e-8)
    assert_allclose(solver.locate(RIM_POINTS), xyz, atol=0)


@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_outside_points(build: Callable[..., TerrainMesh]) -> None:
    solver = SurfaceSolver(build())
    xyz, status = solver.classify(OUTSIDE_POINTS)
    assert status == ["outside_map"] * len(OUTSIDE_POINTS)
    assert np.isnan(xyz).all()


def test_scattered_rim_is_the_convex_hull() -> None:
    rng = np.random.default_rng(8)
    xy = rng.uniform(0.0, 10.0, (60, 2))
    solver = SurfaceSolver(terrain_from_points(np.column_stack([xy, np.zeros(60)])))
    hull = shapely.MultiPoint(xy).convex_hull
    ring = np.asarray(hull.exterior.coords)
    mid = 0.5 * (ring[:-1] + ring[1:])  # on hull edges
    centre = np.asarray(hull.centroid.coords[0])
    out = mid + 1e-3 * (mid - centre)  # just outside each hull edge
    probe = rng.uniform(0.0, 10.0, (300, 2))
    _, status = solver.classify(np.concatenate([ring[:-1], mid, out, probe]))
    n = len(ring) - 1
    assert status[:2 * n] == ["ok"] * (2 * n)
    assert status[2 * n:3 * n] == ["outside_map"] * n
    inside = shapely.contains_xy(hull.buffer(1e-9), probe[:, 0], probe[:, 1])
    assert status[3 * n:] == ["ok" if i else "outside_map" for i in inside]


def test_barycentric_height_on_rough_terrain(rough_grid: TerrainMesh) -> None:
    """z is the barycentric interpolation in the face holding the point; brute force over
    all faces (a point on an edge may pick either face: z is continuous there)."""
    t = rough_grid
    rng = np.random.default_rng(19)
    xy = rng.uniform(0.0, 8.0, (300, 2))
    loc = FaceLocator(t.vertices, t.faces, t.passable).locate(xy)
    p = t.vertices[t.faces]  # (M, 3, 3)
    e1, e2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    d = xy[:, None, :] - p[None, :, 0, :2]  # (K, M, 2)
    u = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
    v = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
    w = 1.0 - u - v
    holds = (u >= -1e-12) & (v >= -1e-12) & (w >= -1e-12)
    assert holds.any(axis=1).all()
    f = np.argmax(holds, axis=1)
    k = np.arange(len(xy))
    z = w[k, f] * p[f, 0, 2] + u[k, f] * p[f, 1, 2] + v[k, f] * p[f, 2, 2]
    assert_allclose(loc.xyz[:, 2], z, atol=1e-12)
    assert holds[k, loc.face].all()
    assert_allclose(loc.bary.sum(axis=1), 1.0)
    assert (loc.bary >= 0).all()


# ----------------------------------------------------------------- obstacles

@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_obstacle_inside_and_rim(build: Callable[..., TerrainMesh]) -> None:
    terrain = build(obstacles=[ROCK, BOX])
    blocked = shapely.union_all([shapely.Polygon(ROCK), shapely.Polygon(BOX)])
    tri = terrain.vertices[terrain.faces[~terrain.passable]][:, :, :2]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert_allclose(area, blocked.area, rtol=0, atol=1e-9)  # the cut follows the rims exactly
    solver = SurfaceSolver(terrain)
    inside = np.array([[1.5, 8.5], [0.5, 7.6], [2.6, 9.6], [3.2, 6.3], [4.2, 8.0]])
    assert shapely.contains_xy(blocked, inside[:, 0], inside[:, 1]).all()
    # points exactly on a rim: the corners, and points on the box's axis-parallel sides
    rim = np.concatenate([ROCK, BOX, [[3.1, 7.0], [4.25, 6.9], [3.7, 6.2], [3.33, 8.1]]])
    xyz, status = solver.classify(np.concatenate([inside, rim]))
    assert status == ["in_obstacle"] * len(inside) + ["ok"] * len(rim)
    assert np.isnan(xyz[:len(inside)]).all()
    assert_allclose(xyz[len(inside):, 2], plane(rim), atol=1e-9)
    assert_allclose(solver.locate(rim), xyz[len(inside):], atol=0)


# Points on the rock's slanted sides as floating point computes them: within 1e-15 of
# the rim, some a rounding error inside.  The last one is a point of a route the solver
# returned (tilted grid, route([-1.0, 8.5], [3.9, 8.7])).
ROUNDED_RIM = np.concatenate([
    0.5 * (ROCK + np.roll(ROCK, -1, axis=0)),
    ROCK + 0.3 * (np.roll(ROCK, -1, axis=0) - ROCK),
])


def test_regression_rounded_obstacle_rim_point_is_in_obstacle() -> None:
    solver = SurfaceSolver(tilted_grid(obstacles=[ROCK]))
    rock = shapely.Polygon(ROCK)
    path = solver.route([-1.0, 8.5], [3.9, 8.7]).points
    on_rim = path[shapely.distance(rock.boundary, shapely.points(path[:, :2])) < 1e-12]
    points = np.concatenate([ROUNDED_RIM, on_rim[:, :2]])
    assert (shapely.distance(rock.boundary, shapely.points(points)) < 1e-14).all()
    _, status = solver.classify(points)
    assert status == ["ok"] * len(points)


def test_steep_face_is_in_obstacle() -> None:
    z = np.tile(np.array([0.0, 0.0, 3.0, 3.0]), (3, 1))  # a 71.6 degree step in x in [1, 2]
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0, max_slope_deg=40.0))
    _, status = solver.classify([[0.5, 1.0], [1.5, 1.0], [2.5, 1.0], [1.0, 1.0], [2.0, 0.3]])
    assert status == ["ok", "in_obstacle", "ok", "ok", "ok"]


def test_regression_point_beside_obstacle_corner_on_mesh_edge_is_ok() -> None:
    ring = [[2.5, 4.0], [5.5, 4.0], [5.5, 6.0], [2.5, 6.0]]
    solver = SurfaceSolver(terrain_from_heightmap(np.zeros((11, 11)), 1.0, obstacles=[ring]))
    _, status = solver.classify([[2.2, 4.5], [5.8, 5.5], [4.0, 3.8]])
    assert status == ["ok", "ok", "ok"]


# -------------------------------------------------------------------- errors

def test_locate_raises_for_the_first_bad_point() -> None:
    solver = SurfaceSolver(tilted_grid(obstacles=[ROCK]))
    good = [0.0, 6.0]
    with pytest.raises(OutsideMap) as out:
        solver.locate([good, good, [X1 + 1.0, 6.0], [1.5, 8.5]])
    assert out.value.detail == {"field": "points", "index": 2}
    assert out.value.code == "OutsideMap"
    assert "points[2]" in out.value.message
    with pytest.raises(InObstacle) as obs:
        solver.locate([good, [1.5, 8.5], [X1 + 1.0, 6.0]])
    assert obs.value.detail == {"field": "points", "index": 1, "cause": "obstacle"}
    assert obs.value.code == "InObstacle"
    assert "points[1]" in obs.value.message


def test_route_and_matrix_name_the_bad_point() -> None:
    solver = SurfaceSolver(tilted_grid(obstacles=[ROCK]))
    good = [0.0, 6.0]
    with pytest.raises(OutsideMap) as out:
        solver.route(good, [X0 - 1.0, 6.0])
    assert out.value.detail["index"] == 1
    with pytest.raises(InObstacle) as obs:
        solver.route([1.5, 8.5], good)
    assert obs.value.detail["index"] == 0
    with pytest.raises(OutsideMap) as out:
        solver.matrix([good, [X0 - 1.0, 6.0]])
    assert out.value.detail == {"field": "sources", "index": 1}
    with pytest.raises(InObstacle) as obs:
        solver.matrix([good], [good, good, [1.5, 8.5]])
    assert obs.value.detail == {"field": "destinations", "index": 2, "cause": "obstacle"}


@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_bucket_grid_holds_each_face_in_every_cell_its_box_touches(
        build: Callable[..., TerrainMesh]) -> None:
    terrain = build()
    loc = FaceLocator(terrain.vertices, terrain.faces, terrain.passable)
    state = loc.arrays()
    tri = terrain.vertices[terrain.faces][:, :, :2]
    i0 = loc._cell_index(tri.min(axis=1) - loc._eps)
    i1 = loc._cell_index(tri.max(axis=1) + loc._eps)
    width, n_cells = int(state["_shape"][0]), int(np.prod(state["_shape"]))
    expected: list[list[int]] = [[] for _ in range(n_cells)]
    for f in range(terrain.n_faces):  # faces in order, so each cell's list is too
        for cy in range(i0[f, 1], i1[f, 1] + 1):
            for cx in range(i0[f, 0], i1[f, 0] + 1):
                expected[cy * width + cx].append(f)
    ptr, cell_faces = state["_cell_ptr"], state["_cell_faces"]
    assert ptr[0] == 0 and ptr[-1] == len(cell_faces)
    assert [cell_faces[ptr[c]:ptr[c + 1]].tolist() for c in range(n_cells)] == expected
