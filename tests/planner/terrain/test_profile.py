"""Robot profile surfaces (planner.terrain.profile): slope limits and obstacle clearance."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose, assert_array_equal

from planner.errors import InObstacle, InvalidInput, OutsideMap, Unreachable
from planner.geodesic import SurfaceSolver
from planner.terrain import (
    FaceLocator,
    Profile,
    TerrainMesh,
    check_mesh,
    face_slopes_deg,
    profile_surface,
    terrain_from_heightmap,
)

# ----------------------------------------------------------------- constants

# A 21x21 grid on [0, 10]^2 (spacing 0.5): a ridge along x = 5, up to 67 degrees steep,
# that fades out north of y = 7, so the way round it is the gap in the north.
RIDGE_AX = 0.5 * np.arange(21)
RIDGE_Z = 2.0 * np.exp(-(RIDGE_AX[None, :] - 5.0) ** 2 / 0.5) / \
    (1.0 + np.exp(4.0 * (RIDGE_AX[:, None] - 7.0)))
RIDGE_PAIR = ([1.0, 2.0], [9.0, 2.0])  # over the ridge on the map; round it when limited

# A flat 11x11 unit grid with a rock [4, 6] x [3, 7] between the two ends of a route.
FLAT = np.zeros((11, 11))
ROCK = [[4.0, 3.0], [6.0, 3.0], [6.0, 7.0], [4.0, 7.0]]
ROCK_PAIR = ([2.0, 5.0], [8.0, 5.0])

# Tolerances of the checks: a path point may be this far inside the clearance (the
# cut merges points closer than 1e-9 of the map's extent).
CLEARANCE_TOL = 1e-7


# ------------------------------------------------------------------- helpers

def blocked_shape(terrain: TerrainMesh) -> shapely.Geometry:
    """The map's obstacles as one shapely geometry."""
    return shapely.union_all([shapely.Polygon(r) for r in terrain.obstacles])


def path_samples(points: np.ndarray, per_segment: int = 5) -> np.ndarray:
    """``(S, 2)`` xy of evenly spaced points on every segment of a path (ends included)."""
    xy = np.asarray(points)[:, :2]
    t = np.linspace(0.0, 1.0, per_segment)[None, :, None]
    return (xy[:-1, None, :] + t * (xy[1:] - xy[:-1])[:, None, :]).reshape(-1, 2)


def assert_profile_path(terrain: TerrainMesh, points: np.ndarray,
                        max_slope_deg: float | None, clearance: float) -> None:
    """Every point of the path lies on a face of the *map* that the profile allows
    (passable for the map, no steeper than the limit) and keeps ``clearance`` from
    every obstacle of the map."""
    allowed = terrain.passable.copy()
    if max_slope_deg is not None:
        allowed &= face_slopes_deg(terrain.vertices, terrain.faces) <= max_slope_deg + 1e-9
    located = FaceLocator(terrain.vertices, terrain.faces, allowed).locate(path_samples(points))
    assert (located.face >= 0).all() and located.passable.all(), "path on a closed face"
    if clearance > 0 and terrain.obstacles:
        line = shapely.LineString(np.asarray(points)[:, :2])
        assert shapely.distance(line, blocked_shape(terrain)) >= clearance - CLEARANCE_TOL


def path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def areas_xy(terrain: TerrainMesh) -> np.ndarray:
    p = terrain.vertices[terrain.faces][:, :, :2]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def face_polygons(terrain: TerrainMesh, which: np.ndarray) -> np.ndarray:
    tri = terrain.vertices[terrain.faces[which]][:, :, :2]
    return shapely.polygons(np.concatenate([tri, tri[:, :1]], axis=1))


@pytest.fixture(scope="module")
def ridge() -> TerrainMesh:
    return terrain_from_heightmap(RIDGE_Z, 0.5)


@pytest.fixture(scope="module")
def rock() -> TerrainMesh:
    return terrain_from_heightmap(FLAT, 1.0, obstacles=[ROCK])


# --------------------------------------------------------------------- slope

def test_slope_closes_exactly_the_steep_faces(ridge: TerrainMesh) -> None:
    surface = profile_surface(ridge, max_slope_deg=20.0)
    assert surface.faces is ridge.faces  # nothing is cut for a slope limit
    steep = face_slopes_deg(ridge.vertices, ridge.faces) > 20.0
    assert steep.any() and not steep.all()
    assert_array_equal(surface.passable, ridge.passable & ~steep)
    assert surface.max_slope_deg == 20.0


def test_slope_limit_is_the_lower_of_map_and_profile() -> None:
    t = terrain_from_heightmap(RIDGE_Z, 0.5, max_slope_deg=30.0)
    assert profile_surface(t, max_slope_deg=45.0) is t  # the map is already stricter
    stricter = profile_surface(t, max_slope_deg=10.0)
    assert stricter.max_slope_deg == 10.0
    assert (stricter.passable <= t.passable).all() and stricter.n_passable < t.n_passable


def test_slope_route_detours_round_the_steep_faces(ridge: TerrainMesh) -> None:
    a, b = RIDGE_PAIR
    on_map = SurfaceSolver(ridge).route(a, b)
    with pytest.raises(AssertionError, match="closed face"):  # the map's path climbs it
        assert_profile_path(ridge, on_map.points, 20.0, 0.0)
    path = SurfaceSolver(profile_surface(ridge, max_slope_deg=20.0)).route(a, b)
    assert_profile_path(ridge, path.points, 20.0, 0.0)
    assert_allclose(path_length(path.points), path.distance, rtol=1e-9)
    assert path.distance > on_map.distance + 1.0
    assert path.points[:, 1].max() > 6.0  # through the gap in the north


def test_start_on_a_steep_face_is_in_obstacle(ridge: TerrainMesh) -> None:
    solver = SurfaceSolver(profile_surface(ridge, max_slope_deg=20.0))
    flank = [4.6, 2.0]  # on the ridge's flank: passable for the map, not for the profile
    SurfaceSolver(ridge).locate([flank])
    with pytest.raises(InObstacle):
        solver.locate([flank])
    with pytest.raises(OutsideMap):
        solver.locate([[11.0, 2.0]])


# ----------------------------------------------------------------- clearance

def test_clearance_route_keeps_its_distance(rock: TerrainMesh) -> None:
    a, b = ROCK_PAIR
    on_map = SurfaceSolver(rock).route(a, b)
    with pytest.raises(AssertionError):  # the map's path runs along the rock
        assert_profile_path(rock, on_map.points, None, 1.0)
    surface = profile_surface(rock, clearance=1.0)
    check_mesh(surface.vertices, surface.faces)
    path = SurfaceSolver(surface).route(a, b)
    assert_profile_path(rock, path.points, None, 1.0)
    assert path.distance > on_map.distance
    # the exact way round the rock grown by a true disc: tangent, quarter-ish arc, the top
    # side, and back; the polygonised arcs may only make it a little longer
    centre_dist = np.hypot(2.0, 2.0)  # from (2, 5) to the corner (4, 7)
    tangent = np.sqrt(centre_dist ** 2 - 1.0)
    arc = np.radians(135.0) - np.arccos(1.0 / centre_dist)
    exact = 2.0 * (tangent + arc) + 2.0
    assert exact - 1e-9 <= path.distance <= exact * 1.001


@pytest.mark.parametrize("clearance", [1e-12, 1e-8, 1e-5, 1e-3])
def test_tiny_clearances(rock: TerrainMesh, clearance: float) -> None:
    # below the cut's tolerance (1e-9 of the map's extent) the rim stays where it was;
    # above it, the path keeps the clearance to within that tolerance
    a, b = ROCK_PAIR
    on_map = SurfaceSolver(rock).route(a, b)
    solver = SurfaceSolver(profile_surface(rock, clearance=clearance))
    path = solver.route(a, b)
    assert_profile_path(rock, path.points, None, clearance)
    assert on_map.distance - 1e-12 <= path.distance <= on_map.distance + 10 * clearance
    assert_allclose(solver.matrix([a, b])[0, 1], path.distance, rtol=1e-9)


@pytest.mark.parametrize("clearance", [0.25, 1.0, 2.5])
def test_clearance_closes_the_band_and_only_it(rock: TerrainMesh, clearance: float) -> None:
    surface = profile_surface(rock, clearance=clearance)
    check_mesh(surface.vertices, surface.faces)
    # the cut keeps the surface: same area, pieces inside the map's faces
    assert_allclose(areas_xy(surface).sum(), areas_xy(rock).sum(), rtol=1e-12)
    blocked = blocked_shape(rock)
    open_faces = face_polygons(surface, surface.passable)
    # nothing passable within the clearance ...
    assert shapely.distance(open_faces, blocked).min() >= clearance - CLEARANCE_TOL
    # ... and nothing closed beyond it, but for the chords of the buffer's arcs
    closed_area = areas_xy(surface)[~surface.passable].sum()
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    exact = shapely.intersection(blocked.buffer(clearance, quad_segs=256), box).area
    assert exact - 1e-9 <= closed_area <= exact * 1.005


def test_clearance_grows_obstacles_together_and_leaves_holes() -> None:
    # four walls round a yard with gaps of 0.5 at the corners: grown by 0.6 they close
    # the gaps, and the grown walls are one ring whose hole (the yard) stays open
    walls = [[[2.5, 2], [7.5, 2], [7.5, 3], [2.5, 3]], [[2.5, 7], [7.5, 7], [7.5, 8], [2.5, 8]],
             [[2, 3.5], [3, 3.5], [3, 6.5], [2, 6.5]], [[7, 3.5], [8, 3.5], [8, 6.5], [7, 6.5]]]
    t = terrain_from_heightmap(FLAT, 1.0, obstacles=walls)
    SurfaceSolver(t).route([5.0, 5.0], [0.3, 0.3])  # out through a gap on the map
    solver = SurfaceSolver(profile_surface(t, clearance=0.6))
    solver.locate([[5.0, 5.0], [3.7, 3.7], [0.3, 0.3]])
    with pytest.raises(InObstacle):
        solver.locate([[5.0, 3.3]])  # 0.3 from the south wall
    with pytest.raises(Unreachable):
        solver.route([5.0, 5.0], [0.3, 0.3])


def test_clearance_ends_at_the_rim() -> None:
    # an obstacle by the rim: the rim itself is no obstacle, the strip past the rock is
    t = terrain_from_heightmap(FLAT, 1.0, obstacles=[[[3, 0.5], [7, 0.5], [7, 4], [3, 4]]])
    surface = profile_surface(t, clearance=0.3)
    solver = SurfaceSolver(surface)
    path = solver.route([0.0, 0.0], [0.0, 10.0])  # along the rim, far from the rock
    assert_allclose(path.distance, 10.0, rtol=1e-12)
    with pytest.raises(InObstacle):
        solver.locate([[5.0, 0.3]])  # between the rock and the rim, within 0.3 of the rock


# ---------------------------------------------------------------------- both

@pytest.mark.parametrize(("max_slope_deg", "clearance"), [(25.0, 0.0), (None, 0.4),
                                                          (25.0, 0.4)])
def test_profile_paths_on_rough_terrains(rough: tuple[TerrainMesh, SurfaceSolver],
                                         max_slope_deg: float | None,
                                         clearance: float) -> None:
    terrain, _ = rough
    surface = profile_surface(terrain, max_slope_deg=max_slope_deg, clearance=clearance)
    open_area = areas_xy(surface)[surface.passable].sum()
    assert open_area < areas_xy(terrain)[terrain.passable].sum() - 0.5
    solver = SurfaceSolver(surface)
    rng = np.random.default_rng(7)
    xy, status = solver.classify(rng.uniform(0.2, 7.8, (40, 2)))
    pts = xy[np.asarray(status) == "ok"][:10, :2]
    dist = solver.matrix(pts)
    pairs = [(i, j) for i in range(len(pts)) for j in range(i + 1, len(pts))
             if np.isfinite(dist[i, j])]
    assert len(pairs) >= 4
    for i, j in pairs:
        path = solver.route(pts[i], pts[j])
        assert_profile_path(terrain, path.points, max_slope_deg, clearance)
        assert_allclose(path.distance, dist[i, j], rtol=1e-6)


def test_both_limits_together(ridge: TerrainMesh) -> None:
    # a post in the gap north of the ridge: the robot must pass it with 0.5 to spare
    post = [[4.6, 8.6], [5.4, 8.6], [5.4, 9.4], [4.6, 9.4]]
    t = terrain_from_heightmap(RIDGE_Z, 0.5, obstacles=[post])
    a, b = RIDGE_PAIR
    slope_only = SurfaceSolver(profile_surface(t, max_slope_deg=20.0)).route(a, b)
    both = SurfaceSolver(profile_surface(t, max_slope_deg=20.0, clearance=0.5)).route(a, b)
    assert_profile_path(t, both.points, 20.0, 0.5)
    assert both.distance >= slope_only.distance - 1e-9


# ------------------------------------------------------------------ no-op and errors

def test_unrestricted_profiles_return_the_map(rock: TerrainMesh, ridge: TerrainMesh) -> None:
    assert profile_surface(rock) is rock
    assert profile_surface(rock, max_slope_deg=90.0, clearance=0.0) is rock
    assert profile_surface(ridge, clearance=3.0) is ridge  # no obstacles to keep clear of
    steepest = float(face_slopes_deg(ridge.vertices, ridge.faces).max())
    assert profile_surface(ridge, max_slope_deg=steepest + 1e-6) is ridge
    assert profile_surface(rock, max_slope_deg=1.0) is rock  # flat: nothing steeper


def test_clearance_over_the_whole_map_closes_everything(rock: TerrainMesh) -> None:
    surface = profile_surface(rock, clearance=20.0)
    assert surface.n_passable == 0
    with pytest.raises(InObstacle):
        SurfaceSolver(surface).locate([[0.0, 0.0]])


def test_profile_keeps_the_maps_own_closed_faces() -> None:
    t = terrain_from_heightmap(RIDGE_Z, 0.5, obstacles=[ROCK], max_slope_deg=40.0)
    surface = profile_surface(t, clearance=0.5)
    centroids = surface.vertices[surface.faces].mean(axis=1)[:, :2]
    on_map = FaceLocator(t.vertices, t.faces, t.passable).locate(centroids)
    assert (surface.passable <= on_map.passable).all()
    assert surface.obstacles is t.obstacles and surface.max_slope_deg == 40.0


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"max_slope_deg": 0.0}, "max_slope_deg"),
    ({"max_slope_deg": -5.0}, "max_slope_deg"),
    ({"max_slope_deg": 90.5}, "max_slope_deg"),
    ({"max_slope_deg": float("nan")}, "max_slope_deg"),
    ({"max_slope_deg": float("inf")}, "max_slope_deg"),
    ({"max_slope_deg": "steep"}, "max_slope_deg"),
    ({"clearance": -0.1}, "clearance"),
    ({"clearance": float("nan")}, "clearance"),
    ({"clearance": float("inf")}, "clearance"),
    ({"clearance": None}, "clearance"),
    ({"clearance": True}, "clearance"),
])
def test_degenerate_profile_values(rock: TerrainMesh, kwargs: dict[str, object],
                                   field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        profile_surface(rock, **kwargs)  # type: ignore[arg-type]
    assert info.value.detail == {"field": field}
    with pytest.raises(InvalidInput):
        Profile(**kwargs)  # type: ignore[arg-type]


def test_profile_is_a_normalised_hashable_key() -> None:
    assert Profile(12, 1) == Profile(12.0, 1.0)
    assert hash(Profile(12, 1)) == hash(Profile(12.0, 1.0))
    assert len({Profile(), Profile(None, 0), Profile(30.0, 0.0)}) == 2
    assert Profile().unrestricted and Profile(90, 0).unrestricted
    assert not Profile(89.9).unrestricted and not Profile(clearance=1e-3).unrestricted
