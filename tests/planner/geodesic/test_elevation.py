"""Climb, descent and the steepest grade along surface paths."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from planner.geodesic import SurfaceSolver
from planner.geodesic.elevation import path_elevation
from planner.terrain import face_slopes_deg, terrain_from_heightmap

# a ridge along y: heights 0, 1, 0 across x, faces at 45 degrees
ROOF = [[0.0, 1.0, 0.0]] * 3


def test_a_path_over_the_ridge_climbs_and_descends_one_metre() -> None:
    solver = SurfaceSolver(terrain_from_heightmap(ROOF, 1.0))
    path = solver.route([0, 0], [2, 1])
    e = path_elevation(path.points)
    assert_allclose([e.climb, e.descent], [1.0, 1.0], atol=1e-12)
    # the path crosses the ridge at an angle: its grade is below the faces' 45 degrees,
    # and equals the rise over the run of its straight pieces
    run = np.hypot(2.0, 1.0) / 2.0
    assert_allclose(e.max_slope_deg, np.degrees(np.arctan2(1.0, run)), atol=1e-9)
    assert e.max_slope_deg < 45.0


def test_climb_minus_descent_is_the_height_change_on_random_terrain() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 0.4, (9, 9))
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0))
    for _ in range(5):
        a, b = rng.uniform(0.0, 8.0, (2, 2))
        path = solver.route(a, b)
        pts = path.points
        e = path_elevation(pts)
        assert_allclose(e.climb - e.descent, pts[-1, 2] - pts[0, 2], atol=1e-9)
        dz = np.diff(pts[:, 2])
        assert_allclose([e.climb, e.descent], [dz[dz > 0].sum(), -dz[dz < 0].sum()])
        step = np.diff(pts, axis=0)
        run = np.hypot(step[:, 0], step[:, 1])
        grades = np.degrees(np.arctan(np.abs(step[run > 0, 2]) / run[run > 0]))
        assert_allclose(e.max_slope_deg, grades.max())
        # no straight piece of the path is steeper than the steepest face of the map
        assert e.max_slope_deg <= face_slopes_deg(solver.terrain.vertices,
                                                  solver.terrain.faces).max() + 1e-9


def test_a_single_point_path_has_no_grade() -> None:
    e = path_elevation([[1.0, 2.0, 3.0]])
    assert (e.climb, e.descent, e.max_slope_deg) == (0.0, 0.0, 0.0)
