"""Why each face is closed: obstacle, slope, profile, nodata."""

from __future__ import annotations

import numpy as np
import shapely

from planner.terrain import (
    TerrainMesh,
    face_slopes_deg,
    profile_surface,
    terrain_from_heightmap,
    terrain_from_mesh,
)
from planner.terrain.causes import CAUSE_NAMES, NODATA, OBSTACLE, OPEN, PROFILE, SLOPE

# a 10 x 10 grid: flat to the west, a 30-degree ramp to the east, one rock in the flat
X = np.arange(10.0)
HEIGHTS = np.where(X[None, :] < 5, 0.0, (X[None, :] - 5) * np.tan(np.radians(30))) + \
    0.0 * X[:, None]
ROCK = np.array([[1.2, 1.3], [3.7, 1.1], [3.4, 3.6], [1.4, 3.8]])


def centres(t: TerrainMesh) -> np.ndarray:
    return t.vertices[t.faces][:, :, :2].mean(axis=1)


def test_each_closed_face_names_its_cause() -> None:
    valid = np.ones((10, 10), dtype=bool)
    valid[8:, :2] = False  # two rows of missing data in the north-west
    t = terrain_from_heightmap(HEIGHTS, 1.0, obstacles=[ROCK], max_slope_deg=20.0,
                               valid=valid)
    assert t.cause.shape == (t.n_faces,) and t.cause.dtype == np.int8
    assert ((t.cause == OPEN) == t.passable).all()
    c = centres(t)
    in_rock = shapely.contains_xy(shapely.Polygon(ROCK), c[:, 0], c[:, 1])
    steep = face_slopes_deg(t.vertices, t.faces) > 20.0
    corner = t.vertices[t.faces]  # a face touching a node without data has none
    no_data = ((corner[:, :, 0] < 1.5) & (corner[:, :, 1] > 7.5)).any(axis=1)
    assert (t.cause[in_rock] == OBSTACLE).all() and in_rock.any()
    assert (t.cause[steep & ~in_rock] == SLOPE).all() and steep.any()
    assert (t.cause[no_data & ~steep & ~in_rock] == NODATA).all() and no_data.any()
    assert ((t.cause != OPEN) == (in_rock | steep | no_data)).all()
    assert [CAUSE_NAMES[k] for k in (OBSTACLE, SLOPE, PROFILE, NODATA)] == \
        ["obstacle", "slope", "profile", "nodata"]


def test_a_profile_names_what_only_it_closes() -> None:
    t = terrain_from_heightmap(HEIGHTS + 0.02 * X[:, None], 1.0, obstacles=[ROCK],
                               max_slope_deg=40.0)
    assert not (t.cause == SLOPE).any()  # the map's limit closes nothing
    hauler = profile_surface(t, max_slope_deg=20.0, clearance=0.5)
    c = centres(hauler)
    in_rock = shapely.contains_xy(shapely.Polygon(ROCK), c[:, 0], c[:, 1])
    assert (hauler.cause[in_rock] == OBSTACLE).all()
    closed_by_profile = ~hauler.passable & ~in_rock
    assert closed_by_profile.any()
    assert (hauler.cause[closed_by_profile] == PROFILE).all()
    assert ((hauler.cause == OPEN) == hauler.passable).all()


def test_the_causes_survive_storage_and_are_derived_for_old_maps() -> None:
    valid = np.ones((10, 10), dtype=bool)
    valid[0, 0] = False
    t = terrain_from_heightmap(HEIGHTS, 1.0, obstacles=[ROCK], max_slope_deg=20.0,
                               valid=valid)
    arrays = t.to_arrays()
    assert (TerrainMesh.from_arrays(arrays).cause == t.cause).all()
    older = {k: v for k, v in arrays.items() if k != "cause"}
    assert (TerrainMesh.from_arrays(older).cause == t.cause).all()


def test_an_explicit_mesh_has_only_obstacle_and_slope_causes() -> None:
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 3.0]])
    t = terrain_from_mesh(verts, [[0, 1, 2], [1, 3, 2]], max_slope_deg=45.0)
    assert t.cause.tolist() == [OPEN, SLOPE]
