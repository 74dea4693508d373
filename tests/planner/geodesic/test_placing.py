"""SurfaceSolver places points: causes of closed ground, snapping to passable ground."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose

from planner.errors import InObstacle
from planner.geodesic import SurfaceSolver
from planner.terrain import profile_surface, terrain_from_heightmap

ROCK = np.array([[3.0, 3.0], [6.0, 3.0], [6.0, 6.0], [3.0, 6.0]])
X = np.arange(11.0)
HILLS = 0.3 * np.sin(X[None, :] / 2.0) * np.cos(X[:, None] / 3.0)


@pytest.fixture(scope="module")
def solver() -> SurfaceSolver:
    return SurfaceSolver(terrain_from_heightmap(HILLS, 1.0, obstacles=[ROCK]))


def test_a_point_in_the_rock_moves_to_its_rim_and_routes_from_there(
        solver: SurfaceSolver) -> None:
    placed = solver.place([[3.3, 4.2], [5.0, 5.0], [1.0, 1.0]], snap_radius=0.5)
    assert placed.status == ["ok", "in_obstacle", "ok"]
    assert placed.cause == ["obstacle", "obstacle", None]
    assert placed.moved.tolist() == [True, False, False]
    assert_allclose(placed.xyz[0, :2], [3.0, 4.2], atol=1e-9)
    assert placed.distance[0] == pytest.approx(0.3, abs=1e-9)
    assert np.isnan(placed.xyz[1]).all()
    direct = solver.route([3.0, 4.2], [9.0, 9.0])
    moved = solver.route(placed.xyz[0], [9.0, 9.0])
    assert moved.distance == pytest.approx(direct.distance, rel=1e-9)
    assert_allclose(moved.points[0], direct.points[0], atol=1e-9)
    with pytest.raises(InObstacle) as error:
        solver.locate([[1.0, 1.0], [5.0, 5.0]], snap_radius=0.5)
    assert error.value.detail == {"field": "points", "index": 1, "cause": "obstacle"}
    assert_allclose(solver.locate([[3.3, 4.2]], snap_radius=0.5), placed.xyz[:1])
    xyz, status = solver.classify([[3.3, 4.2]])
    assert status == ["in_obstacle"] and np.isnan(xyz).all()  # no radius: nothing moves


def test_a_profile_names_its_band_and_snaps_out_of_it(solver: SurfaceSolver) -> None:
    hauler = SurfaceSolver(profile_surface(solver.terrain, clearance=0.5))
    placed = hauler.place([[2.8, 4.5], [4.5, 4.5]], snap_radius=2.5)
    assert placed.cause == ["profile", "obstacle"]
    assert placed.status == ["ok", "ok"] and placed.moved.all()
    rock = shapely.Polygon(ROCK)
    kept = shapely.distance(rock, shapely.points(placed.xyz[:, :2]))
    assert (kept >= 0.5 - 1e-6).all()  # out of the band, at least the clearance away
    assert_allclose(placed.distance, [0.3, 2.0], atol=2e-3)  # the band's round arcs
