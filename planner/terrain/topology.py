"""Adjacency of a triangle mesh: edges, edge-face incidence, corner angles.

All arrays follow the conventions of :mod:`planner.terrain.mesh`.  Face edge ``k`` of
face ``f`` joins ``faces[f, k]`` and ``faces[f, (k + 1) % 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MeshTopology", "build_topology"]


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Adjacency of a triangle mesh.

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    edges : (E, 2) int64, each row sorted ascending
    face_edges : (M, 3) int64, edge index of face edge k
    edge_faces : (E, 2) int64, the faces on each side, -1 on the rim
    corner_angles : (M, 3) float64, interior angle at ``faces[f, k]``
    vertex_angle : (N,) float64, total angle around each vertex
    rim_vertex : (N,) bool, vertex on the rim (map edge, obstacle or slope border)
    vertex_faces_ptr, vertex_faces : CSR of the faces around each vertex
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    edges: NDArray[np.int64]
    face_edges: NDArray[np.int64]
    edge_faces: NDArray[np.int64]
    corner_angles: NDArray[np.float64]
    vertex_angle: NDArray[np.float64]
    rim_vertex: NDArray[np.bool_]
    vertex_faces_ptr: NDArray[np.int64]
    vertex_faces: NDArray[np.int64]

    @property
    def nbytes(self) -> int:
        return int(sum(getattr(self, name).nbytes for name in (
            "edges", "face_edges", "edge_faces", "corner_angles", "vertex_angle",
            "rim_vertex", "vertex_faces_ptr", "vertex_faces")))


def build_topology(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> MeshTopology:
    """Compute the adjacency of a (validated, manifold) triangle mesh.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    >>> t = build_topology(v, np.array([[0, 1, 2], [1, 3, 2]]))
    >>> t.edges.shape, int((t.edge_faces[:, 1] >= 0).sum())
    ((5, 2), 1)
    """
    m = len(faces)
    n = len(vertices)
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)  # (3M, 2)
    lo, hi = half.min(axis=1), half.max(axis=1)
    # one integer per edge (lexicographic in (lo, hi)): a 1-D unique, far cheaper than
    # np.unique over rows
    codes, inverse = np.unique(lo * np.int64(n) + hi, return_inverse=True)
    edges = np.stack([codes // n, codes % n], axis=1)
    inverse = inverse.reshape(-1)
    face_edges = inverse.reshape(m, 3).astype(np.int64)
    owner = np.repeat(np.arange(m, dtype=np.int64), 3)
    order = np.argsort(inverse, kind="stable")
    sorted_edges = inverse[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_edges[1:] != sorted_edges[:-1]
    edge_faces = np.full((len(edges), 2), -1, dtype=np.int64)
    edge_faces[sorted_edges[first], 0] = owner[order[first]]
    second = ~first
    edge_faces[sorted_edges[second], 1] = owner[order[second]]

    p = vertices[faces]  # (M, 3, 3)
    a = np.roll(p, -1, axis=1) - p  # to next corner
    b = np.roll(p, 1, axis=1) - p  # to previous corner
    cos = np.einsum("mkd,mkd->mk", a, b) / (np.linalg.norm(a, axis=2) *
                                            np.linalg.norm(b, axis=2))
    corner_angles = np.arccos(np.clip(cos, -1.0, 1.0))
    vertex_angle = np.bincount(faces.reshape(-1), weights=corner_angles.reshape(-1),
                               minlength=n).astype(np.float64)
    rim = edges[edge_faces[:, 1] < 0]
    rim_vertex = np.zeros(n, dtype=bool)
    rim_vertex[rim.reshape(-1)] = True
    flat = faces.reshape(-1)
    vorder = np.argsort(flat, kind="stable")
    vertex_faces = (vorder // 3).astype(np.int64)
    vertex_faces_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=vertex_faces_ptr[1:])
    return MeshTopology(vertices=vertices, faces=faces, edges=edges.astype(np.int64),
                        face_edges=face_edges, edge_faces=edge_faces,
                        corner_angles=corner_angles, vertex_angle=vertex_angle,
                        rim_vertex=rim_vertex, vertex_faces_ptr=vertex_faces_ptr,
                        vertex_faces=vertex_faces)
