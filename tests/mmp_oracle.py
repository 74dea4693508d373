"""Exact MMP distances (pygeodesic, a [test] dependency) between surface points.

pygeodesic measures between mesh vertices only, so each point is made a vertex by
splitting the face it lies in into three (the pieces keep the face's plane, so no
distance on the surface changes).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from pygeodesic import geodesic

from planner.terrain import TerrainMesh


def mmp_matrix(terrain: TerrainMesh, xyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(P, P)`` exact distances between the surface points ``xyz`` ``(P, 3)``: row ``i``
    is one MMP run from point ``i``.  Each point must lie strictly inside a face of its
    own (asserted)."""
    verts, faces = terrain.vertices, terrain.faces
    a, b, c = (verts[faces[:, k], :2] for k in range(3))
    ids, split = [], np.zeros(len(faces), dtype=bool)
    new_faces = []
    for k, p in enumerate(xyz):
        d1 = (b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[0] - a[:, 0])
        d2 = (c[:, 0] - b[:, 0]) * (p[1] - b[:, 1]) - (c[:, 1] - b[:, 1]) * (p[0] - b[:, 0])
        d3 = (a[:, 0] - c[:, 0]) * (p[1] - c[:, 1]) - (a[:, 1] - c[:, 1]) * (p[0] - c[:, 0])
        inside = np.flatnonzero(((d1 > 0) & (d2 > 0) & (d3 > 0)) | ((d1 < 0) & (d2 < 0) & (d3 < 0)))
        assert len(inside) == 1 and not split[inside[0]]  # strictly inside a face of its own
        f = int(inside[0])
        split[f] = True
        v = len(verts) + k
        i, j, m = faces[f]
        new_faces += [[i, j, v], [j, m, v], [m, i, v]]
        ids.append(v)
    mesh_v = np.vstack([verts, xyz])
    mesh_f = np.vstack([faces[~split], np.array(new_faces)])
    oracle = geodesic.PyGeodesicAlgorithmExact(mesh_v, mesh_f)
    return np.array([oracle.geodesicDistances(np.array([s]), np.array(ids))[0] for s in ids])
