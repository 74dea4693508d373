"""Compiled refinement of a channel: funnel, local correction and side flips.

These numba kernels do, for one channel, what :mod:`planner.geodesic.channel` explains:
take the straight route in the unfolded channel, reroute round bends that are
not at saddle or rim vertices, and try the other side of every vertex on the
channel's boundary.  They loop over one channel (a few hundred faces), never
over the mesh; ``mark`` is an ``(M,) int64`` scratch array filled with -1 that
every kernel leaves as it found it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.geodesic.funnel import funnel, unfold

__all__ = ["corner_angle", "improve_sides", "refine", "remove_loops", "route_length", "shared_edge",
           "vertex_fan"]

_TOL = 1e-12


@njit(cache=True, nogil=True)
def shared_edge(face_edges: NDArray[np.int64], f: int, g: int) -> int:
    for a in range(3):
        for b in range(3):
            if face_edges[f, a] == face_edges[g, b]:
                return face_edges[f, a]
    return -1


@njit(cache=True, nogil=True)
def _has(faces: NDArray[np.int64], f: int, v: int) -> bool:
    return faces[f, 0] == v or faces[f, 1] == v or faces[f, 2] == v


@njit(cache=True, nogil=True)
def vertex_fan(face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
         edges: NDArray[np.int64], v: int, f: int, g: int, avoid: int
         ) -> NDArray[np.int64]:
    """Faces strictly between f and g round v, leaving f away from edge ``avoid``.

    Returns an empty array with a -1 sentinel (length 1) when the rim closes the way.
    """
    out = np.empty(64, dtype=np.int64)
    n = 0
    cur = f
    came = avoid
    for _ in range(64):
        nxt_edge = -1
        for k in range(3):
            e = face_edges[cur, k]
            if e != came and (edges[e, 0] == v or edges[e, 1] == v):
                nxt_edge = e
                break
        if nxt_edge < 0:
            break
        a, b = edge_faces[nxt_edge, 0], edge_faces[nxt_edge, 1]
        nxt = b if a == cur else a
        if nxt < 0:
            break
        if nxt == g:
            return out[:n].copy()
        out[n] = nxt
        n += 1
        cur = nxt
        came = nxt_edge
    bad = np.empty(1, dtype=np.int64)
    bad[0] = -1
    return bad


@njit(cache=True, nogil=True)
def remove_loops(channel: NDArray[np.int64], mark: NDArray[np.int64]) -> NDArray[np.int64]:
    out = np.empty(channel.shape[0], dtype=np.int64)
    n = 0
    for f in channel:
        pos = mark[f]
        if pos >= 0:
            for q in range(pos + 1, n):
                mark[out[q]] = -1
            n = pos + 1
        else:
            mark[f] = n
            out[n] = f
            n += 1
    for q in range(n):
        mark[out[q]] = -1
    return out[:n].copy()


@njit(cache=True, nogil=True)
def _in_face(verts: NDArray[np.float64], faces: NDArray[np.int64], f: int,
             p: NDArray[np.float64]) -> bool:
    a = verts[faces[f, 0]]
    e1 = verts[faces[f, 1]] - a
    e2 = verts[faces[f, 2]] - a
    d = p - a
    g11, g12, g22 = np.dot(e1, e1), np.dot(e1, e2), np.dot(e2, e2)
    det = g11 * g22 - g12 * g12
    if det <= 0.0:
        return False
    r1, r2 = np.dot(d, e1), np.dot(d, e2)
    u = (g22 * r1 - g12 * r2) / det
    v = (g11 * r2 - g12 * r1) / det
    off = d - u * e1 - v * e2
    size = np.sqrt(max(g11, g22))
    tol = 1e-9
    return u >= -tol and v >= -tol and u + v <= 1.0 + tol and \
        np.sqrt(np.dot(off, off)) <= tol * size


@njit(cache=True, nogil=True)
def _trim(verts: NDArray[np.float64], faces: NDArray[np.int64], channel: NDArray[np.int64],
          start: NDArray[np.float64], end: NDArray[np.float64]) -> NDArray[np.int64]:
    lo, hi = 0, channel.shape[0] - 1
    while lo < hi and _in_face(verts, faces, channel[lo + 1], start):
        lo += 1
    while hi > lo and _in_face(verts, faces, channel[hi - 1], end):
        hi -= 1
    return channel[lo:hi + 1].copy()


@njit(cache=True, nogil=True)
def route_length(verts: NDArray[np.float64], faces: NDArray[np.int64],
                 channel: NDArray[np.int64], start: NDArray[np.float64],
                 end: NDArray[np.float64]) -> tuple[Any, ...]:
    """Funnel one (trimmed) channel.

    Returns
    -------
    length : float
    points : (K, 3) float64, the route with repeated points removed
    bend_vertex, bend_portal : (B,) int64, the route's corners (ends excluded)
    left_id, right_id : (m + 1,) int64
    lam : (m + 1,) float64
    """
    m = channel.shape[0]
    if m == 1:
        pts = np.empty((2, 3))
        pts[0] = start
        pts[1] = end
        d = end - start
        none = np.full(2, -1, dtype=np.int64)
        return (np.sqrt(np.dot(d, d)), pts, np.empty(0, np.int64), np.empty(0, np.int64),
                none, none.copy(), np.full(2, np.nan))
    left, right, left_id, right_id = unfold(verts, faces, channel, start, end)
    bp, bs, lam = funnel(left, right)
    pts = np.empty((m + 1, 3))
    pts[0] = start
    pts[m] = end
    for p in range(1, m):
        a = verts[left_id[p]]
        b = verts[right_id[p]]
        pts[p] = a + lam[p] * (b - a)
    nb = bp.shape[0] - 2
    bend_vertex = np.empty(nb, dtype=np.int64)
    bend_portal = np.empty(nb, dtype=np.int64)
    for k in range(nb):
        p = bp[k + 1]
        vid = left_id[p] if bs[k + 1] == 0 else right_id[p]
        pts[p] = verts[vid]
        bend_vertex[k] = vid
        bend_portal[k] = p
    scale = 1.0
    for p in range(m + 1):
        for c in range(3):
            scale = max(scale, abs(pts[p, c]))
    keep = np.ones(m + 1, dtype=np.bool_)
    last = 0
    for p in range(1, m):
        d = pts[p] - pts[last]
        if np.sqrt(np.dot(d, d)) <= _TOL * scale:
            keep[p] = False
        else:
            last = p
    d = pts[m] - pts[last]
    if last > 0 and np.sqrt(np.dot(d, d)) <= _TOL * scale:
        keep[last] = False
    out = pts[keep]
    length = 0.0
    for p in range(out.shape[0] - 1):
        d = out[p + 1] - out[p]
        length += np.sqrt(np.dot(d, d))
    return length, out, bend_vertex, bend_portal, left_id, right_id, lam


@njit(cache=True, nogil=True)
def _angle(u: NDArray[np.float64], w: NDArray[np.float64]) -> float:
    nu = np.sqrt(np.dot(u, u))
    nw = np.sqrt(np.dot(w, w))
    if nu == 0.0 or nw == 0.0:
        return np.nan
    c = np.dot(u, w) / (nu * nw)
    return np.arccos(min(max(c, -1.0), 1.0))


@njit(cache=True, nogil=True)
def corner_angle(faces: NDArray[np.int64], corner_angles: NDArray[np.float64], f: int,
            v: int) -> float:
    for k in range(3):
        if faces[f, k] == v:
            return corner_angles[f, k]
    return 0.0


@njit(cache=True, nogil=True)
def _reroute(faces: NDArray[np.int64], face_edges: NDArray[np.int64],
             edge_faces: NDArray[np.int64], edges: NDArray[np.int64],
             channel: NDArray[np.int64], i: int, j: int, vid: int,
             mark: NDArray[np.int64]) -> NDArray[np.int64]:
    """Channel with faces i..j round ``vid`` replaced by the other side (or [-1])."""
    shared = shared_edge(face_edges, channel[i], channel[i + 1])
    fan = vertex_fan(face_edges, edge_faces, edges, vid, channel[i], channel[j], shared)
    if fan.shape[0] == 1 and fan[0] < 0:
        return fan
    new = np.concatenate((channel[:i + 1], fan, channel[j:]))
    return remove_loops(new, mark)


@njit(cache=True, nogil=True)
def refine(verts: NDArray[np.float64], faces: NDArray[np.int64],
           face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
           edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
           vertex_angle: NDArray[np.float64], channel: NDArray[np.int64],
           start: NDArray[np.float64], end: NDArray[np.float64], mark: NDArray[np.int64],
           max_rounds: int = 200) -> tuple[NDArray[np.int64], float]:
    """Funnel, then reroute round every bend whose other side is below π.

    Returns
    -------
    channel : (m,) int64, the improved channel (trimmed)
    length : float
    """
    ch = _trim(verts, faces, channel, start, end)
    length, _, bv, bport, lid, rid, lam = route_length(verts, faces, ch, start, end)
    for _ in range(max_rounds):
        m = ch.shape[0]
        nb = bv.shape[0]
        walls = np.full(nb, np.inf)
        runs = np.zeros((nb, 2), dtype=np.int64)
        for k in range(nb):
            vid = bv[k]
            i = bport[k] - 1
            j = bport[k]
            while i > 0 and _has(faces, ch[i - 1], vid):
                i -= 1
            while j < m - 1 and _has(faces, ch[j + 1], vid):
                j += 1
            if i == j:
                continue
            v = verts[vid]
            if i == 0:
                prev = start
            else:
                prev = verts[lid[i]] + lam[i] * (verts[rid[i]] - verts[lid[i]])
            if j + 1 == m:
                nxt = end
            else:
                nxt = verts[lid[j + 1]] + lam[j + 1] * (verts[rid[j + 1]] - verts[lid[j + 1]])
            w_in = rid[i + 1] if lid[i + 1] == vid else lid[i + 1]
            w_out = rid[j] if lid[j] == vid else lid[j]
            a_in = _angle(prev - v, verts[w_in] - v)
            a_out = _angle(verts[w_out] - v, nxt - v)
            if np.isnan(a_in) or np.isnan(a_out):
                continue
            beta = a_in + a_out
            for q in range(i + 1, j):
                beta += corner_angle(faces, corner_angles, ch[q], vid)
            walls[k] = vertex_angle[vid] - beta
            runs[k, 0] = i
            runs[k, 1] = j
        improved = False
        # all improvable bends at once (their runs of faces taken in channel order,
        # overlapping ones skipped); most rounds end here
        pieces = np.empty(0, dtype=np.int64)
        pos = 0
        n_fix = 0
        for k in range(nb):
            if not walls[k] < np.pi - 1e-9 or runs[k, 0] < pos:
                continue
            i, j = runs[k, 0], runs[k, 1]
            shared = shared_edge(face_edges, ch[i], ch[i + 1])
            fan = vertex_fan(face_edges, edge_faces, edges, bv[k], ch[i], ch[j], shared)
            if fan.shape[0] == 1 and fan[0] < 0:
                continue
            pieces = np.concatenate((pieces, ch[pos:i + 1], fan))
            pos = j
            n_fix += 1
        if n_fix > 1:
            new = remove_loops(np.concatenate((pieces, ch[pos:])), mark)
            new = _trim(verts, faces, new, start, end)
            res = route_length(verts, faces, new, start, end)
            if res[0] < length - _TOL * max(length, 1.0):
                ch = new
                length, _, bv, bport, lid, rid, lam = res
                continue
        order = np.argsort(walls)
        for k in order:
            if not walls[k] < np.pi - 1e-9:
                break
            vid = bv[k]
            i = bport[k] - 1
            j = bport[k]
            while i > 0 and _has(faces, ch[i - 1], vid):
                i -= 1
            while j < m - 1 and _has(faces, ch[j + 1], vid):
                j += 1
            new = _reroute(faces, face_edges, edge_faces, edges, ch, i, j, vid, mark)
            if new.shape[0] == 1 and new[0] < 0:
                continue
            new = _trim(verts, faces, new, start, end)
            res = route_length(verts, faces, new, start, end)
            if res[0] < length - _TOL * max(length, 1.0):
                ch = new
                length, _, bv, bport, lid, rid, lam = res
                improved = True
                break
        if not improved:
            break
    return ch, length


@njit(cache=True, nogil=True)
def _flip_candidates(verts: NDArray[np.float64], faces: NDArray[np.int64],
                     corner_angles: NDArray[np.float64], vertex_angle: NDArray[np.float64],
                     rim: NDArray[np.bool_], channel: NDArray[np.int64],
                     start: NDArray[np.float64], end: NDArray[np.float64]
                     ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """Vertices on the channel's boundary, ranked by how promising their other side is.

    The rank is ``2β - θ``: β is the angle the route subtends at the vertex on
    its own side, θ the vertex's total angle; the other side subtends θ - β,
    and of two straight routes past a vertex the one subtending less is
    shorter, so a positive rank means the other side is locally shorter.

    Returns
    -------
    cand : (C,) int64, vertices, most promising first
    gain : (C,) float64, their rank (-inf: cannot be flipped)
    runs : (C, 2) int64, first and last channel face holding each vertex
    """
    m = channel.shape[0]
    res = route_length(verts, faces, channel, start, end)
    lid, rid, lam = res[4], res[5], res[6]
    cand = np.unique(np.concatenate((lid[1:m], rid[1:m])))
    gain = np.full(cand.shape[0], -np.inf)
    runs = np.zeros((cand.shape[0], 2), dtype=np.int64)
    for c in range(cand.shape[0]):
        w = cand[c]
        if w < 0 or rim[w]:
            continue
        first, last, count = -1, -1, 0
        for q in range(m):
            if _has(faces, channel[q], w):
                if first < 0:
                    first = q
                last = q
                count += 1
        if count < 2 or last - first + 1 != count:
            continue
        v = verts[w]
        if first == 0:
            p_in = start
        else:
            p_in = verts[lid[first]] + lam[first] * (verts[rid[first]] - verts[lid[first]])
        nx = last + 1
        if nx == m:
            p_out = end
        else:
            p_out = verts[lid[nx]] + lam[nx] * (verts[rid[nx]] - verts[lid[nx]])
        w_in = rid[first + 1] if lid[first + 1] == w else lid[first + 1]
        w_out = rid[last] if lid[last] == w else lid[last]
        a_in = _angle(p_in - v, verts[w_in] - v)
        a_out = _angle(verts[w_out] - v, p_out - v)
        if np.isnan(a_in) or np.isnan(a_out):
            continue
        beta = a_in + a_out
        for q in range(first + 1, last):
            beta += corner_angle(faces, corner_angles, channel[q], w)
        gain[c] = 2.0 * beta - vertex_angle[w]
        runs[c, 0] = first
        runs[c, 1] = last
    order = np.argsort(-gain)
    return cand[order].copy(), gain[order].copy(), runs[order].copy()


@njit(cache=True, nogil=True)
def _try_flip(verts: NDArray[np.float64], faces: NDArray[np.int64],
              face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
              edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
              vertex_angle: NDArray[np.float64], channel: NDArray[np.int64], first: int,
              last: int, w: int, start: NDArray[np.float64], end: NDArray[np.float64],
              mark: NDArray[np.int64]) -> tuple[NDArray[np.int64], float]:
    """Refined channel after taking the other side of vertex ``w`` (length inf if impossible)."""
    new = _reroute(faces, face_edges, edge_faces, edges, channel, first, last, w, mark)
    if new.shape[0] == 1 and new[0] < 0:
        return channel, np.inf
    return refine(verts, faces, face_edges, edge_faces, edges, corner_angles, vertex_angle,
                  new, start, end, mark)


@njit(cache=True, nogil=True)
def _single_flips(verts: NDArray[np.float64], faces: NDArray[np.int64],
                  face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                  edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
                  vertex_angle: NDArray[np.float64], rim: NDArray[np.bool_],
                  channel: NDArray[np.int64], length: float, start: NDArray[np.float64],
                  end: NDArray[np.float64], mark: NDArray[np.int64], max_tries: int
                  ) -> tuple[NDArray[np.int64], float]:
    """Best channel after flipping one of the ``max_tries`` most promising vertices."""
    best, best_len = channel, length
    if channel.shape[0] < 3:
        return best, best_len
    cand, gain, runs = _flip_candidates(verts, faces, corner_angles, vertex_angle, rim,
                                        channel, start, end)
    for c in range(min(max_tries, cand.shape[0])):
        if gain[c] == -np.inf:
            break
        ch, ln = _try_flip(verts, faces, face_edges, edge_faces, edges, corner_angles,
                           vertex_angle, channel, runs[c, 0], runs[c, 1], cand[c], start, end,
                           mark)
        if ln < best_len - _TOL * max(best_len, 1.0):
            best, best_len = ch, ln
    return best, best_len


@njit(cache=True, nogil=True)
def _double_flips(verts: NDArray[np.float64], faces: NDArray[np.int64],
                  face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                  edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
                  vertex_angle: NDArray[np.float64], rim: NDArray[np.bool_],
                  channel: NDArray[np.int64], length: float, start: NDArray[np.float64],
                  end: NDArray[np.float64], mark: NDArray[np.int64], max_tries: int,
                  depth: int) -> tuple[NDArray[np.int64], float]:
    """Best channel two flips away, the first among the ``depth`` most promising."""
    best, best_len = channel, length
    if channel.shape[0] < 3:
        return best, best_len
    cand, gain, runs = _flip_candidates(verts, faces, corner_angles, vertex_angle, rim,
                                        channel, start, end)
    for c in range(min(depth, cand.shape[0])):
        if gain[c] == -np.inf:
            break
        ch, ln = _try_flip(verts, faces, face_edges, edge_faces, edges, corner_angles,
                           vertex_angle, channel, runs[c, 0], runs[c, 1], cand[c], start, end,
                           mark)
        if not np.isfinite(ln):
            continue
        ch2, ln2 = _single_flips(verts, faces, face_edges, edge_faces, edges, corner_angles,
                                 vertex_angle, rim, ch, ln, start, end, mark, max_tries)
        if ln2 < best_len - _TOL * max(best_len, 1.0):
            best, best_len = ch2, ln2
    return best, best_len


@njit(cache=True, nogil=True)
def improve_sides(verts: NDArray[np.float64], faces: NDArray[np.int64],
                  face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                  edges: NDArray[np.int64], corner_angles: NDArray[np.float64],
                  vertex_angle: NDArray[np.float64], rim: NDArray[np.bool_],
                  channel: NDArray[np.int64], start: NDArray[np.float64],
                  end: NDArray[np.float64], mark: NDArray[np.int64],
                  max_tries: int = 24, depth: int = 4,
                  max_rounds: int = 8) -> tuple[NDArray[np.int64], float]:
    """Refine, then try the other side of the vertices on the channel's boundary.

    Every vertex whose angle is not 2π acts like a peg: passing it on either
    side gives a locally shortest path (geodesics part round a saddle and meet
    again behind a convex vertex).  The funnel and the local correction keep
    the side the seed chose; this reroutes the channel round the other side of
    the most promising boundary vertices (:func:`_flip_candidates`), refines,
    and keeps the best improvement, round after round.  When no single flip
    helps, the ``depth`` most promising flips get a second flip each: some
    better routes are two flips away.

    Returns
    -------
    channel : (m,) int64
    length : float
    """
    best, best_len = refine(verts, faces, face_edges, edge_faces, edges, corner_angles,
                            vertex_angle, channel, start, end, mark)
    for _ in range(max_rounds):
        ch, ln = _single_flips(verts, faces, face_edges, edge_faces, edges, corner_angles,
                               vertex_angle, rim, best, best_len, start, end, mark, max_tries)
        if not ln < best_len - _TOL * max(best_len, 1.0) and depth > 0:
            ch, ln = _double_flips(verts, faces, face_edges, edge_faces, edges, corner_angles,
                                   vertex_angle, rim, best, best_len, start, end, mark,
                                   max_tries, depth)
        if not ln < best_len - _TOL * max(best_len, 1.0):
            break
        best, best_len = ch, ln
    return best, best_len
