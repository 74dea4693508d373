"""Landmark (ALT) bounds of the exact search, against the exact MMP oracle (pygeodesic).

The landmark distances must be the oracle's; every bound the search keys with must be a
lower bound of the true rest (at vertices, at points inside edges, at goals inside
faces); searches with landmarks must answer exactly what they answer without, with
fewer windows; and where the bound is tight (the source is a landmark, so every key on
the geodesic equals the answer) the search must still stop on the exact answer.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pygeodesic import geodesic  # the exact oracle, a [test] dependency: never skipped

from planner.geodesic import SurfaceSolver
from planner.geodesic.alt import goal_bounds, interval_bound, vertex_bound
from planner.geodesic.ends import Snapped
from planner.geodesic.exact import NO_GOALS, SearchResult, run_exact_search
from planner.geodesic.landmarks import (
    Landmarks,
    build_landmarks,
    choose_landmarks,
    landmark_arrays,
    restore_landmarks,
)
from planner.terrain import TerrainMesh, terrain_from_heightmap

SIZE = 25


def _terrain(obstacle: bool) -> TerrainMesh:
    """A seeded 25 x 25 rough heightmap (spacing 0.25), with or without an obstacle."""
    rng = np.random.default_rng(2525)
    ax = 0.25 * np.arange(SIZE)
    x, y = ax[None, :], ax[:, None]
    z = 0.8 * np.sin(1.1 * x) * np.cos(0.9 * y) + 0.4 * np.cos(1.7 * x + 0.5 * y)
    z = z + rng.normal(0.0, 0.05, (SIZE, SIZE))
    obstacles = [[[2.1, 1.9], [3.9, 2.2], [3.4, 3.8], [2.4, 3.3]]] if obstacle else []
    return terrain_from_heightmap(z, 0.25, obstacles=obstacles)


@pytest.fixture(scope="module", params=["open", "obstacle"])
def case(request: pytest.FixtureRequest) -> tuple[TerrainMesh, SurfaceSolver, Landmarks]:
    terrain = _terrain(request.param == "obstacle")
    solver = SurfaceSolver(terrain, threads=1)
    lm = build_landmarks(solver.topology, solver.vertex_graph, solver._piece, 4,
                         max_windows=10**8, threads=2)
    assert lm is not None
    return terrain, solver, lm


def _oracle(terrain: TerrainMesh) -> tuple[geodesic.PyGeodesicAlgorithmExact, np.ndarray]:
    """The oracle on the passable faces, and each terrain vertex's index in it (-1: unused)."""
    faces = terrain.faces[terrain.passable]
    used = np.unique(faces)
    index = np.full(terrain.n_vertices, -1)
    index[used] = np.arange(len(used))
    return geodesic.PyGeodesicAlgorithmExact(terrain.vertices[used], index[faces]), index


def _search(solver: SurfaceSolver, a: np.ndarray, targets: np.ndarray,
            lm: Landmarks | None) -> SearchResult:
    """A* from point ``a`` towards each of ``targets`` (xy) in turn."""
    snapped = solver._snap(np.vstack([a[None, :2], targets[:, :2]]), "points")
    ends = solver.ends(snapped)
    return run_exact_search(
        solver.topology, ends[0], snapped.xyz[0],
        np.concatenate([e.face for e in ends[1:]]), np.concatenate([e.bary for e in ends[1:]]),
        np.concatenate([e.vertices for e in ends[1:]]), goals=snapped.xyz[1:],
        max_windows=10**9, stop=np.zeros(1, dtype=np.int8),
        landmarks=lm)


def _final(res: SearchResult, t_vertex: np.ndarray) -> np.ndarray:
    d = res.t_dist.copy()
    on = t_vertex >= 0
    d[on] = np.minimum(d[on], res.v_dist[t_vertex[on]])
    return d


def test_landmark_distances_are_the_oracles(case: tuple[TerrainMesh, SurfaceSolver, Landmarks]
                                            ) -> None:
    terrain, solver, lm = case
    oracle, index = _oracle(terrain)
    assert lm.count == 4 and len(set(lm.vertices.tolist())) == 4
    used = np.flatnonzero(index >= 0)
    for i, v in enumerate(lm.vertices):
        want = oracle.geodesicDistances(np.array([index[v]]), None)[0]
        assert_allclose(lm.distances[used, i], want, rtol=1e-9, atol=1e-12)
    # the landmarks lie apart: the second is the farthest from the first over mesh edges
    graph_far = choose_landmarks(solver.vertex_graph, solver._piece, 2)
    assert graph_far.tolist() == lm.vertices[:2].tolist()


def test_every_bound_is_below_the_true_rest(case: tuple[TerrainMesh, SurfaceSolver, Landmarks]
                                            ) -> None:
    _, solver, lm = case
    t = solver.topology
    rng = np.random.default_rng(5)
    glm = np.empty((lm.count, 2))
    for goal_face in rng.choice(len(t.faces), 6, replace=False):
        bary = rng.dirichlet(np.ones(3))
        goal = bary @ t.vertices[t.faces[goal_face]]
        goal_bounds(t.vertices, t.faces, lm.distances, int(goal_face), bary, -1, goal, glm)
        # exact distances from the goal to every vertex and to points inside edges
        source = solver.ends(Snapped(np.array([int(goal_face)]), goal[None, :]))[0]
        edges = rng.choice(len(t.edges), 40, replace=False)
        frac = rng.uniform(0.0, 1.0, (40, 2))
        frac.sort(axis=1)
        p_face = t.edge_faces[edges, 0]
        corner = t.faces[p_face]
        ends_a, ends_b = t.edges[edges, 0], t.edges[edges, 1]
        samples = np.linspace(0.0, 1.0, 5)
        pts, faces, barys = [], [], []
        for k in range(40):
            for s in samples:
                f = frac[k, 0] + s * (frac[k, 1] - frac[k, 0])
                bary = (corner[k] == ends_a[k]) * (1.0 - f) + (corner[k] == ends_b[k]) * f
                pts.append(bary @ t.vertices[corner[k]])
                faces.append(p_face[k])
                barys.append(bary)
        res = run_exact_search(t, source, goal, np.array(faces), np.array(barys),
                               np.full(len(faces), -1, dtype=np.int64), goals=NO_GOALS,
                               max_windows=10**9, stop=np.zeros(1, dtype=np.int8))
        rest = res.t_dist.reshape(40, len(samples))
        none = np.zeros(0, dtype=np.int64)
        to_vertex = run_exact_search(t, source, goal, none, np.zeros((0, 3)), none,
                                     goals=NO_GOALS, max_windows=10**9,
                                     stop=np.zeros(1, dtype=np.int8)).v_dist
        # the goal's bounds hold its true landmark distances
        assert (glm[:, 0] <= to_vertex[lm.vertices] * (1 + 1e-12)).all()
        assert (glm[:, 1] >= to_vertex[lm.vertices] * (1 - 1e-12)).all()
        for k in range(40):
            a, b = int(ends_a[k]), int(ends_b[k])
            length = float(np.linalg.norm(t.vertices[a] - t.vertices[b]))
            bound = interval_bound(lm.distances, glm, a, b, length, frac[k, 0], frac[k, 1])
            assert bound <= rest[k].min() * (1 + 1e-12) + 1e-12
        for v in range(len(t.vertices)):
            if np.isfinite(to_vertex[v]):
                assert vertex_bound(lm.distances, glm, v) <= to_vertex[v] * (1 + 1e-12) + 1e-12


def test_searches_with_landmarks_are_exact_and_smaller(
        case: tuple[TerrainMesh, SurfaceSolver, Landmarks]) -> None:
    terrain, solver, lm = case
    oracle, index = _oracle(terrain)
    rng = np.random.default_rng(9)
    used = np.flatnonzero(index >= 0)
    windows = {False: 0, True: 0}
    for _ in range(6):
        picks = rng.choice(used, 6, replace=False)
        xyz = terrain.vertices[picks]
        t_vertex = np.array([solver.ends(solver._snap(p[None, :2], "p"))[0].vertices[0]
                             for p in xyz[1:]])
        want = oracle.geodesicDistances(np.array([index[picks[0]]]),
                                        index[picks[1:]])[0]
        answers = {}
        for with_lm in (False, True):
            res = _search(solver, xyz[0], xyz[1:], lm if with_lm else None)
            answers[with_lm] = _final(res, t_vertex)
            windows[with_lm] += len(res.win_edge)
        assert_allclose(answers[True], want, rtol=1e-9)
        assert_allclose(answers[True], answers[False], rtol=1e-12)
    assert windows[True] < windows[False]


def test_a_tight_bound_still_stops_on_the_exact_answer(
        case: tuple[TerrainMesh, SurfaceSolver, Landmarks]) -> None:
    """From a landmark every key on the geodesic is the answer itself (the bound is
    tight, and ties with every vertex nearer the landmark than the goal: no guidance,
    but no early stop either); towards a landmark the bound is the exact rest at every
    vertex."""
    terrain, solver, lm = case
    oracle, index = _oracle(terrain)
    rng = np.random.default_rng(3)
    used = np.flatnonzero(index >= 0)
    for i in range(2):
        far = lm.vertices[i]
        others = rng.choice(used[used != far], 5, replace=False)
        want = oracle.geodesicDistances(np.array([index[far]]), index[others])[0]
        src = terrain.vertices[far]
        res = _search(solver, src, terrain.vertices[others], lm)
        t_vertex = np.array([solver.ends(solver._snap(p[None, :2], "p"))[0].vertices[0]
                             for p in terrain.vertices[others]])
        assert_allclose(_final(res, t_vertex), want, rtol=1e-9)
        # towards the landmark: the bound at each vertex is its exact distance there
        glm = np.empty((lm.count, 2))
        t = solver.topology
        face = int(t.vertex_faces[t.vertex_faces_ptr[far]])
        bary = (t.faces[face] == far).astype(float)
        goal_bounds(t.vertices, t.faces, lm.distances, face, bary, int(far), src, glm)
        for v in others:
            assert_allclose(vertex_bound(lm.distances, glm, int(v)), lm.distances[v, i],
                            rtol=1e-9)


def test_landmark_arrays_round_trip_and_refuse_damage(
        case: tuple[TerrainMesh, SurfaceSolver, Landmarks]) -> None:
    terrain, _, lm = case
    arrays = landmark_arrays(lm)
    back = restore_landmarks(arrays, terrain.n_vertices)
    assert back is not None
    assert_allclose(back.distances, lm.distances, rtol=0, atol=0)
    assert back.vertices.tolist() == lm.vertices.tolist()
    assert restore_landmarks({}, terrain.n_vertices) is None
    with pytest.raises(ValueError):
        restore_landmarks(arrays, terrain.n_vertices + 1)
    for damage in ("nan", "negative", "landmark", "format"):
        bad = {k: v.copy() for k, v in arrays.items()}
        if damage == "nan":
            bad["landmarks_distances"][3, 0] = np.nan
        elif damage == "negative":
            bad["landmarks_distances"][3, 1] = -1.0
        elif damage == "landmark":
            bad["landmarks_distances"][lm.vertices[2], 2] = 0.5
        else:
            bad["landmarks_format"][0] = 99
        with pytest.raises(ValueError):
            restore_landmarks(bad, terrain.n_vertices)

