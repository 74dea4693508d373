"""The exact window search on rough ground with exact ties, against exact MMP (pygeodesic).

Heights drawn uniformly in 0..3 m and rounded to 0.1 m on a 1 m grid give many saddles,
vertices reached exactly along an edge from another saddle, and equal distances.  On
such ground a window that reaches a vertex later than its best path once dropped the
child on the side that path arrives from even when the path came in through another
face round the vertex: its last segment then need not cross the child's rays, and
the geodesic beyond was lost (a pair came back up to 14 % long, depending on the end
searched from and on the order of the search).  Every search here is checked in both
directions of each pair: one pair at a time (A*), a source against all the others in
distance order, and against them by A* in turn.
"""

from __future__ import annotations

import numpy as np
import pytest
from mmp_oracle import mmp_matrix  # exact MMP (pygeodesic)

from planner.geodesic import SurfaceSolver
from planner.geodesic.ends import Snapped
from planner.geodesic.exact import NO_GOALS, run_exact_search
from planner.terrain import TerrainMesh, terrain_from_heightmap

RTOL = 1e-9


def rough_ties(size: int, seed: int, points: int) -> tuple[TerrainMesh, np.ndarray]:
    """A ``size`` x ``size`` grid of heights in 0..3 m rounded to 0.1 m, spacing 1 m,
    and ``points`` seeded points on it."""
    rng = np.random.default_rng([size, seed])
    z = np.round(rng.uniform(0.0, 3.0, (size, size)), 1)
    return terrain_from_heightmap(z, 1.0), rng.uniform(0.3, size - 1.3, (points, 2))


def pair_distance(solver: SurfaceSolver, pts: Snapped, i: int, j: int) -> float:
    """The exact search from point ``i`` towards point ``j`` (A*), not the other way."""
    dist, _ = solver.exact_pair(int(pts.face[i]), pts.xyz[i], int(pts.face[j]), pts.xyz[j],
                                path=False)
    return dist


def row_distances(solver: SurfaceSolver, pts: Snapped, i: int, *, a_star: bool) -> np.ndarray:
    """One search from point ``i`` to every point: in distance order, or A* in turn."""
    ends = solver.ends(pts)
    bary = np.concatenate([e.bary for e in ends])
    on_vertex = np.array([e.vertices[0] for e in ends])
    res = run_exact_search(solver.topology, ends[i], pts.xyz[i], pts.face, bary, on_vertex,
                           goals=pts.xyz if a_star else NO_GOALS, max_windows=10**9,
                           stop=np.zeros(1, dtype=np.int8))
    got = res.t_dist.copy()
    hit = on_vertex >= 0
    got[hit] = np.minimum(got[hit], res.v_dist[on_vertex[hit]])
    return got


def check_every_search(terrain: TerrainMesh, xy: np.ndarray) -> None:
    """Every pair of the points, both ways, in every search, against the oracle (which
    needs each point in a face of its own: of two in one face the second is left out)."""
    solver = SurfaceSolver(terrain, threads=1)
    _, first = np.unique(solver._snap(xy, "points").face, return_index=True)
    assert len(first) >= min(len(xy), 4)
    pts = solver._snap(xy[np.sort(first)], "points")
    want = mmp_matrix(terrain, pts.xyz)
    n = len(pts.face)
    pairs = np.array([[pair_distance(solver, pts, i, j) if i != j else 0.0
                       for j in range(n)] for i in range(n)])
    for name, got in (("pair", pairs),
                      ("row", np.array([row_distances(solver, pts, i, a_star=False)
                                        for i in range(n)])),
                      ("a* in turn", np.array([row_distances(solver, pts, i, a_star=True)
                                               for i in range(n)]))):
        off = ~np.eye(n, dtype=bool)
        rel = (got[off] - want[off]) / want[off]
        worst = int(np.argmax(np.abs(rel)))
        assert np.abs(rel).max() <= RTOL, (
            f"{name} search: pair {np.argwhere(off)[worst].tolist()} is {got[off][worst]!r}, "
            f"exact {want[off][worst]!r} ({rel[worst]:+.2e})")


@pytest.mark.parametrize(("size", "seed", "i", "j"), [
    (10, 5, 3, 5),  # 8.2 % long from 3: the arrival within π on both sides of a vertex
    (12, 58, 5, 4),  # 0.3 % long from 5 by A*: the arrival through another face
    (15, 45, 2, 4),  # 14 % long from 2
])
def test_a_pair_once_searched_too_long_is_exact_both_ways(size: int, seed: int, i: int,
                                                          j: int) -> None:
    terrain, xy = rough_ties(size, seed, 6)
    check_every_search(terrain, xy[[i, j]])


@pytest.mark.parametrize(("size", "seed"), [(25, 6), (25, 12), (25, 15), (33, 6), (41, 13)])
def test_every_search_on_rough_ground_with_ties_is_exact(size: int, seed: int) -> None:
    terrain, xy = rough_ties(size, seed, 10)
    check_every_search(terrain, xy)


def test_small_rough_grids_are_exact_in_every_search() -> None:
    for size in (10, 12, 15):
        for seed in range(12):
            terrain, xy = rough_ties(size, seed, 6)
            check_every_search(terrain, xy)
