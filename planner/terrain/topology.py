"""Adjacency of a triangle mesh: edges, edge-face incidence, corner angles.

All arrays follow the conventions of :mod:`planner.terrain.mesh`.  Face edge ``k`` of
face ``f`` joins ``faces[f, k]`` and ``faces[f, (k + 1) % 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["MeshTopology", "build_topology", "sort_csr_rows"]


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
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    n = len(vertices)
    edges, face_edges, edge_faces = _edges(faces, n)
    corner_angles, vertex_angle = _angles(vertices, faces)
    rim_vertex = np.zeros(n, dtype=bool)
    rim_vertex[edges[edge_faces[:, 1] < 0].reshape(-1)] = True
    vertex_faces_ptr, vertex_faces = _vertex_faces(faces, n)
    return MeshTopology(vertices=vertices, faces=faces, edges=edges,
                        face_edges=face_edges, edge_faces=edge_faces,
                        corner_angles=corner_angles, vertex_angle=vertex_angle,
                        rim_vertex=rim_vertex, vertex_faces_ptr=vertex_faces_ptr,
                        vertex_faces=vertex_faces)


# One pass over the faces each (numba, O(M)): the sorts that np.unique and np.argsort
# did here cost 4 s of a 1M-vertex map's preparation.  The results are the same arrays
# those gave: edges in lexicographic order, each edge's faces in face order.


@njit(cache=True, nogil=True)
def sort_csr_rows(ptr: NDArray[np.int64], keys: NDArray[Any], payload: NDArray[Any]) -> None:
    """Sort each row ``ptr[r]:ptr[r + 1]`` of ``keys`` ascending, in place and stably,
    moving ``payload`` along: an insertion sort, for the short rows of a mesh's
    adjacency (a vertex's degree)."""
    for r in range(ptr.shape[0] - 1):
        for i in range(ptr[r] + 1, ptr[r + 1]):
            key, item = keys[i], payload[i]
            j = i - 1
            while j >= ptr[r] and keys[j] > key:
                keys[j + 1] = keys[j]
                payload[j + 1] = payload[j]
                j -= 1
            keys[j + 1] = key
            payload[j + 1] = item


@njit(cache=True, nogil=True)
def _edges(faces: NDArray[np.int64], n: int
           ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Unique edges sorted by (low, high) vertex, the edge of each face edge, and the
    (first, last) face of each edge (-1 when it has one)."""
    m = faces.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            ptr[min(faces[f, k], faces[f, (k + 1) % 3]) + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    high = np.empty(3 * m, dtype=np.int64)
    half = np.empty(3 * m, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            lo = min(a, b)
            high[fill[lo]] = max(a, b)
            half[fill[lo]] = 3 * f + k
            fill[lo] += 1
    # stable: each edge's half edges stay in face order
    sort_csr_rows(ptr, high, half)
    n_edges = 0
    for v in range(n):
        for i in range(ptr[v], ptr[v + 1]):
            if i == ptr[v] or high[i] != high[i - 1]:
                n_edges += 1
    edges = np.empty((n_edges, 2), dtype=np.int64)
    edge_faces = np.full((n_edges, 2), -1, dtype=np.int64)
    face_edges = np.empty((m, 3), dtype=np.int64)
    e = -1
    for v in range(n):
        for i in range(ptr[v], ptr[v + 1]):
            if i == ptr[v] or high[i] != high[i - 1]:
                e += 1
                edges[e, 0] = v
                edges[e, 1] = high[i]
                edge_faces[e, 0] = half[i] // 3
            else:
                edge_faces[e, 1] = half[i] // 3
            face_edges[half[i] // 3, half[i] % 3] = e
    return edges, face_edges, edge_faces


@njit(cache=True, nogil=True)
def _angles(vertices: NDArray[np.float64], faces: NDArray[np.int64]
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Interior angle at each face corner, and their sum around each vertex."""
    m = faces.shape[0]
    corner = np.empty((m, 3), dtype=np.float64)
    total = np.zeros(vertices.shape[0], dtype=np.float64)
    for f in range(m):
        for k in range(3):
            p = faces[f, k]
            q = faces[f, (k + 1) % 3]
            r = faces[f, (k + 2) % 3]
            dot = 0.0
            aa = 0.0
            bb = 0.0
            for d in range(3):
                a = vertices[q, d] - vertices[p, d]
                b = vertices[r, d] - vertices[p, d]
                dot += a * b
                aa += a * a
                bb += b * b
            c = dot / (np.sqrt(aa) * np.sqrt(bb))
            corner[f, k] = np.arccos(min(max(c, -1.0), 1.0))
    for f in range(m):
        for k in range(3):
            total[faces[f, k]] += corner[f, k]
    return corner, total


@njit(cache=True, nogil=True)
def _vertex_faces(faces: NDArray[np.int64], n: int
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR of the faces around each vertex, in face order."""
    m = faces.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            ptr[faces[f, k] + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    out = np.empty(3 * m, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            v = faces[f, k]
            out[fill[v]] = f
            fill[v] += 1
    return ptr, out
