"""The exact window search on its own: orders and modes must agree exactly.

``SurfaceSolver`` runs one A* search per pair; :func:`planner.geodesic.exact_search`
can also answer one source against many targets in plain Dijkstra order.  Both
are exact, so they must give the same distances; a window cap must give up
cleanly (nan) rather than return a wrong number.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.geodesic import SurfaceSolver, exact_search
from planner.geodesic.solver import _bary
from planner.terrain import TerrainMesh

NO_GOAL = np.full(3, np.nan)


def _targets(solver: SurfaceSolver, xy: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    snapped = solver._snap(xy, "points")
    t = solver.topology
    bary = np.array([_bary(t.vertices[t.faces[f]], p) for f, p in zip(snapped.face, snapped.xyz,
                                                                          strict=True)])
    return snapped.face, snapped.xyz, bary, np.full(len(xy), -1, dtype=np.int64)


def _search(solver: SurfaceSolver, face: int, point: np.ndarray, t_face: np.ndarray,
            t_bary: np.ndarray, t_vertex: np.ndarray, goal: np.ndarray,
            max_windows: int = 10**9) -> np.ndarray:
    t = solver.topology
    source = solver._end(face, point)
    return exact_search(t.vertices, t.faces, t.face_edges, t.edge_faces, t.vertex_faces_ptr,
                        t.vertex_faces, t.vertex_angle, t.corner_angles, t.rim_vertex,
                        source.faces, point, source.vertex, t_face, t_bary, t_vertex, np.inf, goal,
                        max_windows, np.zeros(1, dtype=np.int8))[0]


@pytest.mark.parametrize("count", [10, 5])  # past _FEW_TARGETS a table over the faces
def test_one_search_for_many_targets_equals_a_star_per_pair(
        rough: tuple[TerrainMesh, SurfaceSolver], count: int) -> None:
    _, solver = rough
    rng = np.random.default_rng(31)
    cand = rng.uniform(0.0, 8.0, (40, 2))
    xy = cand[np.array(solver.classify(cand)[1]) == "ok"][:count]
    xy = np.vstack([xy, xy[1] + 1e-4])  # two targets in one face
    faces, xyz, bary, none = _targets(solver, xy)
    assert faces[-1] == faces[1]
    want = solver.matrix(xy)  # one A* search per pair
    for i in range(len(xy)):
        row = _search(solver, int(faces[i]), xyz[i], faces, bary, none, NO_GOAL)
        assert_allclose(row, want[i], rtol=1e-9, atol=1e-12)


def test_window_cap_gives_up_with_nan(rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    xy = np.array([[0.5, 0.5], [7.5, 7.5]])
    faces, xyz, bary, none = _targets(solver, xy)
    capped = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1],
                     max_windows=5)
    assert np.isnan(capped).all()
    full = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1])
    assert_allclose(full, solver.matrix(xy[:1], xy[1:])[0], rtol=1e-9)
