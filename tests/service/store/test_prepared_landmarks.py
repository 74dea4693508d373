"""Landmark arrays kept with a map's prepared arrays by the prepared store: checksummed
with the rest, refused when damaged (the caller then prepares afresh)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from planner.geodesic import SurfaceSolver
from planner.geodesic.landmarks import build_landmarks
from planner.terrain import terrain_from_heightmap
from schemas.maps import Bounds, MapMeta
from service.store.maps import MapStore
from service.store.prepared import PreparedStore


def test_landmarks_are_kept_with_the_prepared_arrays_and_checked_on_the_way_back(
        tmp_path: Path) -> None:
    """Stored by the service's prepared store (checksummed with the rest): loaded back,
    a solver bounds with them again; a flipped bit is caught and the file dropped (the
    caller then prepares afresh); arrays that do not fit are refused."""
    rng = np.random.default_rng(77)
    terrain = terrain_from_heightmap(rng.normal(0.0, 0.1, (12, 12)), 0.5, obstacles=[
        [[1.6, 1.4], [3.9, 1.7], [3.1, 3.6]]])
    solver = SurfaceSolver(terrain, threads=1)
    lm = build_landmarks(solver.topology, solver.vertex_graph, solver._piece, 3,
                         max_windows=10**8)
    assert lm is not None
    assert "landmarks_distances" not in solver.prepared_arrays()
    solver.landmarks = lm
    maps = MapStore(tmp_path / "data")
    maps.open()
    map_id = "m_0123456789ab"
    maps.put(MapMeta(map_id=map_id, name="t", vertices=terrain.n_vertices, faces=1,
                     passable_faces=1, obstacles=0, bounds=Bounds(min=[0, 0, 0], max=[1, 1, 1]),
                     created_at="2026-01-01T00:00:00Z"),
             {"vertices": terrain.vertices, "faces": terrain.faces})
    files = PreparedStore(maps)
    assert files.put(map_id, solver.prepared_arrays())
    arrays = files.load(map_id)
    assert arrays is not None
    loaded = SurfaceSolver(terrain, prepared=arrays, threads=1)
    assert loaded.landmarks is not None
    assert_allclose(loaded.landmarks.distances, lm.distances, rtol=0, atol=0)
    points = np.array([[0.3, 0.4], [5.2, 5.1], [5.1, 0.6], [0.7, 5.0]])
    assert_allclose(loaded.matrix(points), solver.matrix(points), rtol=0, atol=0)
    # one bit of the landmark distances, the last array written
    raw = bytearray(files.path(map_id).read_bytes())
    raw[-9] ^= 0x10
    files.path(map_id).write_bytes(bytes(raw))
    assert files.load(map_id) is None and not files.path(map_id).exists()
    with pytest.raises(ValueError, match="landmark"):
        bad = dict(solver.prepared_arrays())
        bad["landmarks_distances"] = bad["landmarks_distances"][:-1]
        SurfaceSolver(terrain, prepared=bad, threads=1)
