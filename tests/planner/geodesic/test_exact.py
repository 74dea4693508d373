"""The exact window search on its own: orders and modes must agree exactly.

:func:`planner.geodesic.exact.run_exact_search` answers one source against one target by A*,
against many in plain Dijkstra order, or against many by A* towards each in turn.
All are exact, so they must give the same distances; a window cap must give up
cleanly (nan) rather than return a wrong number.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.geodesic import SurfaceSolver
from planner.geodesic.ends import Snapped
from planner.geodesic.exact import NO_GOALS, SearchResult, SearchStore, run_exact_search
from planner.terrain import TerrainMesh

NO_GOAL = NO_GOALS


def _targets(solver: SurfaceSolver, xy: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    snapped = solver._snap(xy, "points")
    bary = np.concatenate([end.bary for end in solver.ends(snapped)])
    return snapped.face, snapped.xyz, bary, np.full(len(xy), -1, dtype=np.int64)


def _search_all(solver: SurfaceSolver, face: int, point: np.ndarray, t_face: np.ndarray,
                t_bary: np.ndarray, t_vertex: np.ndarray, goals: np.ndarray,
                max_windows: int = 10**9, store: SearchStore | None = None) -> SearchResult:
    source = solver.ends(Snapped(np.array([face]), point[None, :]))[0]
    return run_exact_search(solver.topology, source, point, t_face, t_bary, t_vertex,
                            goals=goals, max_windows=max_windows,
                            stop=np.zeros(1, dtype=np.int8), store=store)


def _search(solver: SurfaceSolver, face: int, point: np.ndarray, t_face: np.ndarray,
            t_bary: np.ndarray, t_vertex: np.ndarray, goals: np.ndarray,
            max_windows: int = 10**9) -> np.ndarray:
    return _search_all(solver, face, point, t_face, t_bary, t_vertex, goals, max_windows)[0]


def _passable(solver: SurfaceSolver, seed: int, n: int) -> np.ndarray:
    """Those of ``n`` seeded random points of the 8 x 8 map that are passable."""
    cand = np.random.default_rng(seed).uniform(0.0, 8.0, (n, 2))
    return cand[np.array(solver.classify(cand)[1]) == "ok"]


@pytest.mark.parametrize("count", [10, 5])  # past _FEW_TARGETS a table over the faces
def test_one_search_for_many_targets_equals_a_star_per_pair(
        rough: tuple[TerrainMesh, SurfaceSolver], count: int) -> None:
    _, solver = rough
    xy = _passable(solver, 31, 40)[:count]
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
    capped = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1:],
                     max_windows=5)
    assert np.isnan(capped).all()
    full = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1:])
    assert_allclose(full, solver.matrix(xy[:1], xy[1:])[0], rtol=1e-9)


@pytest.mark.parametrize("count", [12, 5])  # past _FEW_TARGETS a table over the faces
def test_a_star_towards_each_target_in_turn_equals_a_star_per_pair(
        rough: tuple[TerrainMesh, SurfaceSolver], count: int) -> None:
    _, solver = rough
    xy = _passable(solver, 41, 60)[:count]
    t = solver.topology
    corner = t.vertices[t.faces[solver._snap(xy[2:3], "p").face[0], 0], :2]
    xy = np.vstack([xy, xy[1] + 1e-4, corner])  # two targets in one face; one on a vertex
    faces, xyz, bary, _ = _targets(solver, xy)
    ends = solver.ends(Snapped(faces, xyz))
    on_vertex = np.array([e.vertices[0] for e in ends])
    assert (on_vertex >= 0).sum() >= 1
    want = solver.matrix(xy)
    src = 0
    for order in (np.arange(1, len(xy)), np.arange(len(xy) - 1, 0, -1)):  # near or far first
        res = _search_all(solver, int(faces[src]), xyz[src], faces[order], bary[order],
                          on_vertex[order], xyz[order])
        got = res.t_dist.copy()
        hit = on_vertex[order] >= 0
        got[hit] = np.minimum(got[hit], res.v_dist[on_vertex[order][hit]])
        assert_allclose(got, want[src, order], rtol=1e-9, atol=1e-12)


def test_window_cap_keeps_the_targets_already_final(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    xy = np.array([[0.5, 0.5], [0.9, 0.8], [1.6, 1.2], [7.5, 7.5]])
    faces, xyz, bary, none = _targets(solver, xy)
    want = solver.matrix(xy[:1], xy[1:])[0]
    full = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1:])
    assert_allclose(full, want, rtol=1e-9)
    # a cap between the near targets and the far one: the near ones stay answered
    windows = [len(_search_all(solver, int(faces[0]), xyz[0], faces[1:k], bary[1:k],
                               none[1:k], xyz[1:k]).win_edge) for k in (3, 4)]
    capped = _search(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], xyz[1:],
                     max_windows=(windows[0] + windows[1]) // 2)
    assert_allclose(capped[:2], want[:2], rtol=1e-9)
    assert np.isnan(capped[2])


def test_a_store_reused_from_search_to_search_changes_no_answer(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    xy = np.array([[0.5, 0.5], [7.5, 7.5], [1.0, 6.5], [6.8, 1.2], [4.0, 7.6]])
    faces, xyz, bary, none = _targets(solver, xy)
    store = SearchStore()
    store.arrays = (np.empty((8, 8)), np.empty((8, 2), dtype=np.int32), np.empty(8),
                    np.empty(8, dtype=np.int64))  # room for little: the searches grow it

    def run(k: int, kept: SearchStore | None) -> SearchResult:
        rest = np.array([j for j in range(len(xy)) if j != k])
        return _search_all(solver, int(faces[k]), xyz[k], faces[rest], bary[rest], none[rest],
                           xyz[rest], store=kept)

    for k in range(len(xy)):
        shared = run(k, store)
        alone = run(k, None)
        for got, want in zip(shared, alone, strict=True):
            assert_allclose(got, want, rtol=0, atol=0)
    assert store.arrays[0].shape[0] > 8  # it grew, and was kept


def test_a_store_adds_up_what_its_searches_did(rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    xy = np.array([[0.5, 0.5], [7.5, 7.5], [1.0, 6.5], [6.8, 1.2]])
    faces, xyz, bary, none = _targets(solver, xy)
    store = SearchStore()
    made = 0
    for goals in (xyz[1:], NO_GOAL):  # A* towards each in turn, then distance order
        res = _search_all(solver, int(faces[0]), xyz[0], faces[1:], bary[1:], none[1:], goals,
                          store=store)
        made += len(res.win_edge)
    taken, vertices, dropped, rekeyed, windows = store.counts.tolist()
    assert windows == made
    # every window made was taken or is still queued; vertices and drops are among those
    # taken; the A* search keyed its queue again for each next goal, the other never
    assert 0 < vertices < taken and 0 <= dropped < taken - vertices and rekeyed > 0
    assert taken - vertices <= windows
