"""Meshing, the validation gate and obstacle cutting (planner.terrain, planner.terrain)."""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose, assert_array_equal

from planner.errors import InvalidInput, InvalidMesh, PlannerError
from planner.terrain import (
    FaceLocator,
    TerrainMesh,
    check_mesh,
    face_slopes_deg,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)

# ----------------------------------------------------------------- constants

# One cell (spacing 1): which diagonal is the shorter in 3-D, as vertex ids.
# Vertices: 0 = (0, 0), 1 = (1, 0), 2 = (0, 1), 3 = (1, 1).
SHORTER_DIAGONAL = [
    ([[0.0, 0.0], [0.0, 1.0]], {1, 2}),  # 0-3 climbs 1, 1-2 is flat
    ([[1.0, 0.0], [0.0, 0.0]], {1, 2}),
    ([[0.0, 1.0], [0.0, 0.0]], {0, 3}),  # 1-2 climbs 1, 0-3 is flat
    ([[0.0, 0.0], [1.0, 0.0]], {0, 3}),
    ([[0.0, 2.0], [3.0, 0.5]], {0, 3}),  # |0-3| climbs 0.5, |1-2| climbs 1
]

UNIT_SQUARE = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
GRID_3X3 = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]

# Flat 11x11 unit grid on [0, 10]^2: obstacles and the xy area they must block.
FLAT = np.zeros((11, 11))
MAP_BOX = shapely.box(0.0, 0.0, 10.0, 10.0)
OBSTACLE_CASES = {
    # corners on grid vertices, edges along grid lines
    "square_on_grid": [[[3.0, 3.0], [7.0, 3.0], [7.0, 7.0], [3.0, 7.0]]],
    # corners inside faces: every rim edge crosses faces
    "square_off_grid": [[[3.3, 3.3], [6.7, 3.3], [6.7, 6.7], [3.3, 6.7]]],
    "rotated_square": [[[4.1, 2.2], [7.3, 4.05], [5.45, 7.25], [2.25, 5.4]]],
    "diamond_on_vertices": [[[3.0, 5.0], [5.0, 3.0], [7.0, 5.0], [5.0, 7.0]]],
    "across_left_rim": [[[-2.0, 4.3], [3.6, 4.3], [3.6, 6.2], [-2.0, 6.2]]],
    "over_a_corner": [[[8.2, 8.2], [12.0, 8.2], [12.0, 12.0], [8.2, 12.0]]],
    "across_whole_map": [[[4.3, -1.0], [5.6, -1.0], [5.6, 11.0], [4.3, 11.0]]],
    "several_disjoint": [
        [[1.2, 1.2], [2.7, 1.2], [2.7, 2.9], [1.2, 2.9]],
        [[6.1, 6.3], [8.6, 6.3], [8.6, 9.1]],
        [[4.6, 0.3], [5.7, 0.3], [5.7, 9.2], [4.6, 9.2]],
    ],
    "several_overlapping": [
        [[1.2, 1.2], [4.7, 1.2], [4.7, 4.9], [1.2, 4.9]],
        [[3.2, 3.3], [6.6, 3.3], [6.6, 6.15], [3.2, 6.15]],
    ],
    "l_shaped": [[[2.2, 2.2], [7.8, 2.2], [7.8, 4.1], [4.3, 4.1], [4.3, 8.6], [2.2, 8.6]]],
    "tiny_inside_one_face": [[[3.6, 3.2], [3.7, 3.2], [3.7, 3.25], [3.6, 3.25]]],
    "tiny_triangle": [[[3.6, 3.2], [3.7, 3.2], [3.65, 3.25]]],
    "touching_rim": [[[0.0, 3.0], [2.0, 3.0], [2.0, 5.0], [0.0, 5.0]]],
}


# ------------------------------------------------------------------- helpers

def signed_areas_xy(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed xy area of every face, (M,): positive when counter-clockwise from above."""
    p = vertices[faces][:, :, :2]
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def areas_3d(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def footprint(terrain: TerrainMesh, passable: bool) -> shapely.Geometry:
    """Union of the xy footprints of the (im)passable faces."""
    faces = terrain.faces[terrain.passable == passable]
    tri = terrain.vertices[faces][:, :, :2]
    rings = np.concatenate([tri, tri[:, :1]], axis=1)
    return shapely.union_all(shapely.polygons(rings))


def blocked_area(terrain: TerrainMesh) -> float:
    return float(np.abs(signed_areas_xy(terrain.vertices,
                                        terrain.faces[~terrain.passable])).sum())


def expected_block(obstacles: list[list[list[float]]]) -> shapely.Geometry:
    return shapely.union_all([shapely.Polygon(o) for o in obstacles]).intersection(MAP_BOX)


# ---------------------------------------------------------------- grid meshing

@pytest.mark.parametrize(("rows", "cols"), [(2, 2), (2, 5), (4, 3), (7, 7)])
def test_grid_counts_and_positions(rows: int, cols: int) -> None:
    rng = np.random.default_rng(rows * 100 + cols)
    z = rng.normal(size=(rows, cols))
    t = terrain_from_heightmap(z, [0.5, 2.0], origin=(10.0, -3.0))
    assert t.n_vertices == rows * cols
    assert t.n_faces == 2 * (rows - 1) * (cols - 1)
    assert t.n_passable == t.n_faces
    assert t.vertices.dtype == np.float64 and t.faces.dtype == np.int64
    r, c = np.divmod(np.arange(rows * cols), cols)
    assert_allclose(t.vertices[:, 0], 10.0 + 0.5 * c)  # x = origin + col * dx
    assert_allclose(t.vertices[:, 1], -3.0 + 2.0 * r)  # y = origin + row * dy
    assert_allclose(t.vertices[:, 2], z.reshape(-1))
    # counter-clockwise from above, and the faces tile the rectangle exactly
    area = signed_areas_xy(t.vertices, t.faces)
    assert (area > 0).all()
    assert_allclose(area.sum(), (cols - 1) * 0.5 * (rows - 1) * 2.0)
    check_mesh(t.vertices, t.faces)


@pytest.mark.parametrize(("z", "diagonal"), SHORTER_DIAGONAL)
@pytest.mark.parametrize("spacing", [1.0, [1.0, 1.0], [2.0, 0.5]])
def test_grid_splits_cells_along_shorter_3d_diagonal(z: list[list[float]], diagonal: set[int],
                                                     spacing: float | list[float]) -> None:
    t = terrain_from_heightmap(z, spacing)
    shared = set(t.faces[0].tolist()) & set(t.faces[1].tolist())
    assert shared == diagonal


def test_grid_shorter_diagonal_uses_spacing() -> None:
    # 2x2 cells per node; 0-3 rises by 1 over a 3-D run of hypot(dx, dy), 1-2 is flat,
    # so the flat diagonal always wins, whatever dx and dy are.
    for dx, dy in [(0.1, 10.0), (10.0, 0.1)]:
        t = terrain_from_heightmap([[0.0, 0.0], [0.0, 1.0]], [dx, dy])
        assert set(t.faces[0].tolist()) & set(t.faces[1].tolist()) == {1, 2}


def test_grid_doctest_shape_example() -> None:
    t = terrain_from_heightmap([[0, 0], [0, 1]], 1.0)
    assert (t.n_vertices, t.n_faces, t.n_passable) == (4, 2, 2)


# ----------------------------------------------------------- scattered points

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_points_are_delaunay_in_xy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-5, 5, (40, 2)), rng.normal(size=40)])
    t = terrain_from_points(pts)
    assert_array_equal(t.vertices, pts)  # samples kept, in order
    assert set(np.unique(t.faces).tolist()) == set(range(40))  # every sample used
    area = signed_areas_xy(t.vertices, t.faces)
    assert (area > 0).all()  # counter-clockwise from above
    hull = shapely.MultiPoint(pts[:, :2]).convex_hull
    assert_allclose(area.sum(), hull.area, rtol=1e-12)  # the faces tile the hull
    # Euler: a triangulation of n points with h on the hull has 2n - 2 - h triangles
    h = len(hull.exterior.coords) - 1
    assert t.n_faces == 2 * 40 - 2 - h
    # empty circumcircle: no sample strictly inside any face's circumcircle (in xy)
    p = pts[t.faces][:, :, :2]  # (M, 3, 2)
    q = pts[None, :, :2] - p[:, None, 0]  # (M, N, 2) relative to corner 0
    a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    rows = [np.stack([v[..., 0], v[..., 1], (v ** 2).sum(-1)], axis=-1)
            for v in (a[:, None, :].repeat(40, 1), b[:, None, :].repeat(40, 1), q)]
    incircle = np.linalg.det(np.stack(rows, axis=-2))  # < 0: strictly inside (ccw face)
    assert (incircle >= -1e-9 * 10.0 ** 4).all()
    check_mesh(t.vertices, t.faces)


def test_explicit_mesh_is_kept() -> None:
    faces = [[0, 1, 3], [0, 3, 2]]
    t = terrain_from_mesh(UNIT_SQUARE, faces)
    assert_array_equal(t.vertices, np.asarray(UNIT_SQUARE))
    assert_array_equal(t.faces, np.asarray(faces))
    assert t.passable.tolist() == [True, True]
    assert t.obstacles == () and t.max_slope_deg is None


# --------------------------------------------------------------- the gate

def _grid(z: Any, spacing: Any = 1.0, **kw: Any) -> Callable[[], TerrainMesh]:
    return lambda: terrain_from_heightmap(z, spacing, **kw)


def _points(pts: Any, **kw: Any) -> Callable[[], TerrainMesh]:
    return lambda: terrain_from_points(pts, **kw)


def _mesh(v: Any, f: Any, **kw: Any) -> Callable[[], TerrainMesh]:
    return lambda: terrain_from_mesh(v, f, **kw)


def _obstacle(ring: Any) -> Callable[[], TerrainMesh]:
    return lambda: terrain_from_heightmap(GRID_3X3, 1.0, obstacles=[ring])


BOWTIE_VERTICES = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]]

# (id, build, error class, words the message must contain)
GATE_CASES = [
    ("grid_nan", _grid([[0.0, np.nan], [0.0, 0.0]]), InvalidMesh,
     ["heightmap.z", "non-finite", "[0, 1]"]),
    ("grid_inf", _grid([[0.0, 0.0], [-np.inf, 0.0]]), InvalidMesh,
     ["heightmap.z", "non-finite", "[1, 0]"]),
    ("grid_ragged", _grid([[0.0, 0.0], [0.0]]), InvalidMesh, ["heightmap.z", "shape"]),
    ("grid_3d", _grid(np.zeros((2, 2, 2))), InvalidMesh, ["heightmap.z", "2-D"]),
    ("grid_1x1", _grid([[0.0]]), InvalidMesh, ["heightmap.z", "2x2", "1x1"]),
    ("grid_1xn", _grid([[0.0, 1.0, 2.0]]), InvalidMesh, ["heightmap.z", "2x2", "1x3"]),
    ("spacing_zero", _grid(GRID_3X3, 0.0), InvalidMesh, ["spacing", "positive"]),
    ("spacing_negative", _grid(GRID_3X3, [1.0, -1.0]), InvalidMesh, ["spacing", "positive"]),
    ("spacing_nan", _grid(GRID_3X3, np.nan), InvalidMesh, ["spacing", "non-finite"]),
    ("spacing_three", _grid(GRID_3X3, [1.0, 1.0, 1.0]), InvalidMesh, ["spacing", "[dx, dy]"]),
    ("origin_shape", _grid(GRID_3X3, 1.0, origin=(0.0, 0.0, 0.0)), InvalidMesh, ["origin"]),
    ("points_2d", _points([[0, 0], [1, 0], [0, 1]]), InvalidMesh, ["points", "[x, y, z]"]),
    ("points_too_few", _points([[0, 0, 0], [1, 0, 0]]), InvalidMesh,
     ["points", "at least 3", "got 2"]),
    ("points_nan", _points([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]]), InvalidMesh,
     ["points", "non-finite", "[1, 2]"]),
    ("points_inf", _points([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]]), InvalidMesh,
     ["points", "non-finite", "[2, 1]"]),
    ("points_collinear", _points([[0, 0, 0], [1, 1, 0], [2, 2, 1], [3, 3, 0]]), InvalidMesh,
     ["collinear"]),
    ("points_duplicate_xy", _points([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 5]]), InvalidMesh,
     ["same [x, y]", "sample 1"]),
    ("mesh_vertices_2d", _mesh([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]]), InvalidMesh,
     ["mesh.vertices", "[x, y, z]"]),
    ("mesh_vertices_nan", _mesh([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], [[0, 1, 2]]),
     InvalidMesh, ["mesh.vertices", "non-finite", "[1, 2]"]),
    ("mesh_faces_shape", _mesh(UNIT_SQUARE, [[0, 1]]), InvalidMesh, ["mesh.faces"]),
    ("mesh_faces_empty", _mesh(UNIT_SQUARE, np.zeros((0, 3), dtype=int)), InvalidMesh,
     ["mesh.faces", "non-empty"]),
    ("mesh_faces_fractional", _mesh(UNIT_SQUARE, [[0, 1, 2], [1, 3, 2.5]]), InvalidMesh,
     ["mesh.faces", "integer"]),
    ("mesh_index_too_big", _mesh(UNIT_SQUARE, [[0, 1, 2], [1, 3, 4]]), InvalidMesh,
     ["mesh.faces[1]", "outside 0..3"]),
    ("mesh_index_negative", _mesh(UNIT_SQUARE, [[0, 1, 2], [-1, 3, 2]]), InvalidMesh,
     ["mesh.faces[1]", "outside 0..3"]),
    ("mesh_repeated_index", _mesh(UNIT_SQUARE, [[0, 1, 2], [1, 3, 3]]), InvalidMesh,
     ["mesh.faces[1]", "repeats"]),
    ("mesh_zero_area", _mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]],
                             [[0, 1, 3], [0, 2, 1]]), InvalidMesh,
     ["mesh.faces[1]", "zero area"]),
    ("mesh_duplicate_face", _mesh(UNIT_SQUARE, [[0, 1, 2], [1, 3, 2], [2, 1, 0]]),
     InvalidMesh, ["mesh.faces[0]", "repeated"]),
    ("mesh_nonmanifold_edge", _mesh([*UNIT_SQUARE, [0.5, 0.5, 1.0]],
                                    [[0, 1, 2], [1, 0, 3], [0, 1, 4]]), InvalidMesh,
     ["edge [0, 1]", "more than two faces", "non-manifold"]),
    ("mesh_nonmanifold_vertex", _mesh(BOWTIE_VERTICES, [[0, 1, 2], [0, 3, 4]]), InvalidMesh,
     ["vertex 0", "non-manifold vertex"]),
    ("obstacle_bowtie", _obstacle([[0.5, 0.5], [1.5, 1.5], [1.5, 0.5], [0.5, 1.5]]),
     InvalidInput, ["obstacles[0]", "not a simple polygon", "Self-intersection"]),
    ("obstacle_two_points", _obstacle([[0.5, 0.5], [1.5, 1.5]]), InvalidInput,
     ["obstacles[0]", "three distinct corners"]),
    ("obstacle_two_points_closed", _obstacle([[0.5, 0.5], [1.5, 1.5], [0.5, 0.5]]),
     InvalidInput, ["obstacles[0]", "three distinct corners"]),
    ("obstacle_zero_area_sliver",
     _obstacle([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5], [1.0, 1.0 + 1e-13]]),
     InvalidInput, ["obstacles[0]", "zero area"]),
    ("obstacle_nan", _obstacle([[0.5, 0.5], [1.0, np.nan], [1.5, 0.5]]), InvalidInput,
     ["obstacles[0]", "non-finite"]),
    ("obstacle_shape", _obstacle([0.5, 0.5, 1.5]), InvalidInput, ["obstacles[0]", "[x, y]"]),
    ("slope_zero", _grid(GRID_3X3, max_slope_deg=0.0), InvalidInput, ["max_slope_deg", "(0, 90]"]),
    ("slope_negative", _grid(GRID_3X3, max_slope_deg=-10.0), InvalidInput, ["max_slope_deg"]),
    ("slope_above_90", _grid(GRID_3X3, max_slope_deg=90.5), InvalidInput, ["max_slope_deg"]),
    ("slope_nan", _grid(GRID_3X3, max_slope_deg=np.nan), InvalidInput, ["max_slope_deg"]),
    ("robot_radius_negative", _grid(GRID_3X3, robot_radius=-1.0), InvalidInput,
     ["robot_radius"]),
]


@pytest.mark.parametrize(("build", "error", "words"), [c[1:] for c in GATE_CASES],
                         ids=[c[0] for c in GATE_CASES])
def test_gate_rejects_with_a_message_naming_the_problem(
        build: Callable[[], TerrainMesh], error: type[Exception], words: list[str]) -> None:
    with pytest.raises(error) as info:
        build()
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"
    err = info.value
    assert isinstance(err, PlannerError)
    assert err.message == message
    assert isinstance(err.detail, dict)


def test_gate_names_collinear_obstacle_as_zero_area() -> None:
    with pytest.raises(InvalidInput, match="zero area"):
        _obstacle([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5]])()


@pytest.mark.parametrize("slope", [1e-6, 45.0, 90.0])
def test_gate_accepts_slopes_in_range(slope: float) -> None:
    t = terrain_from_heightmap(GRID_3X3, 1.0, max_slope_deg=slope)
    assert t.max_slope_deg == slope


# ----------------------------------------------------------- obstacle cutting

@pytest.mark.parametrize("name", sorted(OBSTACLE_CASES))
def test_obstacle_cut_blocks_exactly_the_obstacle(name: str) -> None:
    obstacles = OBSTACLE_CASES[name]
    t = terrain_from_heightmap(FLAT, 1.0, obstacles=obstacles)
    want = expected_block(obstacles)
    assert_allclose(blocked_area(t), want.area, rtol=0, atol=1e-9)
    assert footprint(t, False).symmetric_difference(want).area <= 1e-9
    # the passable part is the rest of the map, and nothing overlaps or is lost
    assert_allclose(float(np.abs(signed_areas_xy(t.vertices, t.faces)).sum()), 100.0,
                    atol=1e-9)
    assert footprint(t, True).symmetric_difference(MAP_BOX.difference(want)).area <= 1e-9
    # still a clean manifold mesh, consistently oriented
    check_mesh(t.vertices, t.faces)
    assert (signed_areas_xy(t.vertices, t.faces) > 0).all()
    assert len(t.obstacles) == len(obstacles)


@pytest.mark.parametrize("name", ["square_off_grid", "l_shaped", "rotated_square",
                                  "across_left_rim"])
def test_obstacle_cut_keeps_the_surface(name: str) -> None:
    """Cut pieces keep their face's plane: every new vertex lies on the uncut surface
    and the 3-D area is unchanged."""
    rng = np.random.default_rng(7)
    z = rng.normal(0.0, 0.5, FLAT.shape)
    plain = terrain_from_heightmap(z, 1.0)
    cut = terrain_from_heightmap(z, 1.0, obstacles=OBSTACLE_CASES[name])
    check_mesh(cut.vertices, cut.faces)
    loc = FaceLocator(plain.vertices, plain.faces, plain.passable).locate(cut.vertices[:, :2])
    assert (loc.face >= 0).all()
    assert_allclose(cut.vertices[:, 2], loc.xyz[:, 2], atol=1e-12)
    assert_allclose(areas_3d(cut.vertices, cut.faces).sum(),
                    areas_3d(plain.vertices, plain.faces).sum(), rtol=1e-12)


def test_obstacle_cut_on_scattered_points() -> None:
    rng = np.random.default_rng(3)
    corners = [[0, 0], [10, 0], [10, 10], [0, 10]]
    xy = np.concatenate([corners, rng.uniform(0, 10, (120, 2))])
    pts = np.column_stack([xy, np.zeros(len(xy))])
    obstacles = OBSTACLE_CASES["l_shaped"]
    t = terrain_from_points(pts, obstacles=obstacles)
    assert_allclose(blocked_area(t), expected_block(obstacles).area, rtol=0, atol=1e-9)
    check_mesh(t.vertices, t.faces)


def test_robot_radius_grows_the_obstacle() -> None:
    square = OBSTACLE_CASES["square_off_grid"]
    t = terrain_from_heightmap(FLAT, 1.0, obstacles=square, robot_radius=0.5)
    grown = shapely.Polygon(square[0]).buffer(0.5)
    # the buffer's arcs are polygonised by shapely: compare with its own polygon
    assert_allclose(blocked_area(t), grown.area, rtol=1e-9)
    assert 3.4 ** 2 + 4 * 3.4 * 0.5 < grown.area < 3.4 ** 2 + 4 * 3.4 * 0.5 + np.pi * 0.25
    check_mesh(t.vertices, t.faces)


@pytest.mark.parametrize("ring", [
    [[2.5, 4.0], [5.5, 4.0], [5.5, 6.0], [2.5, 6.0]],  # corners on grid lines y = 4, 6
    [[-2.0, 4.5], [3.5, 4.5], [3.5, 6.5], [-2.0, 6.5]],  # corner (3.5, 4.5) on a diagonal
], ids=["corner_on_grid_line", "corner_on_diagonal"])
def test_regression_obstacle_corner_on_mesh_edge_blocks_whole_faces(
        ring: list[list[float]]) -> None:
    t = terrain_from_heightmap(FLAT, 1.0, obstacles=[ring])
    want = expected_block([ring])
    assert_allclose(blocked_area(t), want.area, rtol=0, atol=1e-9)


# ------------------------------------------------------------------- slope

def test_max_slope_marks_steep_faces() -> None:
    # columns rise by 0, 0.5, 1, 2 per unit: slopes 0, 26.6, 45 and 63.4 degrees
    profile = np.array([0.0, 0.0, 0.5, 1.5, 3.5])
    z = np.tile(profile, (4, 1))
    t = terrain_from_heightmap(z, 1.0, max_slope_deg=45.0)
    column = t.vertices[t.faces][:, :, 0].min(axis=1).astype(int)  # cell column of each face
    want = np.degrees(np.arctan(np.diff(profile)))[column]
    assert_allclose(face_slopes_deg(t.vertices, t.faces), want, atol=1e-9)
    assert_array_equal(t.passable, column <= 2)  # exactly 45 degrees is still passable
    assert t.max_slope_deg == 45.0


@pytest.mark.parametrize("limit", [5.0, 20.0, 35.0, 90.0])
def test_max_slope_matches_face_normals(limit: float) -> None:
    rng = np.random.default_rng(11)
    z = rng.normal(0.0, 0.4, (9, 9))
    t = terrain_from_heightmap(z, 0.5, max_slope_deg=limit)
    p = t.vertices[t.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    slope = np.degrees(np.arctan2(np.hypot(n[:, 0], n[:, 1]), np.abs(n[:, 2])))
    assert_array_equal(t.passable, slope <= limit)


def test_max_slope_and_obstacle_together() -> None:
    z = np.tile(np.array([0.0, 0.0, 0.0, 3.0, 6.0, 6.0]), (6, 1))
    ring = [[0.4, 0.4], [1.6, 0.4], [1.6, 1.6], [0.4, 1.6]]
    t = terrain_from_heightmap(z, 1.0, obstacles=[ring], max_slope_deg=30.0)
    steep = face_slopes_deg(t.vertices, t.faces) > 30.0
    cx = t.vertices[t.faces][:, :, 0].mean(axis=1)
    assert (~t.passable[steep]).all() and ((cx[steep] > 2) & (cx[steep] < 4)).all()
    assert_allclose(blocked_area(t) - 2 * 5.0, 1.2 ** 2, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ storage

@pytest.mark.parametrize(("obstacles", "slope"), [
    ((), None),
    ((OBSTACLE_CASES["l_shaped"][0],), 35.0),
    (tuple(OBSTACLE_CASES["several_disjoint"]), None),
])
def test_to_arrays_from_arrays_round_trip(obstacles: tuple[Any, ...],
                                          slope: float | None) -> None:
    rng = np.random.default_rng(5)
    t = terrain_from_heightmap(rng.normal(0, 0.5, (11, 11)), 1.0, obstacles=obstacles,
                               max_slope_deg=slope)
    arrays = t.to_arrays()
    assert all(a.dtype != object for a in arrays.values())
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as stored:
        back = TerrainMesh.from_arrays(dict(stored))
    assert_array_equal(back.vertices, t.vertices)
    assert_array_equal(back.faces, t.faces)
    assert_array_equal(back.passable, t.passable)
    assert back.max_slope_deg == t.max_slope_deg
    assert len(back.obstacles) == len(obstacles)
    for got, ring in zip(back.obstacles, t.obstacles, strict=True):
        assert_array_equal(got, ring)
    for got, ring in zip(back.obstacles, obstacles, strict=True):
        assert_allclose(got, np.asarray(ring, dtype=float))
