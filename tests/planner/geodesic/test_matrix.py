"""Matrix engines of :class:`SurfaceSolver`: the one-to-many cost model, certified upper
bounds for plans, and exact pairs; every answer checked against pairwise exact searches."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

import planner.geodesic.exact as exact_module
from planner.geodesic import SurfaceSolver
from planner.geodesic.bounds import goal_rows, neighbour_pairs
from planner.geodesic.density import WindowDensity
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
    real = exact_module.exact_search
    kinds: list[str] = []

    def counted(*args: Any) -> Any:
        goals = len(args[16])  # none: a propagation in distance order; one: A* of a pair
        kinds.append("row" if goals == 0 else "pair" if goals == 1 else "goals")
        return real(*args)

    monkeypatch.setattr(exact_module, "exact_search", counted)  # what run_exact_search runs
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
    # the model's densities as a fresh solver has them (other tests leave theirs)
    monkeypatch.setattr(solver, "density", WindowDensity(solver.density.pair))
    kinds = _count_searches(monkeypatch)
    got = solver.matrix(centre, ring)[0]
    assert kinds == ["row"]
    assert_allclose(got, reference, rtol=1e-9)


def test_two_far_destinations_are_searched_by_a_star(
        rough: tuple[TerrainMesh, SurfaceSolver], monkeypatch: pytest.MonkeyPatch) -> None:
    _, solver = rough
    points = np.array([[0.4, 0.5], [7.5, 7.3], [7.6, 0.6]])
    reference = _pairwise(solver, points)
    kinds = _count_searches(monkeypatch)
    got = solver.matrix(points)
    # one point's two pairs in one search, its targets in turn; the last pair alone (the
    # two searches may run side by side and start in either order)
    assert sorted(kinds) == ["goals", "pair"]
    assert_allclose(got, reference, rtol=1e-9)


@pytest.mark.parametrize("row_density", [1e-9, 1e9])  # propagations preferred, or A*
def test_exact_matrix_with_rows_and_pairs_equals_routes(
        rough: tuple[TerrainMesh, SurfaceSolver], monkeypatch: pytest.MonkeyPatch,
        row_density: float) -> None:
    _, solver = rough
    points = _passable(solver, np.random.default_rng(2).uniform(0.3, 7.7, (24, 2)))
    reference = _pairwise(solver, points)
    kinds = _count_searches(monkeypatch)
    monkeypatch.setattr(solver.density, "row", row_density)  # what the cost model reads
    got = solver.matrix(points)
    assert_allclose(got, reference, rtol=1e-9)
    assert_allclose(solver.matrix(points[:5], points[5:]), reference[:5, 5:], rtol=1e-9)
    if row_density < 1.0:
        assert kinds.count("row") >= 16  # then the last few points' pairs by A*
    else:
        assert "row" not in kinds and "goals" in kinds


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


@pytest.mark.parametrize("most", [None, 3])
def test_goal_rows_take_each_pair_once_from_the_busiest_point(most: int | None) -> None:
    rng = np.random.default_rng(5)
    xy = rng.uniform(0.0, 10.0, (25, 2))
    chord = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    pairs = neighbour_pairs(chord, 6)
    a, b = pairs[:, 0], pairs[:, 1]
    span = chord[a, b]
    cost = span ** 2
    budget = 4.0 * float(np.median(cost))
    rows = goal_rows(a, b, span, cost, budget, most, near_first=most is not None)
    taken = np.concatenate([r for _, r in rows])
    assert sorted(taken.tolist()) == list(range(len(pairs)))  # each pair once
    degree = np.bincount(np.concatenate([a, b]))
    reach = np.bincount(np.concatenate([a, b]), np.concatenate([span, span]))
    busiest = int(np.lexsort((reach, degree))[-1])  # the most pairs, then the longest
    mine = {k for u, r in rows if u == busiest for k in r.tolist()}
    assert mine == set(np.flatnonzero((a == busiest) | (b == busiest)).tolist())
    for u, r in rows:
        assert ((a[r] == u) | (b[r] == u)).all()  # one source's pairs
        assert (np.diff(span[r]) >= 0).all()  # nearest first
        assert len(r) == 1 or cost[r].sum() <= budget
        assert most is None or len(r) <= most
    if most is not None:  # every source's first piece before any second one
        firsts = [k for k, (u, _) in enumerate(rows) if u not in {v for v, _ in rows[:k]}]
        assert firsts == list(range(len(firsts)))
