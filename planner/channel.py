"""Channels: the chain of faces a seed path crosses.

A Steiner-graph path (:mod:`planner.steiner`) is a list of graph nodes, each
on a vertex or an edge; the faces it runs through, with fans filled in where it
passes a vertex, make a *channel*: consecutive faces share an edge.  The
compiled kernels in :mod:`planner.refine` then unfold, funnel and correct the
channel.  Loops here run over one path, never over the mesh.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.topology import MeshTopology

__all__ = ["channel_from_nodes"]


def _node_faces(topo: MeshTopology, n_vertices: int, k: int, node: int) -> list[int]:
    if node < n_vertices:
        return topo.vertex_faces[topo.vertex_faces_ptr[node]:
                                 topo.vertex_faces_ptr[node + 1]].tolist()
    e = (node - n_vertices) // k
    return [int(f) for f in topo.edge_faces[e] if f >= 0]


def _shared_edge(topo: MeshTopology, f: int, g: int) -> int:
    fe = topo.face_edges[f]
    ge = set(topo.face_edges[g].tolist())
    for e in fe.tolist():
        if e in ge:
            return int(e)
    return -1


def _fan(topo: MeshTopology, v: int, f: int, g: int, avoid: int) -> list[int] | None:
    """Faces strictly between ``f`` and ``g`` going round vertex ``v``.

    Leaves ``f`` through its edge at ``v`` other than edge ``avoid``
    (``avoid = -1``: either; the first found is used).  Returns None when the
    walk meets the rim before reaching ``g``.
    """
    faces, face_edges, edge_faces, edges = topo.faces, topo.face_edges, topo.edge_faces, topo.edges
    out: list[int] = []
    cur = f
    came = avoid
    for _ in range(64):
        nxt_edge = -1
        for e in face_edges[cur].tolist():
            if e != came and (edges[e, 0] == v or edges[e, 1] == v):
                nxt_edge = e
                break
        if nxt_edge < 0:
            return None
        a, b = edge_faces[nxt_edge].tolist()
        nxt = b if a == cur else a
        if nxt < 0:
            return None
        if nxt == g:
            return out
        out.append(nxt)
        cur = nxt
        came = nxt_edge
    del faces
    return None


def _fan_angle(topo: MeshTopology, v: int, fan: list[int]) -> float:
    total = 0.0
    for f in fan:
        k = int(np.flatnonzero(topo.faces[f] == v)[0])
        total += float(topo.corner_angles[f, k])
    return total


def _remove_loops(channel: list[int]) -> list[int]:
    out: list[int] = []
    where: dict[int, int] = {}
    for f in channel:
        if f in where:
            cut = where[f]
            for g in out[cut + 1:]:
                del where[g]
            del out[cut + 1:]
        else:
            where[f] = len(out)
            out.append(f)
    return out


def _join(topo: MeshTopology, seq: list[int]) -> list[int] | None:
    """Make consecutive faces edge-adjacent, filling vertex-only contacts with a fan."""
    if not seq:
        return None
    out = [seq[0]]
    for g in seq[1:]:
        f = out[-1]
        if g == f:
            continue
        if _shared_edge(topo, f, g) >= 0:
            out.append(g)
            continue
        common = set(topo.faces[f].tolist()) & set(topo.faces[g].tolist())
        if len(common) != 1:
            return None
        v = common.pop()
        best: list[int] | None = None
        best_angle = np.inf
        fe = [e for e in topo.face_edges[f].tolist()
              if topo.edges[e, 0] == v or topo.edges[e, 1] == v]
        for avoid in fe:
            fan = _fan(topo, v, f, g, avoid)
            if fan is None:
                continue
            angle = _fan_angle(topo, v, fan)
            if angle < best_angle:
                best, best_angle = fan, angle
        if best is None:
            return None
        out.extend(best)
        out.append(g)
    return _remove_loops(out)


def channel_from_nodes(topo: MeshTopology, n_vertices: int, k: int, nodes: list[int],
                       start_face: int, end_face: int) -> NDArray[np.int64] | None:
    """The channel of faces a Steiner-graph path crosses.

    Parameters
    ----------
    nodes : graph nodes of the path, without the query end points
    start_face, end_face : faces holding the start and end points

    Returns
    -------
    channel : (m,) int64, or None when the path does not give a channel
    """
    seq = [start_face]
    prev = {start_face}
    for node in nodes:
        cur = set(_node_faces(topo, n_vertices, k, node))
        both = prev & cur
        if both:
            f = seq[-1] if seq[-1] in both else min(both)
            if f != seq[-1]:
                seq.append(f)
        else:
            seq.append(min(cur))
        prev = cur
    if seq[-1] != end_face:
        seq.append(end_face)
    joined = _join(topo, seq)
    if joined is None:
        return None
    return np.asarray(joined, dtype=np.int64)
