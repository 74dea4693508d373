"""Draped paths as upper bounds (planner.geodesic.drape), checked against exact MMP
(pygeodesic) on seeded meshes, and the capped edge searches of a plan's bounded matrix."""

from __future__ import annotations

import numpy as np
from pygeodesic import geodesic  # the exact oracle, a [test] dependency: never skipped

from planner.geodesic import SurfaceSolver, matrix
from planner.geodesic.drape import draped_bounds
from planner.terrain import terrain_from_heightmap, terrain_from_points


def _vertex_points(solver: SurfaceSolver, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface points a hair inside a face next to each vertex (not on a corner, where
    the walk gives up), and their passable faces."""
    t = solver.topology
    faces = t.vertex_faces[t.vertex_faces_ptr[vertices]]
    centre = t.vertices[t.faces[faces]].mean(axis=1)
    xyz = t.vertices[vertices] + 1e-3 * (centre - t.vertices[vertices])
    return xyz, faces


def test_draped_bounds_are_never_below_exact_mmp_on_seeded_terrains() -> None:
    rng = np.random.default_rng(5)
    z = np.cumsum(rng.normal(0.0, 0.3, (25, 25)), axis=0)  # rough ridges
    xy = rng.uniform(0.0, 10.0, (500, 2))
    scatter = terrain_from_points(np.column_stack([xy, np.sin(xy[:, 0]) * np.cos(xy[:, 1])]))
    for terrain in (terrain_from_heightmap(z, 0.5), scatter):
        solver = SurfaceSolver(terrain)
        t = solver.topology
        picks = rng.choice(len(t.vertices), 12, replace=False)
        xyz, faces = _vertex_points(solver, picks)
        pairs = np.array([(i, j) for i in range(12) for j in range(i + 1, 12)])
        bound = draped_bounds(t, xyz, faces, pairs)
        assert np.isfinite(bound).mean() > 0.8  # most walks get through
        # exact MMP between the same surface points: add them as vertices of their faces
        mmp = geodesic.PyGeodesicAlgorithmExact(t.vertices, t.faces)
        exact = np.array([solver.pair_distances(xyz[[i]][:, :2], xyz[[j]][:, :2])[0]
                          for i, j in pairs])
        # our exact search agrees with MMP vertex to vertex (the reference) ...
        vv = np.array([mmp.geodesicDistance(int(picks[i]), int(picks[j]))[0] for i, j in pairs])
        near = np.linalg.norm(xyz[pairs[:, 0]] - t.vertices[picks[pairs[:, 0]]], axis=1) + \
            np.linalg.norm(xyz[pairs[:, 1]] - t.vertices[picks[pairs[:, 1]]], axis=1)
        assert np.all(np.abs(exact - vv) <= near + 1e-9 * vv)
        # ... and a draped path is a surface path: never shorter than the geodesic
        finite = np.isfinite(bound)
        assert np.all(bound[finite] >= exact[finite] * (1.0 - 1e-12))
        # nor, on rough ground, much of a bound: within the traditional Dijkstra's reach
        assert np.median(bound[finite] / exact[finite]) < 1.2


def test_a_draped_path_on_a_plane_is_the_straight_line_and_certified_tight() -> None:
    x = np.arange(11) * 0.7
    z = 0.3 * x[None, :] + 0.1 * x[:, None]  # a tilted plane: geodesics are straight
    solver = SurfaceSolver(terrain_from_heightmap(z, 0.7))
    pts = np.array([[0.33, 0.41], [6.1, 5.3], [3.05, 0.77], [0.52, 6.6]])
    snapped = solver._snap(pts, "points")
    pairs = np.array([(i, j) for i in range(4) for j in range(i + 1, 4)])
    bound = draped_bounds(solver.topology, snapped.xyz, snapped.face, pairs)
    exact = solver.pair_distances(pts[pairs[:, 0]], pts[pairs[:, 1]])
    straight = np.linalg.norm(snapped.xyz[pairs[:, 0]] - snapped.xyz[pairs[:, 1]], axis=1)
    assert np.all(np.isfinite(bound))
    np.testing.assert_allclose(bound, exact, rtol=1e-9)  # tight: the bound is the answer
    np.testing.assert_allclose(exact, straight, rtol=1e-9)
    assert np.all(bound >= exact)  # rounded up, never below


def test_a_segment_through_vertices_and_along_edges_goes_through_them() -> None:
    rng = np.random.default_rng(8)
    z = np.round(rng.normal(0.0, 0.4, (15, 15)), 2)
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0))
    # integer coordinates on a grid of spacing 1: along a row, a column, a diagonal
    # (through every vertex on it) and a knight's move (through some)
    pts = np.array([[2.0, 3.0], [12.0, 3.0], [2.0, 13.0], [12.0, 13.0], [4.0, 4.0], [8.0, 6.0],
                    [0.0, 0.0], [14.0, 14.0]])
    snapped = solver._snap(pts, "points")
    pairs = np.array([(0, 1), (0, 2), (0, 3), (4, 5), (6, 7), (1, 2)])
    bound = draped_bounds(solver.topology, snapped.xyz, snapped.face, pairs)
    exact = solver.pair_distances(pts[pairs[:, 0]], pts[pairs[:, 1]])
    assert np.all(np.isfinite(bound))
    assert np.all(bound >= exact * (1.0 - 1e-12))
    # along a grid line the draped path is the line of heights: their 3-D polyline
    row = np.column_stack([np.arange(2.0, 13.0), np.full(11, 3.0), z[3, 2:13]])
    np.testing.assert_allclose(bound[0], np.linalg.norm(np.diff(row, axis=0), axis=1).sum(),
                               rtol=1e-9)


def test_a_walk_that_meets_closed_ground_gives_no_bound() -> None:
    z = np.zeros((12, 12))
    solver = SurfaceSolver(terrain_from_heightmap(
        z, 1.0, obstacles=[[[4.2, -1.0], [6.3, -1.0], [6.3, 8.0], [4.2, 8.0]]]))
    snapped = solver._snap(np.array([[1.3, 3.1], [9.6, 3.4], [1.2, 10.4]]), "points")
    bound = draped_bounds(solver.topology, snapped.xyz, snapped.face,
                          np.array([[0, 1], [0, 2]]))
    assert np.isinf(bound[0])  # straight through the obstacle: no draped path
    assert np.isfinite(bound[1])


def test_a_big_maps_plan_bounds_without_edge_searches_are_certified_and_finite() -> None:
    rng = np.random.default_rng(11)
    z = np.round(np.cumsum(rng.normal(0.0, 0.05, (160, 160)), axis=1), 3)
    solver = SurfaceSolver(terrain_from_heightmap(z, 0.25))
    old = matrix._EDGE_VERTICES
    matrix._EDGE_VERTICES = 2_000  # a big map's rule, on a small one
    try:
        assert matrix.edge_cap(solver) == 0.0
        pts = rng.uniform(1.0, 38.0, (7, 2))
        bounded = solver.bounded_matrix(pts, neighbours=6)
    finally:
        matrix._EDGE_VERTICES = old
    exact = solver.matrix(pts)
    assert np.all(np.isfinite(bounded.upper))
    assert np.all(bounded.upper >= exact * (1.0 - 1e-12))
    np.testing.assert_allclose(bounded.upper[bounded.exact], exact[bounded.exact], rtol=1e-12)
