"""The mesh adjacency against its definition, computed the direct way with numpy."""

from __future__ import annotations

import numpy as np
import pytest

from planner.terrain import terrain_from_heightmap, terrain_from_points
from planner.terrain.topology import build_topology


def _meshes() -> list[tuple[str, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(3)
    grid = terrain_from_heightmap(rng.normal(size=(23, 31)), 1.5)
    holes = grid.faces[rng.random(grid.n_faces) > 0.35]  # many rims, isolated faces
    pts = terrain_from_points(np.column_stack([rng.uniform(0, 50, (300, 2)),
                                               rng.normal(size=300)]))
    return [("grid", grid.vertices, grid.faces), ("holes", grid.vertices, holes),
            ("scattered", pts.vertices, pts.faces)]


@pytest.mark.parametrize("name,vertices,faces", _meshes(), ids=lambda v: v if
                         isinstance(v, str) else "")
def test_topology_matches_its_definition(name: str, vertices: np.ndarray,
                                         faces: np.ndarray) -> None:
    t = build_topology(vertices, faces)
    n = len(vertices)
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    lo, hi = half.min(axis=1), half.max(axis=1)
    codes, inverse = np.unique(lo * n + hi, return_inverse=True)
    np.testing.assert_array_equal(t.edges, np.stack([codes // n, codes % n], axis=1))
    np.testing.assert_array_equal(t.face_edges, inverse.reshape(-1, 3))
    for e in range(len(codes)):  # the faces on each side, in face order
        owners = np.flatnonzero((inverse.reshape(-1, 3) == e).any(axis=1))
        np.testing.assert_array_equal(t.edge_faces[e], [owners[0], owners[1] if
                                                        len(owners) > 1 else -1])
    p = vertices[faces]
    a, b = np.roll(p, -1, axis=1) - p, np.roll(p, 1, axis=1) - p
    cos = (a * b).sum(axis=2) / (np.linalg.norm(a, axis=2) * np.linalg.norm(b, axis=2))
    angles = np.arccos(np.clip(cos, -1.0, 1.0))
    np.testing.assert_allclose(t.corner_angles, angles, rtol=0, atol=1e-14)
    np.testing.assert_allclose(t.vertex_angle, np.bincount(faces.reshape(-1), angles.reshape(-1),
                                                           minlength=n), rtol=0, atol=1e-12)
    rim = np.zeros(n, dtype=bool)
    rim[t.edges[t.edge_faces[:, 1] < 0].reshape(-1)] = True
    np.testing.assert_array_equal(t.rim_vertex, rim)
    for v in range(n):
        around = t.vertex_faces[t.vertex_faces_ptr[v]:t.vertex_faces_ptr[v + 1]]
        np.testing.assert_array_equal(around, np.flatnonzero((faces == v).any(axis=1)))
    assert t.edges.dtype == t.face_edges.dtype == t.edge_faces.dtype == np.int64
