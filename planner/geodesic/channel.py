"""Channels: the chain of faces a seed path crosses.

A Steiner-graph path (:mod:`planner.geodesic.steiner`) is a list of graph nodes, each
on a vertex or an edge; the faces it runs through, with fans filled in where it
passes a vertex, make a *channel*: consecutive faces share an edge.  The
compiled kernels in :mod:`planner.geodesic.refine` then unfold, funnel and correct the
channel.  The kernel here loops over one path, never over the mesh.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.geodesic.refine import corner_angle, remove_loops, shared_edge, vertex_fan
from planner.terrain import MeshTopology

__all__ = ["channel_from_nodes"]

_NONE = np.full(1, -1, dtype=np.int64)


@njit(cache=True, nogil=True)
def _node_faces(node: int, n_vertices: int, k: int, vf_ptr: NDArray[np.int64],
                vf: NDArray[np.int64], edge_faces: NDArray[np.int64],
                out: NDArray[np.int64]) -> int:
    """Faces holding graph node ``node``, written to ``out``; returns how many."""
    if node < n_vertices:
        n = 0
        for q in range(vf_ptr[node], min(vf_ptr[node + 1], vf_ptr[node] + out.shape[0])):
            out[n] = vf[q]
            n += 1
        return n
    e = (node - n_vertices) // k
    n = 0
    for s in range(2):
        if edge_faces[e, s] >= 0:
            out[n] = edge_faces[e, s]
            n += 1
    return n


@njit(cache=True, nogil=True)
def _seed_channel(nodes: NDArray[np.int64], n_vertices: int, k: int,
                  vf_ptr: NDArray[np.int64], vf: NDArray[np.int64], faces: NDArray[np.int64],
                  face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                  edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
                  start_face: int, end_face: int, mark: NDArray[np.int64]
                  ) -> NDArray[np.int64]:
    seq = np.empty(nodes.shape[0] + 2, dtype=np.int64)
    seq[0] = start_face
    ns = 1
    prev = np.empty(64, dtype=np.int64)
    cur = np.empty(64, dtype=np.int64)
    prev[0] = start_face
    n_prev = 1
    for node in nodes:
        n_cur = _node_faces(node, n_vertices, k, vf_ptr, vf, edge_faces, cur)
        if n_cur == 0:
            return _NONE
        last = seq[ns - 1]
        keep_last = False
        low_both = -1
        low_cur = cur[0]
        for a in range(n_cur):
            fa = cur[a]
            if fa < low_cur:
                low_cur = fa
            for b in range(n_prev):
                if prev[b] == fa:
                    if fa == last:
                        keep_last = True
                    if low_both < 0 or fa < low_both:
                        low_both = fa
        if low_both >= 0:
            if not keep_last:
                seq[ns] = low_both
                ns += 1
        else:
            seq[ns] = low_cur
            ns += 1
        for a in range(n_cur):
            prev[a] = cur[a]
        n_prev = n_cur
    if seq[ns - 1] != end_face:
        seq[ns] = end_face
        ns += 1
    # join: consecutive faces sharing only a vertex get the narrower fan between them
    cap = 16 * ns + 64
    out = np.empty(cap, dtype=np.int64)
    out[0] = seq[0]
    no = 1
    for q in range(1, ns):
        g = seq[q]
        f = out[no - 1]
        if g == f:
            continue
        if shared_edge(face_edges, f, g) >= 0:
            out[no] = g
            no += 1
            continue
        v = -1
        n_common = 0
        for a in range(3):
            for b in range(3):
                if faces[f, a] == faces[g, b]:
                    v = faces[f, a]
                    n_common += 1
        if n_common != 1:
            return _NONE
        best = _NONE
        best_angle = np.inf
        for s in range(3):
            e = face_edges[f, s]
            if edges[e, 0] != v and edges[e, 1] != v:
                continue
            fan = vertex_fan(face_edges, edge_faces, edges, v, f, g, e)
            if fan.shape[0] == 1 and fan[0] < 0:
                continue
            angle = 0.0
            for h in fan:
                angle += corner_angle(faces, corner_angles, h, v)
            if angle < best_angle:
                best, best_angle = fan, angle
        if best.shape[0] == 1 and best[0] < 0:
            return _NONE
        if no + best.shape[0] + 1 > cap:
            return _NONE
        for h in best:
            out[no] = h
            no += 1
        out[no] = g
        no += 1
    return remove_loops(out[:no], mark)


def channel_from_nodes(topo: MeshTopology, n_vertices: int, k: int, nodes: list[int],
                       start_face: int, end_face: int,
                       mark: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """The channel of faces a Steiner-graph path crosses.

    Parameters
    ----------
    nodes : graph nodes of the path, without the query end points
    start_face, end_face : faces holding the start and end points
    mark : (M,) int64 scratch filled with -1 (left as found)

    Returns
    -------
    channel : (m,) int64, or None when the path does not give a channel
    """
    out = _seed_channel(np.asarray(nodes, dtype=np.int64), n_vertices, k, topo.vertex_faces_ptr,
                        topo.vertex_faces, topo.faces, topo.face_edges, topo.edge_faces,
                        topo.edges, topo.corner_angles, int(start_face), int(end_face), mark)
    if out.shape[0] == 1 and out[0] < 0:
        return None
    return out
