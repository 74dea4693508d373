"""The mesh side of the exact search: faces laid in the plane, the targets of a face,
vertices reached, and pivots (saddles and rim vertices) as pseudo-sources.

A pivot emits windows only into its shadow (a saddle: directions at least π from the
arrival on both sides) or into all its faces (a rim vertex); a window that reaches a
vertex later than its best path keeps only its child away from that path's arrival
when the path arrives in the window's own face (:func:`arrival_side`).  Numba kernels,
called from :func:`planner.geodesic.exact.exact_search`.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.geodesic.heap import heap_push
from planner.geodesic.planar import cross2, point_along, ray_hit
from planner.geodesic.windows import add_window, to_goal, window_key

__all__ = ["across", "arrival_side", "edge_of", "emit_shadow", "face_frame", "face_point",
           "fan_step", "is_pivot", "reach_vertex", "set_child", "sq3", "targets_in"]

_F1 = NDArray[np.float64]
_F2 = NDArray[np.float64]
_I1 = NDArray[np.int64]
_I2 = NDArray[np.int64]
_I32 = NDArray[np.int32]

PIVOT_TOL = 1e-9  # a vertex of total angle above 2π by more than this is a saddle


@njit(cache=True, fastmath={"contract"}, nogil=True)
def edge_of(faces: NDArray[np.int64], face_edges: NDArray[np.int64], g: int, u: int,
             v: int) -> int:
    for k in range(3):
        a, b = faces[g, k], faces[g, (k + 1) % 3]
        if (a == u and b == v) or (a == v and b == u):
            return face_edges[g, k]
    return -1


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def is_pivot(rim: NDArray[np.bool_], vertex_angle: NDArray[np.float64], v: int) -> bool:
    """Shortest paths may bend at ``v``: a rim vertex or a saddle (total angle above 2π)."""
    return rim[v] or vertex_angle[v] > 2.0 * np.pi + PIVOT_TOL


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def targets_in(t_ptr: NDArray[np.int64], t_face_sorted: NDArray[np.int64], g: int
                ) -> tuple[int, int]:
    """Where the targets in face ``g`` lie in the targets sorted by face: from the
    table over the faces when there is one, else by a scan of the few targets."""
    if t_ptr.shape[0] > 0:
        return t_ptr[g], t_ptr[g + 1]
    n_t = t_face_sorted.shape[0]
    lo = 0
    while lo < n_t and t_face_sorted[lo] < g:
        lo += 1
    hi = lo
    while hi < n_t and t_face_sorted[hi] == g:
        hi += 1
    return lo, hi


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def across(edge_faces: NDArray[np.int64], e: int, f: int) -> int:
    """The face on the other side of edge ``e`` from face ``f`` (-1 on the rim).

    ``f`` is one of the edge's two entries, so the other is their sum less ``f``
    (no branch in the hot loop).
    """
    return edge_faces[e, 0] + edge_faces[e, 1] - f


@njit(cache=True, fastmath={"contract"}, nogil=True)
def fan_step(faces: NDArray[np.int64], face_edges: NDArray[np.int64],
              edge_faces: NDArray[np.int64], cur: int, v: int, x: int) -> tuple[int, int]:
    """One step round vertex ``v``: from face ``cur`` across its edge (v, x).

    Returns the next face and its third vertex (the next edge is (v, y)); -1, -1 at
    the rim.
    """
    nxt = across(edge_faces, edge_of(faces, face_edges, cur, v, x), cur)
    if nxt < 0:
        return -1, -1
    return nxt, faces[nxt, 0] + faces[nxt, 1] + faces[nxt, 2] - v - x


@njit(cache=True, fastmath={"contract"}, nogil=True)
def face_frame(verts: NDArray[np.float64], faces: NDArray[np.int64], f: int,
                pos: NDArray[np.float64]) -> None:
    """Lay face ``f`` in the plane: corner 0 at the origin, corner 1 on +x."""
    i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
    d01 = np.sqrt(sq3(verts, i0, i1))
    l02 = sq3(verts, i0, i2)
    l12 = sq3(verts, i1, i2)
    x2 = (l02 - l12 + d01 * d01) / (2.0 * d01)
    pos[0, 0], pos[0, 1] = 0.0, 0.0
    pos[1, 0], pos[1, 1] = d01, 0.0
    pos[2, 0], pos[2, 1] = x2, np.sqrt(max(l02 - x2 * x2, 0.0))


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def sq3(verts: NDArray[np.float64], i: int, j: int) -> float:
    """Squared 3-D length of mesh edge (i, j), without temporaries."""
    dx = verts[i, 0] - verts[j, 0]
    dy = verts[i, 1] - verts[j, 1]
    dz = verts[i, 2] - verts[j, 2]
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, fastmath={"contract"}, nogil=True)
def reach_vertex(verts: _F2, goal: _F1, lm: _F2, glm: _F2, rim: NDArray[np.bool_],
                  vertex_angle: _F1,
                  v_dist: _F1, v_win: _I1, v_src: _I1, v_in: _I2, v_ang: _F1, hkeys: _F1,
                  hitems: _I1, n_heap: int,
                  v: int, d: float, win: int, src: int, face: int, ref: int,
                  ang: float) -> int:
    """Record a shorter distance ``d`` to vertex ``v`` (the caller checked it is shorter).

    It came by window ``win`` (-1: straight inside ``face``) from pseudo-source
    ``src``, arriving ``ang`` from the edge to ``ref`` in ``face``; a pivot is
    queued to become a pseudo-source.  Returns the new heap size.
    """
    v_dist[v] = d
    v_win[v] = win
    v_src[v] = src
    v_in[v, 0], v_in[v, 1] = face, ref
    v_ang[v] = ang
    if is_pivot(rim, vertex_angle, v):
        n_heap = heap_push(hkeys, hitems, n_heap, d + to_goal(verts, v, goal, lm, glm),
                             -v - 1)
    return n_heap


@njit(cache=True, fastmath={"contract"}, nogil=True)
def set_child(child: _F2, child_ab: _I2, k: int, a: int, b: int, e: int, ax: float,
               ay: float, bx: float, by: float, tl: float, tr: float) -> int:
    """Write child window ``k``: portal a-b (edge ``e``) at A, B (A on the left), its
    interval from ``tl`` to ``tr`` of the way from A to B."""
    child[k, 0], child[k, 1], child[k, 2], child[k, 3] = ax, ay, bx, by
    child[k, 4], child[k, 5] = tl, tr
    child_ab[k, 0], child_ab[k, 1], child_ab[k, 2] = a, b, e
    return k + 1


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def face_point(t_bary: _F2, j: int, pos: _F2) -> tuple[float, float]:
    """Target ``j`` in the plane, from its barycentric coordinates and the corners ``pos``."""
    return (t_bary[j, 0] * pos[0, 0] + t_bary[j, 1] * pos[1, 0] + t_bary[j, 2] * pos[2, 0],
            t_bary[j, 0] * pos[0, 1] + t_bary[j, 1] * pos[1, 1] + t_bary[j, 2] * pos[2, 1])


@njit(cache=True, fastmath={"contract"}, nogil=True)
def arrival_side(faces: NDArray[np.int64], face_edges: NDArray[np.int64],
                  edge_faces: NDArray[np.int64], corner_angles: NDArray[np.float64], c: int,
                  g: int, a: int, b: int, alpha_a: float, alpha_b: float, f1: int, x1: int,
                  ang1: float) -> int:
    """Side of a window's ray into ``c`` on which the best path reaches ``c``, when
    that side's child can be dropped.

    The window arrives at ``c`` inside face ``g`` through portal (a, b), at
    ``alpha_a`` from edge (c, a) and ``alpha_b`` from edge (c, b); the best path
    arrives in face ``f1`` at ``ang1`` from edge (c, x1).  Returns 0 when that
    arrival is inside ``g`` on the side of ``a``, 1 on the side of ``b``, -1
    otherwise (keep both children).

    Only an arrival inside ``g`` is a side: there the best path's last segment
    runs from the portal to ``c`` across the child's rays, so it cuts them off.
    A best path arriving through another face round ``c``, even within π of the
    ray, need not cross the child's rays before they reach the faces between
    ``g`` and ``f1`` (and what lies in them or beyond their far edges): dropping
    the child there lost geodesics on rough ground with exact ties.
    """
    if f1 != g:
        return -1
    beta = alpha_a - ang1 if x1 == a else ang1 - alpha_b
    return 0 if beta > 0.0 else 1


@njit(cache=True, fastmath={"contract"}, nogil=True)
def emit_shadow(verts: _F2, faces: _I2, face_edges: _I2, edge_faces: _I2,
                 corner_angles: _F2, vertex_angle: _F1, v: int, sigma: float, g0: int, x: int,
                 alpha: float, t_ptr: _I1, t_idx: _I1, t_sorted: _I1, t_bary: _F2,
                 t_dist: _F1, t_win: _I1, t_src: _I1, v_dist: _F1, v_win: _I1, v_src: _I1,
                 v_in: _I2, v_ang: _F1, rim: NDArray[np.bool_], pos: _F2, win: _F2,
                 wint: _I32, cold: _I32, n_win: int, hkeys: _F1, hitems: _I1, n_heap: int,
                 goal: _F1, lm: _F2, glm: _F2) -> tuple[int, int]:
    """Windows from saddle ``v`` into its shadow only.

    A shortest path through a saddle leaves it at least π away from its
    arrival direction on both sides: the wedge from π to (total angle - π),
    measured round ``v`` from the arrival direction (which lies ``alpha`` from
    the edge to ``x`` inside face ``g0``).  Vertices met straight along the
    wedge's edges and targets inside it are reached too; the arrays have room for
    what is added.  Returns the new window and heap counts.
    """
    lo, hi = np.pi, vertex_angle[v] - np.pi
    if hi <= lo:
        return n_win, n_heap
    phi = alpha
    cur = g0
    for _ in range(256):
        nxt, y = fan_step(faces, face_edges, edge_faces, cur, v, x)
        if nxt < 0:
            break
        kv, kx, ky = 0, 0, 0
        for k in range(3):
            if faces[nxt, k] == v:
                kv = k
            elif faces[nxt, k] == x:
                kx = k
            else:
                ky = k
        phi1 = phi + corner_angles[nxt, kv]
        if phi1 > lo and phi < hi:
            face_frame(verts, faces, nxt, pos)
            ox, oy = pos[kv, 0], pos[kv, 1]
            xx, xy = pos[kx, 0] - ox, pos[kx, 1] - oy
            yx, yy = pos[ky, 0] - ox, pos[ky, 1] - oy
            sgn = 1.0 if cross2(xx, xy, yx, yy) > 0.0 else -1.0
            nx = np.sqrt(xx * xx + xy * xy)
            ux, uy = xx / nx, xy / nx
            t0 = sgn * (max(lo, phi) - phi)
            t1 = sgn * (min(hi, phi1) - phi)
            d0x, d0y = ux * np.cos(t0) - uy * np.sin(t0), ux * np.sin(t0) + uy * np.cos(t0)
            d1x, d1y = ux * np.cos(t1) - uy * np.sin(t1), ux * np.sin(t1) + uy * np.cos(t1)
            t0 = ray_hit(d0x, d0y, xx, xy, yx, yy)  # from X towards Y
            t1 = ray_hit(d1x, d1y, xx, xy, yx, yy)
            # vertices straight along the wedge's edges, targets inside it
            for vv, ang, px, py in ((x, phi, xx, xy), (y, phi1, yx, yy)):
                if lo <= ang <= hi:
                    d = sigma + np.sqrt(px * px + py * py)
                    if d < v_dist[vv]:
                        n_heap = reach_vertex(verts, goal, lm, glm, rim, vertex_angle, v_dist,
                                               v_win, v_src, v_in, v_ang, hkeys, hitems, n_heap, vv,
                                               d, -1, v, nxt, v, 0.0)
            lo_t, hi_t = targets_in(t_ptr, t_sorted, nxt)
            for q in range(lo_t, hi_t):
                j = t_idx[q]
                qx, qy = face_point(t_bary, j, pos)
                qx, qy = qx - ox, qy - oy
                if sgn * cross2(d0x, d0y, qx, qy) >= 0.0 and \
                        sgn * cross2(qx, qy, d1x, d1y) >= 0.0:
                    d = sigma + np.sqrt(qx * qx + qy * qy)
                    if d < t_dist[j]:
                        t_dist[j] = d
                        t_win[j] = -1
                        t_src[j] = v
            e2 = edge_of(faces, face_edges, nxt, x, y)
            into = across(edge_faces, e2, nxt)
            if into >= 0:
                if cross2(yx, yy, xx, xy) > 0.0:
                    ia, ib = x, y
                    ax_, ay_, bx_, by_ = xx, xy, yx, yy
                    tl, tr = t0, t1
                else:
                    ia, ib = y, x
                    ax_, ay_, bx_, by_ = yx, yy, xx, xy
                    tl, tr = 1.0 - t1, 1.0 - t0
                lx, ly = point_along(ax_, ay_, bx_, by_, tl)
                rx, ry = point_along(ax_, ay_, bx_, by_, tr)
                if cross2(rx, ry, lx, ly) > 0.0:
                    key = window_key(verts, ia, ib, sigma, ax_, ay_, bx_, by_, tl, tr, goal,
                                     lm, glm)
                    n_win, n_heap = add_window(win, wint, cold, hkeys, hitems, n_win, n_heap,
                                                ia, ib, e2, into, -1, v, ax_, ay_, bx_, by_,
                                                tl, tr, key)
        if phi1 >= hi:
            break
        phi = phi1
        cur = nxt
        x = y
    return n_win, n_heap
