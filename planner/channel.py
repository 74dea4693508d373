"""Channels: from a seed path to the shortest route in its chain of faces.

Steps 2-5 of the method in ``GEODESIC.md``: turn a Steiner-graph path into a
channel of faces, unfold and funnel it (:mod:`planner.funnel`), then correct
locally: wherever the route bends at a vertex whose angle on the other side is
below π (no saddle and no rim on that side), reroute the channel round that
side and funnel again, until no bend can be removed.  Loops here run over one
channel, never over the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.funnel import funnel, unfold
from planner.topology import MeshTopology

__all__ = ["ChannelRoute", "channel_from_nodes", "refine_channel", "route_in_channel"]


@dataclass(frozen=True)
class ChannelRoute:
    """The shortest route inside one channel.

    Attributes
    ----------
    length : float
    points : (K, 3) float64, the route; consecutive points share a face of the channel
    channel : (m,) int64, faces
    bends : list of (vertex id, portal row of the bend)
    left_id, right_id : (m + 1,) int64, portal end vertices (-1 on the end rows)
    lam : (m + 1,) float64, where the route crosses each portal
    """

    length: float
    points: NDArray[np.float64]
    channel: NDArray[np.int64]
    bends: list[tuple[int, int]]
    left_id: NDArray[np.int64]
    right_id: NDArray[np.int64]
    lam: NDArray[np.float64]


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


def _in_face(topo: MeshTopology, f: int, p: NDArray[np.float64], tol: float = 1e-9) -> bool:
    """Whether point ``p`` (on the surface) lies in face ``f``, rim included."""
    a, b, c = topo.vertices[topo.faces[f]]
    e1, e2, d = b - a, c - a, p - a
    g11, g12, g22 = e1 @ e1, e1 @ e2, e2 @ e2
    det = g11 * g22 - g12 * g12
    if det <= 0:
        return False
    r1, r2 = d @ e1, d @ e2
    u = (g22 * r1 - g12 * r2) / det
    v = (g11 * r2 - g12 * r1) / det
    off = d - u * e1 - v * e2
    size = float(np.sqrt(max(g11, g22)))
    return bool(u >= -tol and v >= -tol and u + v <= 1 + tol and
                float(np.linalg.norm(off)) <= tol * size)


def trim_ends(topo: MeshTopology, channel: NDArray[np.int64], start: NDArray[np.float64],
              end: NDArray[np.float64]) -> NDArray[np.int64]:
    """Drop leading (trailing) faces while the next (previous) one also holds the
    start (end) point: a point on a vertex or an edge may leave through any of
    the faces round it, and the channel must begin where the route leaves."""
    lo, hi = 0, len(channel) - 1
    while lo < hi and _in_face(topo, int(channel[lo + 1]), start):
        lo += 1
    while hi > lo and _in_face(topo, int(channel[hi - 1]), end):
        hi -= 1
    return channel[lo:hi + 1]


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
    cur = {end_face}
    if seq[-1] != end_face:
        seq.append(end_face)
    joined = _join(topo, seq)
    if joined is None:
        return None
    return np.asarray(joined, dtype=np.int64)


def route_in_channel(topo: MeshTopology, channel: NDArray[np.int64], start: NDArray[np.float64],
                     end: NDArray[np.float64]) -> ChannelRoute:
    """Unfold and funnel one channel.

    Returns
    -------
    ChannelRoute
    """
    verts = topo.vertices
    channel = trim_ends(topo, channel, start, end)
    if len(channel) == 1:
        pts = np.stack([start, end])
        none = np.full(2, -1, dtype=np.int64)
        return ChannelRoute(float(np.linalg.norm(end - start)), pts, channel, [], none, none,
                            np.full(2, np.nan))
    left, right, left_id, right_id = unfold(verts, topo.faces, channel, start, end)
    bp, bs, lam = funnel(left, right)
    m = len(channel)
    pts = np.empty((m + 1, 3))
    pts[0] = start
    pts[m] = end
    inner = np.arange(1, m)
    a = verts[left_id[inner]]
    b = verts[right_id[inner]]
    t = lam[inner][:, None]
    pts[inner] = a + t * (b - a)
    bends: list[tuple[int, int]] = []
    for p, side in zip(bp[1:-1].tolist(), bs[1:-1].tolist(), strict=True):
        vid = int(left_id[p] if side == 0 else right_id[p])
        pts[p] = verts[vid]
        bends.append((vid, p))
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    scale = float(np.abs(pts).max()) or 1.0
    keep = np.concatenate([[True], seg > 1e-12 * scale])
    keep[-1] = True
    pts = pts[keep]
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return ChannelRoute(length, pts, channel, bends, left_id, right_id, lam)


def _angle(u: NDArray[np.float64], w: NDArray[np.float64]) -> float:
    nu = float(np.linalg.norm(u))
    nw = float(np.linalg.norm(w))
    if nu == 0.0 or nw == 0.0:
        return float("nan")
    return float(np.arccos(np.clip(np.dot(u, w) / (nu * nw), -1.0, 1.0)))


def _other_side(topo: MeshTopology, route: ChannelRoute, start: NDArray[np.float64],
                end: NDArray[np.float64], vid: int, portal: int
                ) -> tuple[float, NDArray[np.int64] | None]:
    """Angle of the route at a bend on the side away from the channel, and the
    channel rerouted round that side (None when a rim closes that side)."""
    ch = route.channel
    faces = topo.faces
    verts = topo.vertices
    m = len(ch)
    i = portal - 1
    j = portal
    while i > 0 and vid in faces[ch[i - 1]]:
        i -= 1
    while j < m - 1 and vid in faces[ch[j + 1]]:
        j += 1
    if i == j:
        return np.inf, None
    v = verts[vid]
    left_id, right_id, lam = route.left_id, route.right_id, route.lam

    def cross_point(p: int) -> NDArray[np.float64]:
        if p == 0:
            return start
        if p == m:
            return end
        a, b = verts[left_id[p]], verts[right_id[p]]
        return a + lam[p] * (b - a)

    prev = cross_point(i)
    nxt = cross_point(j + 1)

    def other_end(p: int) -> int:
        a, b = int(left_id[p]), int(right_id[p])
        return b if a == vid else a

    w_in = verts[other_end(i + 1)]
    w_out = verts[other_end(j)]
    a_in = _angle(prev - v, w_in - v)
    a_out = _angle(w_out - v, nxt - v)
    if not (np.isfinite(a_in) and np.isfinite(a_out)):
        return np.inf, None
    inner = _fan_angle(topo, vid, ch[i + 1:j].tolist())
    beta = a_in + inner + a_out
    wall = float(topo.vertex_angle[vid]) - beta
    shared = _shared_edge(topo, int(ch[i]), int(ch[i + 1]))
    fan = _fan(topo, vid, int(ch[i]), int(ch[j]), shared)
    if fan is None:
        return wall, None
    new = ch[:i + 1].tolist() + fan + ch[j:].tolist()
    return wall, np.asarray(_remove_loops(new), dtype=np.int64)


def refine_channel(topo: MeshTopology, channel: NDArray[np.int64], start: NDArray[np.float64],
                   end: NDArray[np.float64], *, max_rounds: int = 200) -> ChannelRoute:
    """Funnel a channel and remove every bend that is not at a saddle or rim vertex.

    Returns
    -------
    ChannelRoute, never longer than the funnel route of the channel given.
    """
    best = route_in_channel(topo, channel, start, end)
    for _ in range(max_rounds):
        improved = False
        candidates: list[tuple[float, NDArray[np.int64]]] = []
        for vid, portal in best.bends:
            wall, new = _other_side(topo, best, start, end, vid, portal)
            if new is not None and wall < np.pi - 1e-9:
                candidates.append((wall, new))
        candidates.sort(key=lambda c: c[0])
        for _, new in candidates:
            trial = route_in_channel(topo, new, start, end)
            if trial.length < best.length - 1e-12 * max(best.length, 1.0):
                best = trial
                improved = True
                break
        if not improved:
            break
    return best


def _flip_channel(topo: MeshTopology, channel: NDArray[np.int64], vid: int
                  ) -> NDArray[np.int64] | None:
    """The channel taken round the other side of vertex ``vid``.

    The channel's faces around ``vid`` must form one run; returns None when
    they do not, or when the rim closes the other side.
    """
    faces = topo.faces
    has = np.flatnonzero((faces[channel] == vid).any(axis=1))
    if len(has) < 2 or has[-1] - has[0] + 1 != len(has):
        return None
    i, j = int(has[0]), int(has[-1])
    if i == 0 or j == len(channel) - 1:
        return None
    shared = _shared_edge(topo, int(channel[i]), int(channel[i + 1]))
    fan = _fan(topo, vid, int(channel[i]), int(channel[j]), shared)
    if fan is None:
        return None
    new = channel[:i + 1].tolist() + fan + channel[j:].tolist()
    return np.asarray(_remove_loops(new), dtype=np.int64)


def improve_sides(topo: MeshTopology, route: ChannelRoute, start: NDArray[np.float64],
                  end: NDArray[np.float64], *, max_rounds: int = 8) -> ChannelRoute:
    """Try the other side of every vertex on the channel's boundary.

    A shortest path bends only at saddle or rim vertices, but every vertex
    with an angle other than 2π acts like a peg: passing it on either side
    gives a locally shortest path (geodesics part round a saddle and meet
    again behind a convex vertex).  The funnel and the local correction keep
    the side the seed chose; this step reroutes the channel round the other
    side of each boundary vertex the route does not touch, refines, and keeps
    the best improvement, round after round.
    """
    best = route
    for _ in range(max_rounds):
        if len(best.channel) < 3:
            break
        touched = {v for v, _ in best.bends}
        ends = np.concatenate([best.left_id[1:-1], best.right_id[1:-1]])
        cand = np.unique(ends)
        cand = cand[(cand >= 0) & ~topo.rim_vertex[np.maximum(cand, 0)]]
        improved = best
        for w in cand.tolist():
            if w in touched:
                continue
            new = _flip_channel(topo, best.channel, int(w))
            if new is None:
                continue
            trial = refine_channel(topo, new, start, end)
            if trial.length < improved.length - 1e-12 * max(improved.length, 1.0):
                improved = trial
        if improved is best:
            break
        best = improved
    return best
