"""Matrix engines of :class:`SurfaceSolver`: the one-to-many cost model, certified upper
bounds for plans, and exact pairs; every answer checked against pairwise exact searches."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

import planner.geodesic.matrix as matrix_module
import planner.geodesic.solver as solver_module
from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh, terrain_from_heightmap


def _passable(solver: SurfaceSolver, points: np.ndarray) -> np.ndarray:
    return points[[s == "ok" for s in solver.classify(points)[1]]]


def _pairwise(solver: SurfaceSolver, points: np.ndarray) -> np.ndarray:
    """The reference: one exact route per pair."""
    n = len(points)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i] = solver.route(points[i], points[j]).distance
    return out


def _count_searches(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    real = solver_module.exact_search
    kinds: list[str] = []

    def counted(*args: Any) -> Any:
        kinds.append("row" if np.isnan(args[16][0]) else "pair")
        return real(*args)

    monkeypatch.setattr(solver_module, "exact_search", counted)  # pairs
    monkeypatch.setattr(matrix_module, "exact_search", counted)  # rows
    return kinds


def test_a_source_with_many_destinations_is_one_propagation(
        rough: tuple[TerrainMesh, SurfaceSolver], monkeypatch: pytest.MonkeyPatch) -> None:
    _, solver = rough
    rng = np.random.default_rng(11)
    angle = rng.uniform(0.0, 2.0 * np.pi, 80)
    ring = np.column_stack([2.0 + 0.9 * np.cos(angle), 6.5 + 0.9 * np.sin(angle)])
    # a corner point and 80 destinations clustered far from it: one disc (cut by the
    # map's rim) costs less than 80 long ellipses
    centre = np.array([[7.4, 0.6]])
    reference = _pairwise(solver, np.vstack([centre, ring]))[0, 1:]
    kinds = _count_searches(monkeypatch)
    got = solver.matrix(centre, ring)[0]
    assert kinds == ["row"]
    assert_allclose(got, reference, rtol=1e-9)


def test_two_far_destinations_are_searched_pair_by_pair(
        rough: tuple[TerrainMesh, SurfaceSolver], monkeypatch: pytest.MonkeyPatch) -> None:
    _, solver = rough
    points = np.array([[0.4, 0.5], [7.5, 7.3], [7.6, 0.6]])
    reference = _pairwise(solver, points)
    kinds = _count_searches(monkeypatch)
    got = solver.matrix(points)
    assert kinds == ["pair"] * 3
    assert_allclose(got, reference, rtol=1e-9)


def test_exact_matrix_with_rows_and_pairs_equals_routes(
        rough: tuple[TerrainMesh, SurfaceSolver], monkeypatch: pytest.MonkeyPatch) -> None:
    _, solver = rough
    points = _passable(solver, np.random.default_rng(2).uniform(0.3, 7.7, (24, 2)))
    reference = _pairwise(solver, points)
    kinds = _count_searches(monkeypatch)
    got = solver.matrix(points)
    assert "pair" in kinds  # whatever the model chose, every pair is exact
    assert_allclose(got, reference, rtol=1e-9)
    assert_allclose(solver.matrix(points[:5], points[5:]), reference[:5, 5:], rtol=1e-9)


def test_bounded_matrix_is_an_upper_bound_and_exact_where_it_says(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    points = _passable(solver, np.random.default_rng(4).uniform(0.3, 7.7, (20, 2)))
    reference = _pairwise(solver, points)
    bounded = solver.bounded_matrix(points, neighbours=3)
    assert bounded.upper.shape == (len(points),) * 2 and np.isfinite(bounded.upper).all()
    assert (bounded.upper >= reference * (1.0 - 1e-9)).all()
    assert_allclose(bounded.upper[bounded.exact], reference[bounded.exact], rtol=1e-9)
    # every point's nearest neighbours were searched exactly
    assert bounded.exact.sum(axis=1).min() >= 1 + 3
    assert_allclose(bounded.upper, bounded.upper.T)
    # where the bound is exact it is no longer than the traditional Dijkstra's path
    dijkstra = solver.matrix(points, method="dijkstra")
    assert (bounded.upper[bounded.exact] <= dijkstra[bounded.exact] * (1.0 + 1e-9)).all()


def test_bounded_matrix_without_time_for_exact_work_stays_an_upper_bound(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    points = _passable(solver, np.random.default_rng(6).uniform(0.3, 7.7, (12, 2)))
    reference = _pairwise(solver, points)
    bounded = solver.bounded_matrix(points, exact_until=0.0)  # the exact work stops at once
    assert not bounded.exact[~np.eye(len(points), dtype=bool)].any()
    assert (bounded.upper >= reference * (1.0 - 1e-9)).all()
    assert np.isfinite(bounded.upper).all()


def test_bounded_matrix_across_two_pieces() -> None:
    # a wall of impassable (steep) faces splits the map into two pieces
    z = np.zeros((9, 9))
    z[:, 4] = 50.0
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0, max_slope_deg=30.0))
    points = np.array([[0.5, 0.5], [1.5, 7.0], [7.5, 0.5], [6.5, 7.5]])
    bounded = solver.bounded_matrix(points, neighbours=1)
    assert np.isinf(bounded.upper[0, 2]) and np.isinf(bounded.upper[1, 3])
    assert_allclose(bounded.upper[0, 1], np.hypot(1.0, 6.5), rtol=1e-9)  # flat: a line
    assert_allclose(solver.pair_distances(points[:2], points[2:]), [np.inf, np.inf])


def test_pair_distances_equal_the_matrix(rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    rng = np.random.default_rng(8)
    a = _passable(solver, rng.uniform(0.3, 7.7, (12, 2)))[:5]
    b = _passable(solver, rng.uniform(0.3, 7.7, (12, 2)))[:5]
    b[2] = a[2]  # a pair of one point
    got = solver.pair_distances(a, b)
    assert_allclose(got, np.diag(solver.matrix(a, b)), rtol=1e-12)
    assert got[2] == 0.0
