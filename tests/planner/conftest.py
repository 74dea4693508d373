"""Shared terrains of the planner tests: small seeded random terrains with an obstacle.

The fixtures are session-scoped (meshing and preparing a solver are the slow
parts); tests must not mutate them.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh, terrain_from_heightmap, terrain_from_points

# A 17x17 grid on [0, 8]^2 (spacing 0.5) and 250 scattered samples on the same square.
ROUGH_SIZE = 17
ROUGH_SPACING = 0.5
ROUGH_POINTS = 250
# A concave obstacle whose corners lie on no mesh edge of either terrain.
ROUGH_OBSTACLE = np.array([[3.13, 2.71], [5.37, 2.93], [5.21, 4.86], [4.27, 4.07],
                           [3.36, 5.18]])


def rough_heights(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Smooth hills plus noise: saddles, peaks and pits on a few-metre map."""
    smooth = 0.6 * np.sin(0.9 * x) * np.cos(0.7 * y) + 0.3 * np.cos(1.3 * x + 0.4 * y)
    return smooth + rng.normal(0.0, 0.08, np.shape(x))


@pytest.fixture(scope="session")
def rough_grid() -> TerrainMesh:
    """Seeded 17x17 heightmap terrain with :data:`ROUGH_OBSTACLE`."""
    rng = np.random.default_rng(1717)
    ax = ROUGH_SPACING * np.arange(ROUGH_SIZE)
    z = rough_heights(ax[None, :], ax[:, None], rng)
    return terrain_from_heightmap(z, ROUGH_SPACING, obstacles=[ROUGH_OBSTACLE])


@pytest.fixture(scope="session")
def rough_scatter() -> TerrainMesh:
    """Seeded 250-point scattered terrain (Delaunay in xy) with :data:`ROUGH_OBSTACLE`."""
    rng = np.random.default_rng(250)
    corners = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 8.0], [0.0, 8.0]])
    xy = np.concatenate([corners, rng.uniform(0.0, 8.0, (ROUGH_POINTS - 4, 2))])
    z = rough_heights(xy[:, 0], xy[:, 1], rng)
    return terrain_from_points(np.column_stack([xy, z]), obstacles=[ROUGH_OBSTACLE])


@pytest.fixture(scope="session", params=["grid", "scatter"])
def rough(request: pytest.FixtureRequest, rough_grid: TerrainMesh,
          rough_scatter: TerrainMesh) -> tuple[TerrainMesh, SurfaceSolver]:
    """Each rough terrain with a prepared solver."""
    terrain = rough_grid if request.param == "grid" else rough_scatter
    return terrain, SurfaceSolver(terrain)
