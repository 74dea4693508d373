"""The solver cache of a real app: one prepared solver per (map, robot profile)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner.terrain import Profile, TerrainMesh, face_slopes_deg
from service.compute.solvers import SolverCache
from service.core.errors import MapNotFound

HAULER = Profile(max_slope_deg=8.0, clearance=1.5)


def misses(client: TestClient) -> float:
    value = client.app.state.services.metrics.registry.get_sample_value(  # type: ignore[attr-defined]
        "surfplan_solver_cache_misses_total")
    return float(value)


def cache(client: TestClient) -> SolverCache:
    solvers: SolverCache = client.app.state.services.solvers  # type: ignore[attr-defined]
    return solvers


def test_unrestricted_profiles_share_the_maps_solver(client: TestClient, map_id: str) -> None:
    solvers = cache(client)
    own = solvers.get(map_id)
    assert solvers.get(map_id, None) is own
    assert solvers.get(map_id, Profile()) is own
    assert solvers.get(map_id, Profile(max_slope_deg=90.0)) is own
    assert len(solvers) == 1 and misses(client) == 1.0


def test_a_profile_that_closes_nothing_here_shares_the_maps_solver(client: TestClient,
                                                                   map_id: str) -> None:
    solvers = cache(client)
    own = solvers.get(map_id)
    steepest = float(face_slopes_deg(own.terrain.vertices, own.terrain.faces).max())
    gentle = Profile(max_slope_deg=min(90.0, steepest + 1.0))
    assert solvers.get(map_id, gentle) is own
    assert solvers.nbytes == own.nbytes  # counted once


def test_a_profile_is_prepared_once_and_cached(client: TestClient, map_id: str) -> None:
    solvers = cache(client)
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda _: solvers.get(map_id, HAULER), range(8)))
    assert all(s is got[0] for s in got)
    assert misses(client) == 2.0  # the map, then its profile
    hauler = got[0]
    own = solvers.get(map_id)
    assert hauler is not own and len(solvers) == 2
    assert solvers.get(map_id, Profile(8, 1.5)) is hauler  # equal values, the same key
    assert misses(client) == 2.0
    assert hauler.terrain.n_passable > 0
    assert solvers.nbytes == own.nbytes + hauler.nbytes
    # the profile's surface is the map's, restricted
    open_xy = hauler.terrain.vertices[hauler.terrain.faces].mean(axis=1)[:, :2]
    _, status = own.classify(open_xy[hauler.terrain.passable])
    assert set(status) == {"ok"}


def test_profiles_share_the_lru(make_app, body) -> None:
    with TestClient(make_app(solver_cache_size=2)) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
        solvers = cache(c)
        first = solvers.get(mid, HAULER)
        solvers.get(mid, Profile(clearance=0.5))
        assert len(solvers) == 2  # the map itself was the least recently used
        assert solvers.get(mid, HAULER) is not first  # dropped and prepared again
        assert len(solvers) == 2


def test_deleting_a_map_evicts_its_profiles(client: TestClient, map_id: str, body) -> None:
    other = client.post("/v1/maps", json=body("other", obstacles=False)).json()["map_id"]
    solvers = cache(client)
    for mid in (map_id, other):
        solvers.get(mid)
        solvers.get(mid, HAULER)
        solvers.get(mid, Profile(max_slope_deg=5.0))
    assert len(solvers) == 6
    assert client.delete(f"/v1/maps/{map_id}").status_code == 204
    assert len(solvers) == 3
    with pytest.raises(MapNotFound):
        solvers.get(map_id, HAULER)
    assert solvers.get(other, HAULER).terrain.n_faces > 0


def test_profile_solver_answers_on_its_surface(client: TestClient, map_id: str) -> None:
    solvers = cache(client)
    own, hauler = solvers.get(map_id), solvers.get(map_id, Profile(clearance=1.5))
    a, b = [6.0, 9.5], [13.0, 9.5]  # either side of the rock, 2 from it
    assert hauler.route(a, b).distance > own.route(a, b).distance
    dist = hauler.matrix(np.array([a, b]))
    assert dist[0, 1] == pytest.approx(hauler.route(a, b).distance, rel=1e-6)


def test_an_upload_prepares_its_solver_from_the_mesh_while_it_is_written(client: TestClient,
                                                                          body) -> None:
    solvers = cache(client)
    mid = client.post("/v1/maps", json=body("early", obstacles=False)).json()["map_id"]
    solver = solvers.get(mid)  # waits for the early preparation, never builds a second
    assert misses(client) == 1.0
    # the same solver a reload from the store prepares
    _, arrays = solvers.store.load_arrays(mid)
    reloaded = TerrainMesh.from_arrays(arrays)
    np.testing.assert_array_equal(solver.terrain.vertices, reloaded.vertices)
    np.testing.assert_array_equal(solver.terrain.faces, reloaded.faces)
    # its prepared arrays are kept beside the map, as a miss's are
    solvers.close()
    assert solvers.prepared_files.load(mid) is not None


def test_an_early_preparation_is_dropped_when_the_write_fails(client: TestClient) -> None:
    from planner.terrain import terrain_from_heightmap

    solvers = cache(client)
    terrain = terrain_from_heightmap(np.zeros((4, 4)), 1.0)
    early = solvers.prepare_early("m_000000000000", terrain)
    early.abandon()
    with pytest.raises(MapNotFound):
        solvers.get("m_000000000000")
    assert len(solvers) == 0
