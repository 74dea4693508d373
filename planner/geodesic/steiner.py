"""Graphs searched by Dijkstra: the Steiner graph (seed) and the mesh-edge graph.

The Steiner graph has the mesh vertices plus ``k`` evenly spaced points on
every edge as nodes; inside each face every two boundary nodes that are not on
the same edge are joined by a straight segment, and consecutive nodes along
an edge are joined too.  Its shortest paths are within a few per cent of the
surface geodesic and cross the right chain of faces, which seeds the exact
refinement (:mod:`planner.geodesic.funnel`).

Node numbering: vertex ``v`` is node ``v``; point ``j`` (0-based, from
``edges[e, 0]`` towards ``edges[e, 1]``) of edge ``e`` is node ``N + e*k + j``.

Query points are added as extra rows (sources only, out-edges to the nodes of
their face), so the base graph is never rebuilt; distances to destination
points are gathered from the nodes of their faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.terrain import MeshTopology
from planner.terrain.topology import sort_csr_rows

__all__ = ["SearchGraph", "edge_graph", "steiner_graph"]

_ZERO = 1e-300  # csgraph drops explicit zeros; real lengths are never this small


@dataclass(frozen=True, eq=False)
class SearchGraph:
    """A graph over surface nodes with the face-node table used to attach points.

    Attributes
    ----------
    n_nodes : int
    positions : (n_nodes, 3) float64
    indptr, indices, weights : CSR arrays of the symmetric graph
    face_nodes : (M, P) int64, the nodes on each face's boundary
    """

    n_nodes: int
    positions: NDArray[np.float64]
    indptr: NDArray[np.int64]
    indices: NDArray[np.int32]
    weights: NDArray[np.float64]
    face_nodes: NDArray[np.int64]

    @property
    def nbytes(self) -> int:
        return int(self.positions.nbytes + self.indptr.nbytes + self.indices.nbytes +
                   self.weights.nbytes + self.face_nodes.nbytes)

    def search(self, faces: NDArray[np.int64], points: NDArray[np.float64], *,
               predecessors: bool = True, limit: float | NDArray[np.float64] = np.inf
               ) -> tuple[NDArray[np.float64], NDArray[np.int32] | None]:
        """Dijkstra from surface points (each in ``faces[i]``) to every node.

        ``limit``: one bound for every search, or ``(Q,)`` bounds, one per point; nodes
        beyond it are left at ``np.inf`` (the search stops there, so it costs what it
        covers).

        Returns
        -------
        dist : (Q, n_nodes + Q) float64, np.inf where unreachable
        pred : (Q, n_nodes + Q) int32 or None; query ``i`` is node ``n_nodes + i``
        """
        q = len(points)
        nodes = self.face_nodes[faces]  # (Q, P)
        w = np.linalg.norm(self.positions[nodes] - points[:, None, :], axis=2)
        w = np.maximum(w, _ZERO)
        p = nodes.shape[1]
        indptr = np.concatenate([self.indptr, self.indptr[-1] + p * np.arange(1, q + 1)])
        indices = np.concatenate([self.indices, nodes.reshape(-1).astype(np.int32)])
        data = np.concatenate([self.weights, w.reshape(-1)])
        total = self.n_nodes + q
        graph = csr_matrix((data, indices, indptr), shape=(total, total))
        dist = np.empty((q, total))
        pred = np.empty((q, total), dtype=np.int32) if predecessors else None
        limits = np.broadcast_to(np.asarray(limit, dtype=np.float64), (q,))
        # one source per call: csgraph holds the GIL for a whole call, and shorter
        # calls keep the service's event loop (health checks) responsive
        for i in range(q):
            if pred is not None:
                dist[i], pred[i] = dijkstra(graph, directed=True, indices=self.n_nodes + i,
                                            return_predecessors=True, limit=limits[i])
            else:
                dist[i] = dijkstra(graph, directed=True, indices=self.n_nodes + i,
                                   limit=limits[i])
        return dist, pred

    def gather(self, dist: NDArray[np.float64], faces: NDArray[np.int64],
               points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Distances from each search row to destination points.

        Parameters
        ----------
        dist : (S, n_nodes + Q) from :meth:`search`
        faces : (D,) face of each destination
        points : (D, 3)

        Returns
        -------
        d : (S, D) float64, best node-to-point distance
        via : (S, D) int64, the node it arrives from
        """
        nodes = self.face_nodes[faces]  # (D, P)
        last = np.linalg.norm(self.positions[nodes] - points[:, None, :], axis=2)  # (D, P)
        total = dist[:, nodes] + last[None, :, :]  # (S, D, P)
        arg = np.argmin(total, axis=2)
        d = np.take_along_axis(total, arg[..., None], axis=2)[..., 0]
        via = nodes[np.arange(len(faces))[None, :], arg]
        return d, via


def _csr(n: int, u: NDArray[np.int64], v: NDArray[np.int64],
         w: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int32],
                                          NDArray[np.float64]]:
    """Both directions of the undirected edges ``u - v`` as CSR, each row's columns
    ascending (lengths floored at ``_ZERO``)."""
    return _csr_rows(n, np.ascontiguousarray(u, dtype=np.int64),
                     np.ascontiguousarray(v, dtype=np.int64),
                     np.maximum(np.ascontiguousarray(w, dtype=np.float64), _ZERO))


@njit(cache=True, nogil=True)
def _csr_rows(n: int, u: NDArray[np.int64], v: NDArray[np.int64], w: NDArray[np.float64]
              ) -> tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.float64]]:
    # a counting sort by row, then each (short) row by column: the same arrays as a
    # lexsort, without its two sorts of 2E entries
    indptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(u.shape[0]):
        indptr[u[i] + 1] += 1
        indptr[v[i] + 1] += 1
    for r in range(n):
        indptr[r + 1] += indptr[r]
    fill = indptr[:-1].copy()
    cols = np.empty(indptr[n], dtype=np.int32)
    data = np.empty(indptr[n], dtype=np.float64)
    for side in range(2):
        for i in range(u.shape[0]):
            a, b = (u[i], v[i]) if side == 0 else (v[i], u[i])
            cols[fill[a]] = b
            data[fill[a]] = w[i]
            fill[a] += 1
    sort_csr_rows(indptr, cols, data)
    return indptr, cols, data


def steiner_graph(topo: MeshTopology, k: int = 2) -> SearchGraph:
    """Build the Steiner graph with ``k`` points per edge.

    Returns
    -------
    SearchGraph
    """
    verts, faces, edges = topo.vertices, topo.faces, topo.edges
    n, e = len(verts), len(edges)
    t = (np.arange(1, k + 1) / (k + 1))[None, :, None]  # (1, k, 1)
    edge_pts = verts[edges[:, 0]][:, None, :] * (1 - t) + verts[edges[:, 1]][:, None, :] * t
    positions = np.concatenate([verts, edge_pts.reshape(-1, 3)])
    # boundary nodes of each face, with the face edges each lies on
    slots: list[NDArray[np.int64]] = []
    on_edge: list[tuple[int, ...]] = []
    for corner in range(3):
        slots.append(faces[:, corner])
        on_edge.append((corner, (corner - 1) % 3))
    for fe in range(3):
        eid = topo.face_edges[:, fe]
        # edge points run from the edge's lower vertex id to the higher one
        for j in range(k):
            slots.append(n + eid * k + j)
            on_edge.append((fe,))
    face_nodes = np.stack(slots, axis=1).astype(np.int64)  # (M, 3 + 3k)
    pairs = [(a, b) for a in range(len(slots)) for b in range(a + 1, len(slots))
             if not set(on_edge[a]) & set(on_edge[b])]
    pa = np.array([p[0] for p in pairs], dtype=np.int64)
    pb = np.array([p[1] for p in pairs], dtype=np.int64)
    u = face_nodes[:, pa].reshape(-1)
    v = face_nodes[:, pb].reshape(-1)
    # chains along each edge: v0 - p0 - ... - p(k-1) - v1
    chain = np.concatenate([edges[:, :1], n + np.arange(e)[:, None] * k + np.arange(k)[None, :],
                            edges[:, 1:]], axis=1)  # (E, k + 2)
    u = np.concatenate([u, chain[:, :-1].reshape(-1)])
    v = np.concatenate([v, chain[:, 1:].reshape(-1)])
    w = np.linalg.norm(positions[u] - positions[v], axis=1)
    total = n + e * k
    indptr, indices, data = _csr(total, u, v, w)
    return SearchGraph(n_nodes=total, positions=positions, indptr=indptr, indices=indices,
                       weights=data, face_nodes=face_nodes)


def edge_graph(topo: MeshTopology) -> SearchGraph:
    """The traditional graph: mesh vertices joined by mesh edges, 3-D lengths.

    Returns
    -------
    SearchGraph
    """
    verts, edges = topo.vertices, topo.edges
    w = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    indptr, indices, data = _csr(len(verts), edges[:, 0], edges[:, 1], w)
    return SearchGraph(n_nodes=len(verts), positions=verts, indptr=indptr, indices=indices,
                       weights=data, face_nodes=np.asarray(topo.faces, dtype=np.int64))
