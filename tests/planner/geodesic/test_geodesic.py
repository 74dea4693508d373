"""Surface-optimal paths (planner.geodesic): closed-form surfaces and the invariants every
result must have (GEODESIC.md, "Properties every result must have")."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import networkx as nx
import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose

from planner.errors import InvalidInput, Unreachable
from planner.geodesic import METHODS, SurfacePath, SurfaceSolver, distance_matrix, shortest_path
from planner.terrain import (
    TerrainMesh,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)

RTOL = 1e-9

# ------------------------------------------------------------------- helpers


def polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def assert_on_surface(terrain: TerrainMesh, points: np.ndarray, tol: float = 1e-9) -> None:
    """Every two consecutive points lie in one passable face (closed triangle, on its
    plane), so the segment between them runs on the surface."""
    faces = terrain.faces[terrain.passable]
    p = terrain.vertices[faces]  # (F, 3, 3)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    normal = np.cross(e1, e2)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = float(np.ptp(terrain.vertices, axis=0).max())

    def holds(q: np.ndarray) -> np.ndarray:
        d = q[None, :] - p[:, 0]
        u = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
        v = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
        off = np.abs(np.einsum("fd,fd->f", d, normal))
        return (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol) & (off <= tol * scale)

    for k in range(len(points) - 1):
        both = holds(points[k]) & holds(points[k + 1])
        assert both.any(), f"segment {k} {points[k]} -> {points[k + 1]} shares no passable face"


def assert_avoids_obstacles(terrain: TerrainMesh, points: np.ndarray) -> None:
    """No point and no segment midpoint strictly (by more than 1e-9) inside an obstacle."""
    mids = 0.5 * (points[:-1] + points[1:])
    probe = np.concatenate([points, mids])[:, :2]
    for ring in terrain.obstacles:
        core = shapely.Polygon(ring).buffer(-1e-9)
        inside = shapely.contains_xy(core, probe[:, 0], probe[:, 1])
        assert not inside.any(), f"{probe[inside][:3]} inside obstacle {ring.tolist()}"


def assert_collinear(points: np.ndarray, tol: float = 1e-9) -> None:
    a, b = points[0], points[-1]
    u = (b - a) / np.linalg.norm(b - a)
    off = (points - a) - np.outer((points - a) @ u, u)
    assert np.linalg.norm(off, axis=1).max() <= tol * max(1.0, float(np.abs(points).max()))


def straight(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(b) - np.asarray(a)))


# ----------------------------------------------------------- flat planes

def flat_grid() -> TerrainMesh:
    return terrain_from_heightmap(np.zeros((7, 9)), [1.5, 1.0], origin=(2.0, -3.0))


def tilted_grid() -> TerrainMesh:
    xs, ys = 2.0 + 1.5 * np.arange(9), -3.0 + np.arange(7)
    return terrain_from_heightmap(0.4 * xs[None, :] - 0.7 * ys[:, None] + 1.0, [1.5, 1.0],
                                  origin=(2.0, -3.0))


def tilted_scatter() -> TerrainMesh:
    rng = np.random.default_rng(4)
    corners = np.array([[2.0, -3.0], [14.0, -3.0], [14.0, 3.0], [2.0, 3.0]])
    xy = np.concatenate([corners, np.column_stack([rng.uniform(2, 14, 80),
                                                   rng.uniform(-3, 3, 80)])])
    return terrain_from_points(np.column_stack([xy, 0.4 * xy[:, 0] - 0.7 * xy[:, 1] + 1.0]))


def tilted_fan() -> TerrainMesh:
    xy = np.array([[2.0, -3.0], [14.0, -3.0], [14.0, 3.0], [2.0, 3.0], [7.0, 0.5]])
    faces = [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]
    return terrain_from_mesh(np.column_stack([xy, 0.4 * xy[:, 0] - 0.7 * xy[:, 1] + 1.0]),
                             faces)


PLANES = {"flat_grid": flat_grid, "tilted_grid": tilted_grid,
          "tilted_scatter": tilted_scatter, "tilted_fan": tilted_fan}


@pytest.mark.parametrize("build", PLANES.values(), ids=PLANES.keys())
def test_plane_distance_is_the_straight_line(build: Callable[[], TerrainMesh]) -> None:
    terrain = build()
    solver = SurfaceSolver(terrain)
    rng = np.random.default_rng(12)
    xy = np.column_stack([rng.uniform(2, 14, 16), rng.uniform(-3, 3, 16)])
    corners = terrain.vertices[[0, terrain.n_vertices - 1, 1, terrain.n_vertices // 2], :2]
    xy = np.concatenate([xy, corners])  # vertex to vertex too
    xyz = solver.locate(xy)
    for i, j in zip(range(0, len(xy), 2), range(1, len(xy), 2), strict=True):
        path = solver.route(xy[i], xy[j])
        assert path.method == "extended"
        assert_allclose(path.distance, straight(xyz[i], xyz[j]), rtol=RTOL)
        assert_allclose(path.points[[0, -1]], xyz[[i, j]], atol=1e-12)
        assert_collinear(path.points)  # 2 points, or more along the line
        assert_on_surface(terrain, path.points)
        assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)
    m = solver.matrix(xy)
    want = np.linalg.norm(xyz[:, None] - xyz[None, :], axis=2)
    assert_allclose(m, want, rtol=RTOL, atol=1e-12)


def test_plane_dijkstra_follows_edges() -> None:
    solver = SurfaceSolver(flat_grid())
    # along a grid line the edges are the straight line; across cells they are not
    along = solver.route([2.0, -2.0], [14.0, -2.0], method="dijkstra")
    assert along.method == "dijkstra"
    assert_allclose(along.distance, 12.0, rtol=RTOL)
    a, b = [2.0, -3.0], [6.5, -1.0]
    across = solver.route(a, b, method="dijkstra")
    # two cell diagonals and one cell side
    assert_allclose(across.distance, 2 * np.hypot(1.5, 1.0) + 1.5, rtol=RTOL)
    assert across.distance > straight(a, b) * 1.01
    assert_allclose(polyline_length(across.points), across.distance, rtol=RTOL)
    assert_allclose(solver.route(a, b).distance, straight(a, b), rtol=RTOL)


def test_regression_dijkstra_distance_from_a_point_to_itself_is_zero() -> None:
    solver = SurfaceSolver(terrain_from_heightmap(np.zeros((11, 11)), 1.0))
    pts = [[2.5, 8.0], [1.0, 2.0], [6.5, 5.5]]  # inside a cell side, a vertex, a cell
    m = solver.matrix(pts, method="dijkstra")
    assert_allclose(np.diag(m), 0.0, atol=0)
    assert solver.route(pts[0], pts[0], method="dijkstra").distance == 0.0


def test_distance_from_a_point_to_itself_is_zero() -> None:
    solver = SurfaceSolver(terrain_from_heightmap(np.zeros((11, 11)), 1.0))
    pts = [[2.5, 8.0], [1.0, 2.0], [6.5, 5.5]]
    assert_allclose(np.diag(solver.matrix(pts)), 0.0, atol=0)
    for p in pts:
        path = solver.route(p, p)
        assert path.distance == 0.0
        assert_allclose(path.points[[0, -1]], solver.locate([p, p]), atol=0)


# ------------------------------------------------------- folded planes

# z depends on x only (one profile for every row): a developable surface whose
# unrolling maps (x, y, z(x)) to (u(x), y), u the arc length of the profile.
PROFILES = {
    "roof": [0.0, 1.0, 0.0],
    "valley": [1.0, 0.0, 1.0],
    "asymmetric": [0.0, 2.0, 1.5, 1.5, -0.5],
    "random": list(np.round(np.random.default_rng(99).normal(0.0, 1.2, 9), 3)),
}


def unrolled_x(profile: np.ndarray, dx: float, x: np.ndarray) -> np.ndarray:
    seg = np.hypot(dx, np.diff(profile))
    u_nodes = np.concatenate([[0.0], np.cumsum(seg)])
    col = np.clip((x // dx).astype(int), 0, len(profile) - 2)
    return u_nodes[col] + (x - col * dx) / dx * seg[col]


def test_roof_across_the_ridge() -> None:
    solver = SurfaceSolver(terrain_from_heightmap([[0.0, 1.0, 0.0]] * 4, 1.0))
    # unfolded: the two slopes make a flat strip 2*sqrt(2) wide
    assert_allclose(solver.route([0, 0], [2, 2]).distance, np.sqrt(8.0 + 4.0), rtol=RTOL)
    assert_allclose(solver.route([0, 0], [2, 3]).distance, np.sqrt(8.0 + 9.0), rtol=RTOL)
    assert_allclose(solver.route([0.5, 3], [1.5, 0]).distance, np.sqrt(2.0 + 9.0), rtol=RTOL)
    # along the ridge line the surface is straight
    assert_allclose(solver.route([1, 0], [1, 3]).distance, 3.0, rtol=RTOL)
    # the edges: (0,0)-(1,1)-(2,2) are both cell diagonals (2*sqrt(3), as short as the
    # geodesic), then one side of sqrt(2) or 1 more
    dij = solver.route([0, 0], [2, 3], method="dijkstra").distance
    assert dij > np.sqrt(17.0) * 1.01


@pytest.mark.parametrize("name", PROFILES)
@pytest.mark.parametrize("spacing", [(1.0, 1.0), (0.8, 1.7)], ids=["square", "oblong"])
def test_folded_plane_is_the_unrolled_line(name: str, spacing: tuple[float, float]) -> None:
    profile = np.asarray(PROFILES[name])
    dx, dy = spacing
    rows = 8
    terrain = terrain_from_heightmap(np.tile(profile, (rows, 1)), [dx, dy])
    solver = SurfaceSolver(terrain)
    width, height = dx * (len(profile) - 1), dy * (rows - 1)
    rng = np.random.default_rng(len(profile))
    a = np.column_stack([rng.uniform(0, 0.3 * width, 8), rng.uniform(0, height, 8)])
    b = np.column_stack([rng.uniform(0.6 * width, width, 8), rng.uniform(0, height, 8)])
    want = np.hypot(unrolled_x(profile, dx, b[:, 0]) - unrolled_x(profile, dx, a[:, 0]),
                    b[:, 1] - a[:, 1])
    for k in range(len(a)):
        path = solver.route(a[k], b[k])
        assert_allclose(path.distance, want[k], rtol=RTOL)
        assert_on_surface(terrain, path.points)
        assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)
        dij = solver.route(a[k], b[k], method="dijkstra").distance
        assert path.distance <= dij * (1 + RTOL)
    assert_allclose(np.diag(solver.matrix(a, b)), want, rtol=RTOL)


# ---------------------------------------------------- cylinder and cone

CYL_R, CYL_N, CYL_ROWS, CYL_DY = 2.0, 16, 7, 1.0


def half_cylinder() -> tuple[TerrainMesh, float]:
    """Half-cylinder z = sqrt(r^2 - x^2) with its axis along y, CYL_N facets round.

    Vertex ``j * (CYL_N + 1) + i`` is at angle pi * i / CYL_N on row j.  Returns the
    terrain and the chord (the width of a facet once unrolled).
    """
    theta = np.pi * np.arange(CYL_N + 1) / CYL_N
    j, i = np.divmod(np.arange(CYL_ROWS * (CYL_N + 1)), CYL_N + 1)
    vertices = np.column_stack([CYL_R * np.cos(theta[i]), CYL_DY * j, CYL_R * np.sin(theta[i])])
    faces = []
    for r in range(CYL_ROWS - 1):
        for c in range(CYL_N):
            a, b = r * (CYL_N + 1) + c, r * (CYL_N + 1) + c + 1
            faces += [[a, b, b + CYL_N + 1], [a, b + CYL_N + 1, a + CYL_N + 1]]
    chord = 2 * CYL_R * np.sin(np.pi / (2 * CYL_N))
    return terrain_from_mesh(vertices, faces), chord


def test_half_cylinder_is_the_unrolled_strip() -> None:
    terrain, chord = half_cylinder()
    solver = SurfaceSolver(terrain)
    rng = np.random.default_rng(16)
    # points anywhere: facet i, fraction t across it, height y; unrolled (chord*(i+t), y)
    facet = rng.integers(0, CYL_N, (12, 2))
    frac = rng.uniform(0, 1, (12, 2))
    y = rng.uniform(0, CYL_DY * (CYL_ROWS - 1), (12, 2))
    theta = np.pi * np.arange(CYL_N + 1) / CYL_N
    x = CYL_R * (np.cos(theta[facet]) + frac * (np.cos(theta[facet + 1]) - np.cos(theta[facet])))
    u = chord * (facet + frac)
    want = np.hypot(u[:, 1] - u[:, 0], y[:, 1] - y[:, 0])
    for k in range(len(want)):
        path = solver.route([x[k, 0], y[k, 0]], [x[k, 1], y[k, 1]])
        assert_allclose(path.distance, want[k], rtol=RTOL)
        assert_on_surface(terrain, path.points)
        assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)
    # the mesh is not the smooth cylinder: its answer is shorter by the chord factor
    smooth = CYL_R * np.pi
    end_to_end = solver.route(terrain.vertices[0, :2], terrain.vertices[CYL_N, :2]).distance
    assert_allclose(end_to_end, CYL_N * chord, rtol=RTOL)
    assert end_to_end < smooth


def test_half_cylinder_closed_form_matches_exact_oracle() -> None:
    from pygeodesic import geodesic  # the exact oracle, a [test] dependency: never skipped

    terrain, chord = half_cylinder()
    exact = geodesic.PyGeodesicAlgorithmExact(terrain.vertices, terrain.faces)
    solver = SurfaceSolver(terrain)
    for a, b in [(0, 6 * (CYL_N + 1) + CYL_N), (3, 5 * (CYL_N + 1) + 11), (20, 40)]:
        (ja, ia), (jb, ib) = divmod(a, CYL_N + 1), divmod(b, CYL_N + 1)
        want = np.hypot(chord * (ib - ia), CYL_DY * (jb - ja))
        assert_allclose(exact.geodesicDistance(a, b)[0], want, rtol=1e-9)
        got = solver.route(terrain.vertices[a, :2], terrain.vertices[b, :2]).distance
        assert_allclose(got, want, rtol=RTOL)


CONE_H, CONE_K, CONE_N, CONE_RINGS, CONE_DR, CONE_SPAN = 3.0, 0.8, 12, 5, 0.6, 0.9 * np.pi


def cone_patch() -> tuple[TerrainMesh, np.ndarray]:
    """A polyhedral cone z = H - k * rho over a sector, apex included.

    Every facet lies in the plane of two generators, so the patch unrolls into a
    fan round the apex; the unrolled angle is below pi, the fan is convex and the
    geodesic between two vertices is their straight line in it.  Returns the terrain
    and the unrolled 2-D position of every vertex.
    """
    phi = CONE_SPAN * np.arange(CONE_N + 1) / CONE_N
    gen = np.column_stack([np.cos(phi), np.sin(phi), np.full(CONE_N + 1, -CONE_K)])
    gen /= np.linalg.norm(gen, axis=1, keepdims=True)
    alpha = np.arccos(np.clip((gen[:-1] * gen[1:]).sum(axis=1), -1, 1))  # 3-D facet angles
    psi = np.concatenate([[0.0], np.cumsum(alpha)])
    assert psi[-1] < np.pi
    vertices = [[0.0, 0.0, CONE_H]]
    flat = [[0.0, 0.0]]
    for j in range(1, CONE_RINGS + 1):
        rho = CONE_DR * j
        s = rho * np.hypot(1.0, CONE_K)
        for i in range(CONE_N + 1):
            vertices.append([rho * np.cos(phi[i]), rho * np.sin(phi[i]), CONE_H - CONE_K * rho])
            flat.append([s * np.cos(psi[i]), s * np.sin(psi[i])])

    def vid(j: int, i: int) -> int:
        return 1 + (j - 1) * (CONE_N + 1) + i

    faces = [[0, vid(1, i), vid(1, i + 1)] for i in range(CONE_N)]
    for j in range(1, CONE_RINGS):
        for i in range(CONE_N):
            faces += [[vid(j, i), vid(j + 1, i), vid(j + 1, i + 1)],
                      [vid(j, i), vid(j + 1, i + 1), vid(j, i + 1)]]
    return terrain_from_mesh(vertices, faces), np.asarray(flat)


def test_cone_patch_is_the_unrolled_line() -> None:
    terrain, flat = cone_patch()
    solver = SurfaceSolver(terrain)
    rng = np.random.default_rng(21)
    pairs = rng.choice(terrain.n_vertices, (12, 2), replace=True)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    for a, b in pairs:
        want = straight(flat[a], flat[b])
        path = solver.route(terrain.vertices[a, :2], terrain.vertices[b, :2])
        assert_allclose(path.distance, want, rtol=RTOL)
        assert_on_surface(terrain, path.points)
        assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)


# ---------------------------------------------------- obstacle detours

FLAT = np.zeros((11, 11))  # [0, 10]^2, spacing 1
# (obstacle rings, start, end, closed-form length on the plane)
DETOURS = {
    # tangent segments to the lower corners, then the bottom side
    "square": ([[[3.3, 3.3], [6.7, 3.3], [6.7, 6.7], [3.3, 6.7]]], (0, 5), (10, 5),
               2 * np.hypot(3.3, 1.7) + 3.4),
    "square_off_centre": ([[[3.3, 4.1], [6.7, 4.1], [6.7, 7.2], [3.3, 7.2]]], (0, 5), (10, 5),
                          2 * np.hypot(3.3, 0.9) + 3.4),
    "square_on_grid": ([[[3.0, 4.0], [7.0, 4.0], [7.0, 7.0], [3.0, 7.0]]], (0, 5), (10, 5),
                       2 * np.hypot(3.0, 1.0) + 4.0),
    # a square standing on a corner, two corners on the straight line: along two sides
    # tangents from both ends meet at the bottom corner (the sides are not followed)
    "diamond": ([[[3.0, 5.0], [5.0, 3.0], [7.0, 5.0], [5.0, 7.0]]], (0, 5), (10, 5),
                2 * np.hypot(5.0, 2.0)),
    # a wall from beyond the bottom rim: only the way over the top
    "wall_from_rim": ([[[4.3, -1.0], [5.6, -1.0], [5.6, 7.2], [4.3, 7.2]]], (1, 2), (9, 2),
                      np.hypot(3.3, 5.2) + 1.3 + np.hypot(3.4, 5.2)),
    # the line misses the obstacle: straight
    "missed": ([[[3.3, 6.1], [6.7, 6.1], [6.7, 8.2], [3.3, 8.2]]], (0, 5), (10, 5), 10.0),
    # start and end on the rim of the obstacle
    "rim_to_rim": ([[[3.3, 3.3], [6.7, 3.3], [6.7, 6.7], [3.3, 6.7]]], (3.3, 5.0), (6.7, 5.0),
                   1.7 + 3.4 + 1.7),
}


@pytest.mark.parametrize("name", DETOURS)
def test_detour_round_an_obstacle(name: str) -> None:
    rings, a, b, want = DETOURS[name]
    terrain = terrain_from_heightmap(FLAT, 1.0, obstacles=rings)
    solver = SurfaceSolver(terrain)
    for start, end in [(a, b), (b, a)]:
        path = solver.route(start, end)
        assert_allclose(path.distance, want, rtol=RTOL)
        assert_on_surface(terrain, path.points)
        assert_avoids_obstacles(terrain, path.points)
        assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)
        dij = solver.route(start, end, method="dijkstra")
        assert dij.distance >= path.distance * (1 - RTOL)
        assert_on_surface(terrain, dij.points)
        assert_avoids_obstacles(terrain, dij.points)


def test_one_shot_wrappers() -> None:
    rings, a, b, want = DETOURS["square"]
    terrain = terrain_from_heightmap(FLAT, 1.0, obstacles=rings)
    path = shortest_path(terrain, a, b)
    assert isinstance(path, SurfacePath)
    assert_allclose(path.distance, want, rtol=RTOL)
    assert_allclose(distance_matrix(terrain, [a, b]), [[0.0, want], [want, 0.0]], rtol=RTOL)


def test_unknown_method_is_rejected() -> None:
    solver = SurfaceSolver(flat_grid())
    with pytest.raises(InvalidInput, match="unknown method"):
        solver.route([3, 0], [5, 1], method="astar")
    with pytest.raises(InvalidInput, match="unknown method"):
        solver.matrix([[3, 0]], method="astar")


# ------------------------------------------------------ unreachable pieces

def walled_by_obstacle() -> TerrainMesh:
    return terrain_from_heightmap(FLAT, 1.0,
                                  obstacles=[[[4.3, -1.0], [5.6, -1.0], [5.6, 11.0], [4.3, 11.0]]])


def walled_by_cliff() -> TerrainMesh:
    z = np.tile(np.array([0, 0, 0, 0, 0, 0, 6, 6, 6, 6, 6], dtype=float), (11, 1))
    return terrain_from_heightmap(z, 1.0, max_slope_deg=60.0)  # the x in [5, 6] step: 80.5°


WALLS = {"obstacle": walled_by_obstacle, "cliff": walled_by_cliff}
WEST = [[1.0, 2.0], [2.5, 8.0], [0.0, 10.0]]
EAST = [[8.0, 3.0], [9.5, 9.0], [10.0, 0.0], [6.5, 5.5]]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("wall", WALLS.values(), ids=WALLS.keys())
def test_unreachable_pieces(wall: Callable[[], TerrainMesh], method: str) -> None:
    solver = SurfaceSolver(wall())
    pts = WEST + EAST
    m = solver.matrix(pts, method=method)
    side = np.array([0] * len(WEST) + [1] * len(EAST))
    across = side[:, None] != side[None, :]
    assert np.isposinf(m[across]).all()
    assert np.isfinite(m[~across]).all()
    rect = solver.matrix(WEST, EAST, method=method)
    assert rect.shape == (len(WEST), len(EAST)) and np.isposinf(rect).all()
    with pytest.raises(Unreachable):
        solver.route(WEST[0], EAST[0], method=method)
    assert np.isfinite(solver.route(EAST[0], EAST[1], method=method).distance)


# Open cells of a flat grid that meet only at vertices (the other cells are rocks whose
# corners touch there): a path between them passes those pinch vertices, as paths on
# slope-limited surfaces do.
ONE_PINCH = [[[1, 0], [2, 0], [2, 1], [1, 1]], [[0, 1], [1, 1], [1, 2], [0, 2]]]
TWO_PINCHES = [[[1, 0], [3, 0], [3, 2], [2, 2], [2, 1], [1, 1]],
               [[0, 1], [1, 1], [1, 2], [2, 2], [2, 3], [0, 3]]]
PINCH_CASES = [
    (ONE_PINCH, [0.25, 0.5], [1.5, 1.75], [[1, 1]]),
    (ONE_PINCH, [0.0, 0.0], [2.0, 2.0], [[1, 1]]),  # from vertex to vertex, along edges
    (ONE_PINCH, [0.5, 0.0], [2.0, 1.5], [[1, 1]]),  # ends on the map's rim
    (TWO_PINCHES, [0.5, 0.25], [2.5, 2.75], [[1, 1], [2, 2]]),
]


@pytest.mark.parametrize(("rocks", "a", "b", "via"), PINCH_CASES,
                         ids=["one", "vertex-to-vertex", "rim-to-rim", "two"])
def test_regression_route_through_a_pinch_vertex(rocks: list[Any], a: list[float],
                                                  b: list[float], via: list[list[float]]
                                                  ) -> None:
    size = 1 + int(np.max(np.concatenate([np.asarray(r) for r in rocks])))
    solver = SurfaceSolver(terrain_from_heightmap(np.zeros((size, size)), 1.0,
                                                  obstacles=rocks))
    stops = np.array([a, *via, b], dtype=float)
    want = float(np.linalg.norm(np.diff(stops, axis=0), axis=1).sum())
    path = solver.route(a, b)
    assert_allclose(path.distance, want, rtol=1e-12)
    assert_allclose(np.linalg.norm(np.diff(path.points, axis=0), axis=1).sum(), want,
                    rtol=1e-12)
    for v in via:
        assert np.any(np.all(np.abs(path.points[:, :2] - v) < 1e-12, axis=1))
    assert_allclose(solver.matrix([a, b])[0, 1], want, rtol=1e-12)
    back = solver.route(b, a)
    assert_allclose(back.distance, want, rtol=1e-12)


# ------------------------------------------- properties on random terrains

N_QUERY = 9


@pytest.fixture(scope="module")
def rough_queries(rough: tuple[TerrainMesh, SurfaceSolver]) -> dict[str, Any]:
    """Seeded passable query points, their matrices and routes between every pair."""
    terrain, solver = rough
    rng = np.random.default_rng(int(terrain.n_vertices))
    cand = rng.uniform(0.0, 8.0, (4 * N_QUERY, 2))
    _, status = solver.classify(cand)
    xy = cand[np.array(status) == "ok"][:N_QUERY]
    assert len(xy) == N_QUERY
    out: dict[str, Any] = {"terrain": terrain, "solver": solver, "xy": xy,
                           "xyz": solver.locate(xy)}
    for method in METHODS:
        out[method] = solver.matrix(xy, method=method)
        out[method, "routes"] = {(i, j): solver.route(xy[i], xy[j], method=method)
                                 for i in range(N_QUERY) for j in range(N_QUERY) if i != j}
    return out


def test_rough_terrain_obstacle_is_cut_exactly(rough: tuple[TerrainMesh, SurfaceSolver]
                                               ) -> None:
    terrain, _ = rough
    tri = terrain.vertices[terrain.faces[~terrain.passable]][:, :, :2]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert_allclose(area, shapely.Polygon(terrain.obstacles[0]).area, rtol=0, atol=1e-9)


@pytest.mark.parametrize("method", METHODS)
def test_symmetry(rough_queries: dict[str, Any], method: str) -> None:
    m = rough_queries[method]
    assert_allclose(m, m.T, rtol=RTOL, atol=0)
    routes = rough_queries[method, "routes"]
    for (i, j), path in routes.items():
        assert_allclose(path.distance, routes[j, i].distance, rtol=RTOL)


@pytest.mark.parametrize("method", METHODS)
def test_triangle_inequality(rough_queries: dict[str, Any], method: str) -> None:
    m = rough_queries[method]
    via = m[:, :, None] + m[None, :, :]  # via[i, j, k] = d(i, j) + d(j, k)
    excess = m[:, None, :] - via  # d(i, k) - d(i, j) - d(j, k)
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    assert excess.max() <= RTOL * m.max(), f"d(i, k) > d(i, j) + d(j, k) at (i, j, k)={worst}"


def test_between_straight_line_and_dijkstra(rough_queries: dict[str, Any]) -> None:
    ext, dij, xyz = rough_queries["extended"], rough_queries["dijkstra"], rough_queries["xyz"]
    line = np.linalg.norm(xyz[:, None] - xyz[None, :], axis=2)
    assert (ext >= line * (1 - 1e-12)).all()
    assert (ext <= dij * (1 + RTOL)).all()
    off = ~np.eye(N_QUERY, dtype=bool)
    assert (ext[off] < dij[off]).mean() > 0.5  # the extension does shorten most paths


@pytest.mark.parametrize("method", METHODS)
def test_matrix_equals_routes(rough_queries: dict[str, Any], method: str) -> None:
    m = rough_queries[method]
    for (i, j), path in rough_queries[method, "routes"].items():
        assert path.method == method
        assert_allclose(path.distance, m[i, j], rtol=RTOL, err_msg=f"pair {(i, j)}")
    solver, xy = rough_queries["solver"], rough_queries["xy"]
    rect = solver.matrix(xy[:3], xy[3:], method=method)
    assert_allclose(rect, m[:3, 3:], rtol=RTOL)


@pytest.mark.parametrize("method", METHODS)
def test_geometry_lies_on_the_surface(rough_queries: dict[str, Any], method: str) -> None:
    terrain, xyz = rough_queries["terrain"], rough_queries["xyz"]
    for (i, j), path in rough_queries[method, "routes"].items():
        pts = path.points
        assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) >= 2
        assert_allclose(pts[[0, -1]], xyz[[i, j]], atol=1e-12)
        assert_allclose(polyline_length(pts), path.distance, rtol=RTOL)
        assert_on_surface(terrain, pts)
        assert_avoids_obstacles(terrain, pts)


# ------------------------------------------ dijkstra against networkx

def mesh_edge_graph(terrain: TerrainMesh) -> nx.Graph:
    faces = terrain.faces[terrain.passable]
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]],
                                              faces[:, [2, 0]]]), axis=1), axis=0)
    length = np.linalg.norm(terrain.vertices[edges[:, 0]] - terrain.vertices[edges[:, 1]], axis=1)
    graph = nx.Graph()
    graph.add_weighted_edges_from(zip(edges[:, 0].tolist(), edges[:, 1].tolist(),
                                      length.tolist(), strict=True))
    return graph


def test_dijkstra_equals_networkx(rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    terrain, solver = rough
    graph = mesh_edge_graph(terrain)
    # vertices of passable faces only, away from the obstacle's rim
    on_blocked = np.unique(terrain.faces[~terrain.passable])
    usable = np.setdiff1d(np.unique(terrain.faces[terrain.passable]), on_blocked)
    rng = np.random.default_rng(5)
    ids = rng.choice(usable, 12, replace=False)
    got = solver.matrix(terrain.vertices[ids, :2], method="dijkstra")
    for r, source in enumerate(ids.tolist()):
        lengths = nx.single_source_dijkstra_path_length(graph, source)
        want = [lengths.get(int(t), np.inf) for t in ids]
        assert_allclose(got[r], want, rtol=RTOL, atol=1e-12)
    for a, b in zip(ids[:4].tolist(), ids[4:8].tolist(), strict=True):
        path = solver.route(terrain.vertices[a, :2], terrain.vertices[b, :2], method="dijkstra")
        assert_allclose(path.distance, nx.dijkstra_path_length(graph, a, b), rtol=RTOL)
        # the geometry walks mesh edges from vertex to vertex
        ids_on_path = [int(np.argmin(np.linalg.norm(terrain.vertices - p, axis=1)))
                       for p in path.points]
        assert_allclose(terrain.vertices[ids_on_path], path.points, atol=1e-12)
        assert all(graph.has_edge(u, v) for u, v in itertools.pairwise(ids_on_path) if u != v)


def test_a_search_past_the_window_cap_stays_exact(rough_queries: dict[str, Any]) -> None:
    """A goal row past ``max_windows`` is answered pair by pair, and a pair's search has
    no cap: every answer is exact, and the Steiner seeding graph is never built."""
    terrain, xy = rough_queries["terrain"], rough_queries["xy"]
    exact = rough_queries["extended"]
    capped = SurfaceSolver(terrain, max_windows=8)
    m = capped.matrix(xy)
    off = ~np.eye(len(xy), dtype=bool)
    assert_allclose(m[off], exact[off], rtol=1e-12)
    path = capped.route(xy[0], xy[1])
    assert_allclose(path.distance, exact[0, 1], rtol=1e-12)
    assert_allclose(polyline_length(path.points), path.distance, rtol=RTOL)
    assert_on_surface(terrain, path.points)
    assert capped.seeded.built is None


def test_seeding_graph_is_built_on_first_fast_matrix(rough_queries: dict[str, Any]) -> None:
    """Exact routes and matrices never build the Steiner graph; the first fast matrix
    does, once, even when several threads ask at the same time, and the memory
    report counts it from then on."""
    terrain, xy = rough_queries["terrain"], rough_queries["xy"]
    solver = SurfaceSolver(terrain, threads=2)
    solver.route(xy[0], xy[1])
    solver.matrix(xy[:4])
    before = solver.nbytes
    assert solver.seeded.built is None
    with ThreadPoolExecutor(max_workers=3) as pool:
        fast = list(pool.map(lambda _: solver.matrix(xy[:4], effort="fast"), range(3)))
    graph = solver.seeded.built
    assert graph is not None
    assert solver.nbytes == before + graph.nbytes
    for m in fast[1:]:
        assert_allclose(m, fast[0], rtol=0, atol=0)
    solver.matrix(xy[:4], effort="fast")
    assert solver.seeded.built is graph


def test_matrix_searches_from_the_end_where_the_surface_leaves_the_chord(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Near a hill the chord between two points runs through the air: the exact search
    of the pair starts there, which holds fewer windows than starting at the flat
    end, and the distance does not depend on the end."""
    import planner.geodesic.solver as geodesic
    n = 41
    u = np.linspace(0.0, 40.0, n)
    x, y = np.meshgrid(u, u)
    rng = np.random.default_rng(5)
    z = 4.0 * np.exp(-((x - 31.0) ** 2 + (y - 20.0) ** 2) / 18.0) + rng.normal(0.0, 0.01, x.shape)
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0), threads=1)
    flat, hilly = solver.locate([[4.0, 20.0], [36.0, 20.0]])
    assert solver.search_from_second(np.array([flat]), np.array([hilly])).tolist() == [True]
    assert solver.search_from_second(np.array([hilly]), np.array([flat])).tolist() == [False]
    plane = SurfaceSolver(terrain_from_heightmap(np.zeros((5, 5)), 1.0))
    ends = plane.locate([[0.5, 0.5], [3.5, 3.0]])
    for first, second in ((ends[:1], ends[1:]), (ends[1:], ends[:1])):  # a tie: by coordinates
        assert plane.search_from_second(first, second).tolist() == [
            geodesic._canonical_flip(first[0], second[0])]
    there, back = solver.route(flat, hilly), solver.route(hilly, flat)
    assert_allclose(back.points, there.points[::-1], rtol=0, atol=0)

    import planner.geodesic.exact as exact_module
    real = exact_module.exact_search
    windows: list[int] = []
    starts: list[tuple[float, ...]] = []

    def counted(*args: Any) -> Any:
        out = real(*args)
        windows.append(len(out[6]))
        starts.append(tuple(np.round(args[10], 6)))
        return out

    monkeypatch.setattr(exact_module, "exact_search", counted)  # what run_exact_search runs
    chosen = solver.matrix([flat, hilly])[0, 1]
    assert starts == [tuple(np.round(hilly, 6))]
    other = solver.exact_pair(int(solver._snap([flat[:2]], "p").face[0]), flat,
                               int(solver._snap([hilly[:2]], "p").face[0]), hilly, path=False)[0]
    assert windows[1] > windows[0]
    assert_allclose(chosen, other, rtol=1e-12)
