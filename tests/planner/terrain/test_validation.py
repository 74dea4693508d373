"""The validation gate of planner.terrain, called directly: ``check_grid``, ``check_points``,
``check_mesh``, ``check_polygons`` and ``check_query_points``.  Each accepted input comes
back converted (dtype, shape); each rejected one raises the planner's error naming the
field and, where there is one, the index."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner.errors import InvalidInput, InvalidMesh, PlannerError
from planner.terrain import (
    check_grid,
    check_mesh,
    check_points,
    check_polygons,
    check_query_points,
)

SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
QUAD_VERTICES = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
QUAD_FACES = [[0, 1, 2], [0, 2, 3]]


def rejected(kind: type[PlannerError], call: Any, *args: Any, **kw: Any) -> PlannerError:
    with pytest.raises(kind) as info:
        call(*args, **kw)
    err = info.value
    assert err.message and err.code == "InvalidInput"
    assert isinstance(err.detail, dict)
    return err


# ------------------------------------------------------------------- check_grid


def test_check_grid_converts_and_splits_the_spacing() -> None:
    z, dx, dy, origin = check_grid([[0, 1], [2, 3]], 0.5, (10, -2))
    assert z.dtype == np.float64 and z.shape == (2, 2)
    assert (dx, dy) == (0.5, 0.5)
    assert origin.dtype == np.float64 and origin.tolist() == [10.0, -2.0]
    _, dx, dy, _ = check_grid(np.zeros((3, 4), dtype=np.int32), [0.25, 2], [0, 0])
    assert (dx, dy) == (0.25, 2.0)


@pytest.mark.parametrize(("z", "spacing", "origin", "field", "needle"), [
    ([[0, 1], [2]], 1.0, (0, 0), "heightmap.z", "consistent shape"),
    ([0, 1, 2], 1.0, (0, 0), "heightmap.z", "rectangular 2-D"),
    ([[0, 1, 2]], 1.0, (0, 0), "heightmap.z", "at least 2x2"),
    ([[0, 1], [2, float("nan")]], 1.0, (0, 0), "heightmap.z", "non-finite"),
    ([[0, 1], [2, 3]], [1, 2, 3], (0, 0), "heightmap.spacing", "[dx, dy]"),
    ([[0, 1], [2, 3]], 0.0, (0, 0), "heightmap.spacing", "positive"),
    ([[0, 1], [2, 3]], [1, -1], (0, 0), "heightmap.spacing", "positive"),
    ([[0, 1], [2, 3]], float("inf"), (0, 0), "heightmap.spacing", "non-finite"),
    ([[0, 1], [2, 3]], 1.0, (0, 0, 0), "heightmap.origin", "[x, y]"),
    ([[0, 1], [2, 3]], 1.0, (0, float("inf")), "heightmap.origin", "non-finite"),
])
def test_check_grid_rejects(z: Any, spacing: Any, origin: Any, field: str, needle: str) -> None:
    err = rejected(InvalidMesh, check_grid, z, spacing, origin)
    assert err.detail["field"] == field and needle in err.message, err.message


def test_check_grid_names_the_bad_cell() -> None:
    z = np.zeros((3, 4))
    z[2, 1] = np.inf
    err = rejected(InvalidMesh, check_grid, z, 1.0, (0, 0))
    assert err.detail == {"field": "heightmap.z", "index": [2, 1]}
    assert "[2, 1]" in err.message


# ------------------------------------------------------------------- check_points


def test_check_points_converts() -> None:
    pts = check_points([[0, 0, 1], [1, 0, 2], [0, 1, 3]])
    assert pts.dtype == np.float64 and pts.shape == (3, 3)


@pytest.mark.parametrize(("points", "needle", "index"), [
    ([[0, 0], [1, 0], [0, 1]], "[x, y, z]", None),
    ([[0, 0, 0], [1, 0, 0]], "at least 3", None),
    ([[0, 0, 0], [1, 0, 0], [0, 1, float("nan")]], "non-finite", [2, 2]),
    ([[0, 0, 0], [1, 0, 0], [2, 5, 0], [1, 0, 3]], "same [x, y]", 1),
    ([[0, 0, 0], [1, 1, 5], [2, 2, 1], [3, 3, 0]], "collinear", None),
])
def test_check_points_rejects(points: Any, needle: str, index: Any) -> None:
    err = rejected(InvalidMesh, check_points, points)
    assert err.detail["field"] == "points" and needle in err.message, err.message
    assert err.detail.get("index") == index


# ------------------------------------------------------------------- check_mesh


def test_check_mesh_converts() -> None:
    verts, faces = check_mesh(QUAD_VERTICES, np.array(QUAD_FACES, dtype=np.int32))
    assert verts.dtype == np.float64 and faces.dtype == np.int64
    assert faces.tolist() == QUAD_FACES
    _, faces = check_mesh(QUAD_VERTICES, [[0.0, 1.0, 2.0], [0.0, 2.0, 3.0]])  # whole floats
    assert faces.dtype == np.int64 and faces.tolist() == QUAD_FACES


def fan(n: int) -> tuple[list[list[float]], list[list[int]]]:
    """``n`` triangles round vertex 0 (a closed fan for n >= 3 with the last closing)."""
    ring = [[np.cos(2 * np.pi * k / n), np.sin(2 * np.pi * k / n), 0.0] for k in range(n)]
    return [[0.0, 0.0, 0.0], *ring], [[0, 1 + k, 1 + (k + 1) % n] for k in range(n)]


@pytest.mark.parametrize(("vertices", "faces", "needle", "extra"), [
    ([[0, 0, 0], [1, 0, 0]], [[0, 1, 1]], "at least 3", {}),
    ([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], "at least 3", {}),
    ([[0, 0, 0], [1, 0, 0], [0, 1, float("inf")]], [[0, 1, 2]], "non-finite",
     {"index": [2, 2]}),
    (QUAD_VERTICES, [[0, 1.5, 2]], "integer vertex indices", {}),
    (QUAD_VERTICES, [[0, 1, 2, 3]], "[i, j, k]", {}),
    (QUAD_VERTICES, [], "non-empty", {}),
    (QUAD_VERTICES, [[0, 1, 2], [0, 2, 4]], "outside 0..3", {"index": 1}),
    (QUAD_VERTICES, [[0, 1, 2], [0, -1, 3]], "outside 0..3", {"index": 1}),
    (QUAD_VERTICES, [[0, 1, 2], [3, 3, 1]], "repeats a vertex", {"index": 1}),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], [[0, 1, 3], [0, 1, 2]], "zero area",
     {"index": 1}),
    (QUAD_VERTICES, [[0, 1, 2], [0, 2, 3], [2, 1, 0]], "repeated", {"index": 0}),
])
def test_check_mesh_rejects(vertices: Any, faces: Any, needle: str,
                            extra: dict[str, Any]) -> None:
    err = rejected(InvalidMesh, check_mesh, vertices, faces)
    assert needle in err.message, err.message
    assert err.detail["field"] in ("mesh.vertices", "mesh.faces")
    for key, value in extra.items():
        assert err.detail[key] == value, err.detail


def test_check_mesh_rejects_an_edge_of_three_faces() -> None:
    verts = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0.5, 0.5, 1]]
    faces = [[0, 1, 2], [0, 1, 3], [0, 1, 4]]  # edge 0-1 in all three
    err = rejected(InvalidMesh, check_mesh, verts, faces)
    assert err.detail["edge"] == [0, 1] and "more than two faces" in err.message


def test_check_mesh_rejects_two_pieces_joined_at_a_vertex() -> None:
    verts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0], [2, 2, 0]]
    err = rejected(InvalidMesh, check_mesh, verts, [[0, 1, 2], [2, 3, 4]])
    assert err.detail["vertex"] == 2 and "non-manifold vertex" in err.message


def test_check_mesh_accepts_a_closed_fan_and_an_open_one() -> None:
    for n in (3, 6):
        verts, faces = fan(n)
        check_mesh(verts, faces)  # every edge in at most two faces, one rim loop
        check_mesh(verts, faces[:-1])


# ------------------------------------------------------------------- check_polygons


def test_check_polygons_gives_shapely_polygons() -> None:
    closed = [*SQUARE, SQUARE[0]]  # a closing corner is dropped
    with_z = [[x, y, 7.0] for x, y in SQUARE]  # z is ignored
    polys = check_polygons([SQUARE, closed, with_z])
    assert [p.area for p in polys] == [1.0, 1.0, 1.0]
    assert [len(p.exterior.coords) for p in polys] == [5, 5, 5]
    assert check_polygons([]) == []


@pytest.mark.parametrize(("ring", "needle"), [
    ([[0, 0], [1, 0]], "three distinct corners"),
    ([[0, 0], [1, 0], [1, 0], [0, 0]], "three distinct corners"),
    ([[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0]], "[x, y] corners"),
    ([[0, 0], [1, 1], [2, 2]], "collinear"),
    ([[0, 0], [1, 1], [1, 0], [0, 1]], "not a simple polygon"),
    ([[0, 0], [1, float("nan")], [1, 1]], "non-finite"),
    ([[0, 0], "ab", [1, 1]], "consistent shape"),
])
def test_check_polygons_rejects(ring: Any, needle: str) -> None:
    err = rejected(InvalidInput, check_polygons, [SQUARE, ring], "obstacles")
    assert needle in err.message, err.message
    assert err.detail.get("index", 1) == 1 or err.detail["field"] == "obstacles[1]"
    assert "1" in err.message  # the second ring is named


def test_check_polygons_names_its_field() -> None:
    err = rejected(InvalidInput, check_polygons, [[[0, 0], [1, 0]]], "no_go")
    assert err.detail == {"field": "no_go", "index": 0} and "no_go[0]" in err.message


# ------------------------------------------------------------------- check_query_points


def test_check_query_points_drops_z_and_keeps_one_point() -> None:
    xy = check_query_points([[1, 2, 99], [3, 4, -1]])
    assert xy.dtype == np.float64 and xy.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert xy.flags["C_CONTIGUOUS"]
    assert check_query_points([5, 6]).tolist() == [[5.0, 6.0]]
    assert check_query_points([5, 6, float("nan")]).tolist() == [[5.0, 6.0]]  # z ignored


@pytest.mark.parametrize(("points", "detail"), [
    ([[1, 2], [3]], {"field": "sources"}),
    ([[1, 2, 3, 4]], {"field": "sources"}),
    ([[[1, 2]]], {"field": "sources"}),
    ([[1, 2], [float("inf"), 0]], {"field": "sources", "index": 1}),
    ([[1, 2], [0, float("nan")], [3, 3]], {"field": "sources", "index": 1}),
    ("here", {"field": "sources"}),
])
def test_check_query_points_rejects(points: Any, detail: dict[str, Any]) -> None:
    err = rejected(InvalidInput, check_query_points, points, "sources")
    assert not isinstance(err, InvalidMesh)
    assert err.detail == detail and "sources" in err.message
