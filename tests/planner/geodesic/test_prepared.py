"""A solver prepared from its own stored arrays answers as the one that built them."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh, terrain_from_heightmap


def test_prepared_arrays_round_trip(rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    terrain, solver = rough
    arrays = {k: v.copy() for k, v in solver.prepared_arrays().items()}
    loaded = SurfaceSolver(terrain, prepared=arrays)
    points = np.array([[0.4, 0.6], [7.2, 7.5], [6.9, 1.1], [1.3, 6.6]])
    assert_allclose(loaded.matrix(points), solver.matrix(points), rtol=0, atol=0)
    a, b = solver.route(points[0], points[1]), loaded.route(points[0], points[1])
    assert_allclose(b.points, a.points, rtol=0, atol=0)
    assert loaded.classify([[3.5, 3.5], [50.0, 1.0]])[1] == solver.classify(
        [[3.5, 3.5], [50.0, 1.0]])[1]


def test_prepared_arrays_of_another_terrain_are_refused(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    terrain, solver = rough
    other = SurfaceSolver(terrain_from_heightmap(np.zeros((5, 5)), 1.0))
    with pytest.raises(ValueError, match=r"do not fit|prepared"):
        SurfaceSolver(terrain, prepared=other.prepared_arrays())
    arrays = solver.prepared_arrays()
    with pytest.raises(ValueError, match="format"):
        SurfaceSolver(terrain, prepared={**arrays, "format": np.array([99])})
    with pytest.raises(ValueError, match="lack"):
        SurfaceSolver(terrain, prepared={k: v for k, v in arrays.items() if k != "piece"})
