"""Exact surface distances by window propagation from one source.

A *window* is a cone of straight rays from a pseudo-source (the source, or a
pivot vertex: a saddle, total angle above 2π, or a rim vertex, where shortest
paths may bend), unfolded face by face: it crosses an edge over an interval,
and the distance of a point in it is the pseudo-source's distance plus the
straight length in the unfolding.  Entries are taken from a heap by their
nearest point, so a vertex's distance is final when its entry is taken; a
saddle then emits windows only into its shadow (directions at least π from the
arrival on both sides), a rim vertex into all its faces.  Three rules keep the
count of windows down while the answer stays exact: a window is dropped when an
end vertex of its edge already reaches the whole interval more cheaply (the
filter of Xin and Wang's improved Chen-Han algorithm, 2009); a window that
reaches a vertex later than the best path keeps only its child away from that
path (Chen and Han's "one angle, one split", 1990); flat vertices emit nothing.

The search stops when every target's distance is final (no entry left nearer
than it), so one search can answer a source against many targets.  Given
goals, entries are keyed by their distance plus the straight 3-D distance to
the current goal (a lower bound of the rest, so the order is A*'s and the answer
stays exact): the search then covers little more than the ellipse round the
answer.  Once a goal's target is final the queue is keyed towards the next
goal and the search goes on from what it has settled, so a source's targets
taken in turn cost the union of their ellipses, not their sum (on a real DEM a
source's 29 targets took 2.2-3x fewer windows than 29 searches).  It loops over
windows, never over the mesh, and holds no Python objects (``nogil``).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["SearchStore", "exact_search"]

_F1 = NDArray[np.float64]
_F2 = NDArray[np.float64]
_I1 = NDArray[np.int64]
_I2 = NDArray[np.int64]
_I32 = NDArray[np.int32]
_Store = tuple[_F2, _I32, _F1, _I1]  # windows, their cold part, heap keys, heap items

_INF = np.inf
_STORE_START = 4096  # windows a fresh store has room for
_RAY_TOL = 1e-12  # relative slack of the inside-the-cone tests
_FEW_TARGETS = 8  # up to this many targets, no table over the faces is built
_STOP_EVERY = 1024  # steps between two looks at the stop flag (a power of two; ~0.1 ms)


class SearchStore:
    """The window and queue arrays of one thread's searches, reused from one to the
    next: a search of millions of windows otherwise maps, faults in and zeroes a few
    hundred megabytes afresh (on the real DEM's matrix a sixth of the CPU time).  It
    holds the memory of the largest search so far (about 90 bytes a window), so it
    lives as long as one matrix's work, not longer."""

    def __init__(self) -> None:
        self.arrays = self.fresh()

    @staticmethod
    def fresh() -> _Store:
        return (np.empty((_STORE_START, 8)), np.empty((_STORE_START, 2), dtype=np.int32),
                np.empty(_STORE_START), np.empty(_STORE_START, dtype=np.int64))

    def keep(self, grown: _Store) -> None:
        """Take a search's grown arrays for the next one."""
        self.arrays = grown


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _seg_dist(px: float, py: float, qx: float, qy: float) -> float:
    """Distance from the origin to segment PQ."""
    dx, dy = qx - px, qy - py
    l2 = dx * dx + dy * dy
    t = 0.0
    if l2 > 0.0:
        t = min(max(-(px * dx + py * dy) / l2, 0.0), 1.0)
    x, y = px + t * dx, py + t * dy
    return np.sqrt(x * x + y * y)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _ray_hit(dx: float, dy: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Where the ray from the origin along D meets segment AB: the fraction of the way
    from A to B (clamped to the segment)."""
    ca = _cross(dx, dy, ax, ay)
    cb = _cross(dx, dy, bx, by)
    den = ca - cb
    return 0.5 if den == 0.0 else min(max(ca / den, 0.0), 1.0)


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _along(ax: float, ay: float, bx: float, by: float, t: float) -> tuple[float, float]:
    """The point a fraction ``t`` of the way from A to B (B itself at 1)."""
    if t >= 1.0:
        return bx, by
    return ax + t * (bx - ax), ay + t * (by - ay)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _edge_of(faces: NDArray[np.int64], face_edges: NDArray[np.int64], g: int, u: int,
             v: int) -> int:
    for k in range(3):
        a, b = faces[g, k], faces[g, (k + 1) % 3]
        if (a == u and b == v) or (a == v and b == u):
            return face_edges[g, k]
    return -1


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _heap_push(keys: NDArray[np.float64], items: NDArray[np.int64], n: int, key: float,
               item: int) -> int:
    """Push onto a 4-ary min-heap held as two arrays (keys, items) with room for it.

    Returns the new size.  The caller keeps the arrays large enough (growing them
    between steps), so no array is returned: that keeps reference counting out
    of the hot loop.
    """
    i = n
    while i > 0:
        p = (i - 1) >> 2
        if keys[p] <= key:
            break
        keys[i] = keys[p]
        items[i] = items[p]
        i = p
    keys[i] = key
    items[i] = item
    return n + 1


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _heap_pop(keys: NDArray[np.float64], items: NDArray[np.int64], n: int
              ) -> tuple[float, int, int]:
    """Take the smallest key of the heap (``n`` > 0)."""
    key, item = keys[0], items[0]
    n -= 1
    if n > 0:
        _sift_down(keys, items, n, 0, keys[n], items[n])
    return key, item, n


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _sift_down(keys: NDArray[np.float64], items: NDArray[np.int64], n: int, i: int,
               key: float, item: int) -> None:
    """Put ``(key, item)`` in slot ``i`` of the heap's first ``n`` entries, moving the
    smallest child up while it is smaller."""
    while True:
        c = 4 * i + 1
        if c >= n:
            break
        for cc in range(c + 1, min(c + 4, n)):
            if keys[cc] < keys[c]:
                c = cc
        if keys[c] >= key:
            break
        keys[i] = keys[c]
        items[i] = items[c]
        i = c
    keys[i] = key
    items[i] = item


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _rekey(verts: _F2, win: _F2, wint: _I32, v_dist: _F1, hkeys: _F1, hitems: _I1, n: int,
           goal: _F1) -> None:
    """Key every queued entry towards a new ``goal`` and restore the heap order.

    The entries keep their distances (a window's is its pseudo-source's, final),
    only the lower bound of the rest changes, so the search goes on as an A* search
    towards the new goal from all that it has settled so far.
    """
    for i in range(n):
        item = hitems[i]
        if item < 0:
            hkeys[i] = v_dist[-item - 1] + _to_goal(verts, -item - 1, goal)
        else:
            src = wint[item, 15]
            hkeys[i] = _window_key(verts, wint[item, 12], wint[item, 13],
                                   0.0 if src < 0 else v_dist[src], win[item, 0], win[item, 1],
                                   win[item, 2], win[item, 3], win[item, 4], win[item, 5], goal)
    for top in range((n - 2) // 4, -1, -1):  # sift each parent down, the last one first
        _sift_down(hkeys, hitems, n, top, hkeys[top], hitems[top])


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _is_pivot(rim: NDArray[np.bool_], vertex_angle: NDArray[np.float64], v: int) -> bool:
    """Shortest paths may bend at ``v``: a rim vertex or a saddle (total angle above 2π)."""
    return rim[v] or vertex_angle[v] > 2.0 * np.pi + 1e-9


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _targets_in(t_ptr: NDArray[np.int64], t_face_sorted: NDArray[np.int64], g: int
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
def _across(edge_faces: NDArray[np.int64], e: int, f: int) -> int:
    """The face on the other side of edge ``e`` from face ``f`` (-1 on the rim).

    ``f`` is one of the edge's two entries, so the other is their sum less ``f``
    (no branch in the hot loop).
    """
    return edge_faces[e, 0] + edge_faces[e, 1] - f


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _fan_step(faces: NDArray[np.int64], face_edges: NDArray[np.int64],
              edge_faces: NDArray[np.int64], cur: int, v: int, x: int) -> tuple[int, int]:
    """One step round vertex ``v``: from face ``cur`` across its edge (v, x).

    Returns the next face and its third vertex (the next edge is (v, y)); -1, -1 at
    the rim.
    """
    nxt = _across(edge_faces, _edge_of(faces, face_edges, cur, v, x), cur)
    if nxt < 0:
        return -1, -1
    return nxt, faces[nxt, 0] + faces[nxt, 1] + faces[nxt, 2] - v - x


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _grow_store(win: NDArray[np.float64], cold: NDArray[np.int32], n: int, cap: int
                ) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """The window arrays with room for ``cap`` windows, the first ``n`` kept."""
    w2 = np.empty((cap, win.shape[1]))
    w2[:n] = win[:n]
    c2 = np.empty((cap, cold.shape[1]), dtype=np.int32)
    c2[:n] = cold[:n]
    return w2, c2


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _angle2(ux: float, uy: float, wx: float, wy: float) -> float:
    """Angle between two plane vectors, 0 when either is zero."""
    nu = np.sqrt(ux * ux + uy * uy)
    nw = np.sqrt(wx * wx + wy * wy)
    if nu == 0.0 or nw == 0.0:
        return 0.0
    c = (ux * wx + uy * wy) / (nu * nw)
    return np.arccos(min(max(c, -1.0), 1.0))


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _face_frame(verts: NDArray[np.float64], faces: NDArray[np.int64], f: int,
                pos: NDArray[np.float64]) -> None:
    """Lay face ``f`` in the plane: corner 0 at the origin, corner 1 on +x."""
    i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
    d01 = np.sqrt(_sq3(verts, i0, i1))
    l02 = _sq3(verts, i0, i2)
    l12 = _sq3(verts, i1, i2)
    x2 = (l02 - l12 + d01 * d01) / (2.0 * d01)
    pos[0, 0], pos[0, 1] = 0.0, 0.0
    pos[1, 0], pos[1, 1] = d01, 0.0
    pos[2, 0], pos[2, 1] = x2, np.sqrt(max(l02 - x2 * x2, 0.0))


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _sq3(verts: NDArray[np.float64], i: int, j: int) -> float:
    """Squared 3-D length of mesh edge (i, j), without temporaries."""
    dx = verts[i, 0] - verts[j, 0]
    dy = verts[i, 1] - verts[j, 1]
    dz = verts[i, 2] - verts[j, 2]
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _to_goal(verts: NDArray[np.float64], v: int, goal: NDArray[np.float64]) -> float:
    """Straight 3-D distance from vertex ``v`` to the goal: a lower bound of the rest."""
    if np.isnan(goal[0]):
        return 0.0
    dx = verts[v, 0] - goal[0]
    dy = verts[v, 1] - goal[1]
    dz = verts[v, 2] - goal[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _window_key(verts: NDArray[np.float64], a: int, b: int, sigma: float, ax: float, ay: float,
                bx: float, by: float, tl: float, tr: float, goal: NDArray[np.float64]) -> float:
    """Lower bound of any path through the window.

    Without a goal: the distance to the window's nearest point.  With one: the
    least of ``sigma + |O p| + |p goal|`` over the points ``p`` of the interval L..R
    (fractions ``tl``, ``tr`` of the way from A to B),
    the first term in the unfolded plane (pseudo-source at the origin O), the
    second in 3-D.  Turning the goal about the edge's line into the plane, onto
    the side away from O, makes both terms plane distances: the least sum is where
    the straight line from O to the turned goal crosses the edge, moved to the
    nearer end of the interval when it crosses outside (the sum is convex along
    the edge).
    """
    if np.isnan(goal[0]):
        lx, ly = _along(ax, ay, bx, by, tl)
        rx, ry = _along(ax, ay, bx, by, tr)
        return sigma + _seg_dist(lx, ly, rx, ry)
    ux, uy = bx - ax, by - ay
    ab2 = ux * ux + uy * uy
    # the origin: fraction along the edge of its foot, and its distance to the line
    c_o = -(ax * ux + ay * uy) / ab2
    d_o = abs(ax * uy - ay * ux) / np.sqrt(ab2)
    # the goal in 3-D, the same two numbers
    ex = verts[b, 0] - verts[a, 0]
    ey = verts[b, 1] - verts[a, 1]
    ez = verts[b, 2] - verts[a, 2]
    gx = goal[0] - verts[a, 0]
    gy = goal[1] - verts[a, 1]
    gz = goal[2] - verts[a, 2]
    e2 = ex * ex + ey * ey + ez * ez
    c_g = (gx * ex + gy * ey + gz * ez) / e2
    d_g = np.sqrt(max(gx * gx + gy * gy + gz * gz - c_g * c_g * e2, 0.0))
    t = c_o
    if d_o + d_g > 0.0:
        t = c_o + (c_g - c_o) * d_o / (d_o + d_g)
    t = min(max(t, tl), tr)
    px, py = ax + t * ux, ay + t * uy
    qx, qy, qz = t * ex - gx, t * ey - gy, t * ez - gz
    return sigma + np.sqrt(px * px + py * py) + np.sqrt(qx * qx + qy * qy + qz * qz)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _dominated(da: float, db: float, sigma: float, ax: float, ay: float, bx: float, by: float,
               lx: float, ly: float, rx: float, ry: float) -> bool:
    """An end vertex of the portal (distances ``da``, ``db``) reaches the whole interval
    L..R more cheaply than the window (the filter of Xin and Wang).

    Along the portal the distance from B falls exactly as fast as one moves towards
    B and the window's distance at most that fast, so B winning at L, the end
    farthest from it, means B wins everywhere; likewise A at R.
    """
    if db + np.sqrt((bx - lx) ** 2 + (by - ly) ** 2) < \
            sigma + np.sqrt(lx * lx + ly * ly) * (1.0 - 1e-12):
        return True
    return da + np.sqrt((ax - rx) ** 2 + (ay - ry) ** 2) < \
        sigma + np.sqrt(rx * rx + ry * ry) * (1.0 - 1e-12)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _add_window(win: _F2, wint: _I32, cold: _I32, hkeys: _F1, hitems: _I1, n_win: int,
                n_heap: int, a: int, b: int, e: int, into: int, parent: int, src: int,
                ax: float, ay: float, bx: float, by: float, tl: float, tr: float, key: float
                ) -> tuple[int, int]:
    """Store a window (the arrays have room) and queue it; returns the new counts.

    What propagating it reads is one 64-byte row of ``win``: the portal A, B, the
    fractions of its interval, and (as int32, through ``wint``) its portal vertices,
    the face it enters and its pseudo-source; ``cold`` holds what only the path
    needs (edge crossed, parent window).
    """
    win[n_win, 0], win[n_win, 1], win[n_win, 2], win[n_win, 3] = ax, ay, bx, by
    win[n_win, 4], win[n_win, 5] = tl, tr
    wint[n_win, 12], wint[n_win, 13], wint[n_win, 14], wint[n_win, 15] = a, b, into, src
    cold[n_win, 0], cold[n_win, 1] = e, parent
    return n_win + 1, _heap_push(hkeys, hitems, n_heap, key, n_win)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _reach_vertex(verts: _F2, goal: _F1, rim: NDArray[np.bool_], vertex_angle: _F1,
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
    if _is_pivot(rim, vertex_angle, v):
        n_heap = _heap_push(hkeys, hitems, n_heap, d + _to_goal(verts, v, goal), -v - 1)
    return n_heap


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _set_child(child: _F2, child_ab: _I2, k: int, a: int, b: int, e: int, ax: float,
               ay: float, bx: float, by: float, tl: float, tr: float) -> int:
    """Write child window ``k``: portal a-b (edge ``e``) at A, B (A on the left), its
    interval from ``tl`` to ``tr`` of the way from A to B."""
    child[k, 0], child[k, 1], child[k, 2], child[k, 3] = ax, ay, bx, by
    child[k, 4], child[k, 5] = tl, tr
    child_ab[k, 0], child_ab[k, 1], child_ab[k, 2] = a, b, e
    return k + 1


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def _face_point(t_bary: _F2, j: int, pos: _F2) -> tuple[float, float]:
    """Target ``j`` in the plane, from its barycentric coordinates and the corners ``pos``."""
    return (t_bary[j, 0] * pos[0, 0] + t_bary[j, 1] * pos[1, 0] + t_bary[j, 2] * pos[2, 0],
            t_bary[j, 0] * pos[0, 1] + t_bary[j, 1] * pos[1, 1] + t_bary[j, 2] * pos[2, 1])


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _arrival_side(faces: NDArray[np.int64], face_edges: NDArray[np.int64],
                  edge_faces: NDArray[np.int64], corner_angles: NDArray[np.float64], c: int,
                  g: int, a: int, b: int, alpha_a: float, alpha_b: float, f1: int, x1: int,
                  ang1: float) -> int:
    """Side of a window's ray into ``c`` on which the best path reaches ``c``.

    The window arrives at ``c`` inside face ``g`` through portal (a, b), at
    ``alpha_a`` from edge (c, a) and ``alpha_b`` from edge (c, b); the best path
    arrives in face ``f1`` at ``ang1`` from edge (c, x1).  Returns 0 when that
    arrival is within π round ``c`` on the side of ``a``, 1 on the side of
    ``b``, -1 otherwise.
    """
    if f1 == g:
        beta = alpha_a - ang1 if x1 == a else ang1 - alpha_b
        return 0 if beta > 0.0 else 1
    for side in range(2):
        x = a if side == 0 else b
        phi = alpha_a if side == 0 else alpha_b
        cur = g
        for _ in range(256):
            nxt, y = _fan_step(faces, face_edges, edge_faces, cur, c, x)
            if nxt < 0:
                break
            corner = 0.0
            for k in range(3):
                if faces[nxt, k] == c:
                    corner = corner_angles[nxt, k]
            if nxt == f1:
                beta = phi + ang1 if x1 == x else phi + corner - ang1
                if beta <= np.pi:
                    return side
                break
            phi += corner
            if phi >= np.pi:
                break
            cur = nxt
            x = y
    return -1


@njit(cache=True, fastmath={"contract"}, nogil=True)
def _emit_shadow(verts: _F2, faces: _I2, face_edges: _I2, edge_faces: _I2,
                 corner_angles: _F2, vertex_angle: _F1, v: int, sigma: float, g0: int, x: int,
                 alpha: float, t_ptr: _I1, t_idx: _I1, t_sorted: _I1, t_bary: _F2,
                 t_dist: _F1, t_win: _I1, t_src: _I1, v_dist: _F1, v_win: _I1, v_src: _I1,
                 v_in: _I2, v_ang: _F1, rim: NDArray[np.bool_], pos: _F2, win: _F2,
                 wint: _I32, cold: _I32, n_win: int, hkeys: _F1, hitems: _I1, n_heap: int, goal: _F1
                 ) -> tuple[int, int]:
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
        nxt, y = _fan_step(faces, face_edges, edge_faces, cur, v, x)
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
            _face_frame(verts, faces, nxt, pos)
            ox, oy = pos[kv, 0], pos[kv, 1]
            xx, xy = pos[kx, 0] - ox, pos[kx, 1] - oy
            yx, yy = pos[ky, 0] - ox, pos[ky, 1] - oy
            sgn = 1.0 if _cross(xx, xy, yx, yy) > 0.0 else -1.0
            nx = np.sqrt(xx * xx + xy * xy)
            ux, uy = xx / nx, xy / nx
            t0 = sgn * (max(lo, phi) - phi)
            t1 = sgn * (min(hi, phi1) - phi)
            d0x, d0y = ux * np.cos(t0) - uy * np.sin(t0), ux * np.sin(t0) + uy * np.cos(t0)
            d1x, d1y = ux * np.cos(t1) - uy * np.sin(t1), ux * np.sin(t1) + uy * np.cos(t1)
            t0 = _ray_hit(d0x, d0y, xx, xy, yx, yy)  # from X towards Y
            t1 = _ray_hit(d1x, d1y, xx, xy, yx, yy)
            # vertices straight along the wedge's edges, targets inside it
            for vv, ang, px, py in ((x, phi, xx, xy), (y, phi1, yx, yy)):
                if lo <= ang <= hi:
                    d = sigma + np.sqrt(px * px + py * py)
                    if d < v_dist[vv]:
                        n_heap = _reach_vertex(verts, goal, rim, vertex_angle, v_dist, v_win,
                                               v_src, v_in, v_ang, hkeys, hitems, n_heap, vv,
                                               d, -1, v, nxt, v, 0.0)
            lo_t, hi_t = _targets_in(t_ptr, t_sorted, nxt)
            for q in range(lo_t, hi_t):
                j = t_idx[q]
                qx, qy = _face_point(t_bary, j, pos)
                qx, qy = qx - ox, qy - oy
                if sgn * _cross(d0x, d0y, qx, qy) >= 0.0 and \
                        sgn * _cross(qx, qy, d1x, d1y) >= 0.0:
                    d = sigma + np.sqrt(qx * qx + qy * qy)
                    if d < t_dist[j]:
                        t_dist[j] = d
                        t_win[j] = -1
                        t_src[j] = v
            e2 = _edge_of(faces, face_edges, nxt, x, y)
            into = _across(edge_faces, e2, nxt)
            if into >= 0:
                if _cross(yx, yy, xx, xy) > 0.0:
                    ia, ib = x, y
                    ax_, ay_, bx_, by_ = xx, xy, yx, yy
                    tl, tr = t0, t1
                else:
                    ia, ib = y, x
                    ax_, ay_, bx_, by_ = yx, yy, xx, xy
                    tl, tr = 1.0 - t1, 1.0 - t0
                lx, ly = _along(ax_, ay_, bx_, by_, tl)
                rx, ry = _along(ax_, ay_, bx_, by_, tr)
                if _cross(rx, ry, lx, ly) > 0.0:
                    key = _window_key(verts, ia, ib, sigma, ax_, ay_, bx_, by_, tl, tr, goal)
                    n_win, n_heap = _add_window(win, wint, cold, hkeys, hitems, n_win, n_heap,
                                                ia, ib, e2, into, -1, v, ax_, ay_, bx_, by_,
                                                tl, tr, key)
        if phi1 >= hi:
            break
        phi = phi1
        cur = nxt
        x = y
    return n_win, n_heap


@njit(cache=True, fastmath={"contract"}, nogil=True)
def exact_search(verts: NDArray[np.float64], faces: NDArray[np.int64],
                 face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                 vertex_faces_ptr: NDArray[np.int64], vertex_faces: NDArray[np.int64],
                 vertex_angle: NDArray[np.float64], corner_angles: NDArray[np.float64],
                 rim: NDArray[np.bool_], src_faces: NDArray[np.int64],
                 src_point: NDArray[np.float64], src_vertex: int, t_face: NDArray[np.int64],
                 t_bary: NDArray[np.float64], t_vertex: NDArray[np.int64],
                 limit: float, goals: NDArray[np.float64], max_windows: int,
                 stop: NDArray[np.int8], store: _Store
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                            NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                            NDArray[np.int32], NDArray[np.int32], _Store]:
    """Exact distances from one surface point to target points (and vertices).

    Parameters
    ----------
    vertex_angle, corner_angles, rim : from :class:`planner.terrain.topology.MeshTopology`;
        saddles (total angle above 2π) and rim vertices become pseudo-sources
    src_faces : the faces holding the source (one, the two of its edge, or its
        vertex's fan); src_point : (3,) the source; src_vertex : its vertex or -1
    t_face, t_bary : (T,) faces and (T, 3) barycentric coordinates of the targets
    t_vertex : (T,) the vertex a target sits on, or -1
    limit : drop every window and vertex whose lower bound is beyond this
    goals : (G, 3) with G = 0, entries are taken in distance order (Dijkstra's);
        otherwise G is T and entries are keyed towards ``goals[0]`` (an A* order:
        the distance plus the straight 3-D distance to it), then, once target 0 is
        final, towards ``goals[1]``, and so on: each target in turn (see _rekey)
    max_windows : give up (every target distance nan, but those of the goals passed)
        past this many windows, which bounds the memory of one search (about 90 bytes
        a window; below 2**31)
    stop : (1,) int8, a :class:`planner.cancel.CancelToken`'s flag: read every
        ``_STOP_EVERY`` steps; once it is non-zero the search gives up like past
        ``max_windows`` and the caller asks the token why
    store : the window and queue arrays to start from (:class:`SearchStore`); the
        search grows them as it needs and returns them, for the next search

    Returns
    -------
    t_dist : (T,) exact distances, inf where not reached
    v_dist : (N,) vertex distances (exact where below every target's)
    t_win, v_win : the window that reached each target / vertex (-1: straight
        from the pseudo-source inside one face)
    t_src, v_src : the pseudo-source each target / vertex was reached from (-1: the
        source point)
    win_edge, win_parent : (W,) int32, edge crossed by each window, and the window it
        came from (-1 at a pseudo-source): views of the store, valid until its next search
    store : the arrays, grown
    """
    n_v = verts.shape[0]
    n_t = t_face.shape[0]
    if goals.shape[0] != 0 and goals.shape[0] != n_t:
        raise ValueError("goals: none, or one for each target")
    v_dist = np.full(n_v, _INF)
    v_win = np.full(n_v, -1, dtype=np.int64)
    v_src = np.full(n_v, -1, dtype=np.int64)
    t_dist = np.full(n_t, _INF)
    t_win = np.full(n_t, -1, dtype=np.int64)
    t_src = np.full(n_t, -1, dtype=np.int64)
    # targets sorted by face, and for many targets a table of where each face's targets
    # start in that order
    t_idx = np.argsort(t_face, kind="mergesort")
    t_sorted = t_face[t_idx]
    t_ptr = np.zeros(0 if n_t <= _FEW_TARGETS else faces.shape[0] + 1, dtype=np.int64)
    if n_t > _FEW_TARGETS:
        for j in range(n_t):
            t_ptr[t_face[j] + 1] += 1
        for f in range(faces.shape[0]):
            t_ptr[f + 1] += t_ptr[f]

    # per window: A, B (portal, A on the left), the interval's fractions of AB, and as
    # int32 the portal vertices a, b, the face entered and the pseudo-source (see
    # _add_window); its distance is the pseudo-source's, whose distance is final
    win, cold, hkeys, hitems = store  # cold: edge crossed, parent window
    wint = win.view(np.int32)
    v_in = np.full((n_v, 2), -1, dtype=np.int64)  # arrival face, reference neighbour
    v_ang = np.zeros(n_v)  # arrival direction: angle from the reference neighbour
    emitted = np.zeros(n_v, dtype=np.bool_)  # pivots that have been pseudo-sources
    n_goals = goals.shape[0]
    at_goal = 0
    goal = goals[0] if n_goals > 0 else np.full(3, np.nan)
    n_win = 0
    n_heap = 0
    pos = np.empty((3, 2))
    child = np.empty((2, 6))  # A, B, the interval's fractions
    child_ab = np.empty((2, 3), dtype=np.int64)

    # pseudo-source queue entries: item >= 0 is a window, item < 0 is vertex -item - 1
    # the source itself is emitted first, as pseudo-source id -1
    ps = -1
    sigma = 0.0
    init = src_faces
    # room for what one step can add: a fan of windows and twice as many vertex entries
    fan = 0
    for v in range(n_v):
        fan = max(fan, vertex_faces_ptr[v + 1] - vertex_faces_ptr[v])
    margin = 4 * fan + 16
    for step in range(2 ** 62):
        if n_win + margin > win.shape[0]:
            win, cold = _grow_store(win, cold, n_win, max(2 * win.shape[0], n_win + margin))
            wint = win.view(np.int32)
        if n_heap + margin > hkeys.shape[0]:
            room = max(2 * hkeys.shape[0], n_heap + margin)
            grown_keys = np.empty(room)
            grown_keys[:n_heap] = hkeys[:n_heap]
            hkeys = grown_keys
            grown_items = np.empty(room, dtype=np.int64)
            grown_items[:n_heap] = hitems[:n_heap]
            hitems = grown_items
        if n_win > max_windows or ((step & _STOP_EVERY - 1) == 0 and stop[0] != 0):
            t_dist[at_goal:] = np.nan  # gave up: the caller falls back or stops
            break
        # ---------------------------------------------------------- emit
        if step == 0:
            ps = src_vertex
            sigma = 0.0
            if src_vertex >= 0:
                v_dist[src_vertex] = 0.0
            init = src_faces
        else:
            if n_heap == 0:
                break
            key, item, n_heap = _heap_pop(hkeys, hitems, n_heap)
            if key > limit:
                break
            if n_goals > 0:
                # the goal's target is final once no remaining entry can improve it:
                # then key the queue towards the next goal
                dj = t_dist[at_goal]
                if t_vertex[at_goal] >= 0:
                    dj = min(dj, v_dist[t_vertex[at_goal]])
                if dj <= key:
                    at_goal += 1
                    if at_goal == n_goals:
                        break
                    goal = goals[at_goal]
                    n_heap = _heap_push(hkeys, hitems, n_heap, key, item)
                    _rekey(verts, win, wint, v_dist, hkeys, hitems, n_heap, goal)
                    continue
            elif n_t > 0:
                # stop once no remaining entry can improve any target
                done = True
                for j in range(n_t):
                    dj = t_dist[j]
                    if t_vertex[j] >= 0:
                        dj = min(dj, v_dist[t_vertex[j]])
                    if dj > key:
                        done = False
                        break
                if done:
                    break
            if item < 0:
                v = -item - 1
                if emitted[v]:
                    continue  # stale: a pivot is emitted once, at its final distance
                emitted[v] = True
                ps = v
                sigma = v_dist[v]
                init = vertex_faces[vertex_faces_ptr[v]:vertex_faces_ptr[v + 1]]
                if not rim[v] and v_in[v, 0] >= 0:
                    n_win, n_heap = _emit_shadow(
                        verts, faces, face_edges, edge_faces, corner_angles, vertex_angle, v,
                        sigma, v_in[v, 0], v_in[v, 1], v_ang[v], t_ptr, t_idx, t_sorted, t_bary,
                        t_dist, t_win, t_src, v_dist, v_win, v_src, v_in, v_ang, rim, pos,
                        win, wint, cold, n_win, hkeys, hitems, n_heap, goal)
                    continue
            else:
                ps = -2  # a window: propagate it below
        if ps >= -1:
            for f in init:
                _face_frame(verts, faces, f, pos)
                at = -1
                if ps >= 0:
                    for k in range(3):
                        if faces[f, k] == ps:
                            at = k
                    sx, sy = pos[at, 0], pos[at, 1]
                else:
                    p0 = verts[faces[f, 0]]
                    e1 = verts[faces[f, 1]] - p0
                    e2 = verts[faces[f, 2]] - p0
                    r = src_point - p0
                    a11, a12, a22 = np.dot(e1, e1), np.dot(e1, e2), np.dot(e2, e2)
                    b1, b2 = np.dot(r, e1), np.dot(r, e2)
                    det = a11 * a22 - a12 * a12
                    u = (b1 * a22 - b2 * a12) / det
                    w = (a11 * b2 - a12 * b1) / det
                    sx = u * pos[1, 0] + w * pos[2, 0]
                    sy = u * pos[1, 1] + w * pos[2, 1]
                for k in range(3):
                    pos[k, 0] -= sx
                    pos[k, 1] -= sy
                scale = max(abs(pos[1, 0]), 1e-300)
                for k in range(3):
                    if k == at:
                        continue
                    v = faces[f, k]
                    d = sigma + np.sqrt(pos[k, 0] ** 2 + pos[k, 1] ** 2)
                    if d < v_dist[v]:
                        k3 = at if at >= 0 else (k + 1) % 3
                        ang = _angle2(pos[k3, 0] - pos[k, 0], pos[k3, 1] - pos[k, 1],
                                      -pos[k, 0], -pos[k, 1])
                        n_heap = _reach_vertex(verts, goal, rim, vertex_angle, v_dist, v_win,
                                               v_src, v_in, v_ang, hkeys, hitems, n_heap, v, d,
                                               -1, ps, f, faces[f, k3], ang)
                lo_t, hi_t = _targets_in(t_ptr, t_sorted, f)
                for q in range(lo_t, hi_t):
                    j = t_idx[q]
                    qx, qy = _face_point(t_bary, j, pos)
                    d = sigma + np.sqrt(qx * qx + qy * qy)
                    if d < t_dist[j]:
                        t_dist[j] = d
                        t_win[j] = -1
                        t_src[j] = ps
                for k in range(3):
                    k2 = (k + 1) % 3
                    if k == at or k2 == at:
                        continue
                    xx, xy, yx, yy = pos[k, 0], pos[k, 1], pos[k2, 0], pos[k2, 1]
                    if _seg_dist(xx, xy, yx, yy) <= 1e-12 * scale:
                        continue
                    ia, ib = faces[f, k], faces[f, k2]
                    if _cross(yx, yy, xx, xy) < 0.0:
                        xx, xy, yx, yy = yx, yy, xx, xy
                        ia, ib = ib, ia
                    e = face_edges[f, k]
                    g = _across(edge_faces, e, f)
                    if g < 0:
                        continue
                    key = _window_key(verts, ia, ib, sigma, xx, xy, yx, yy, 0.0, 1.0, goal)
                    n_win, n_heap = _add_window(win, wint, cold, hkeys, hitems, n_win, n_heap,
                                                ia, ib, e, g, -1, ps, xx, xy, yx, yy, 0.0, 1.0,
                                                key)
            continue

        # ------------------------------------------------------ propagate
        w = item
        a, b, g, w_src = wint[w, 12], wint[w, 13], wint[w, 14], wint[w, 15]
        sigma = 0.0 if w_src < 0 else v_dist[w_src]
        ax, ay, bx, by = win[w, 0], win[w, 1], win[w, 2], win[w, 3]
        lx, ly = _along(ax, ay, bx, by, win[w, 4])
        rx, ry = _along(ax, ay, bx, by, win[w, 5])
        # filter again: the end vertices may have come nearer since it was queued
        if _dominated(v_dist[a], v_dist[b], sigma, ax, ay, bx, by, lx, ly, rx, ry):
            continue
        f0, f1, f2 = faces[g, 0], faces[g, 1], faces[g, 2]
        c = f0 + f1 + f2 - a - b
        # the edges (a, c) and (c, b) of face g: face_edges[g, k] joins corners k, k + 1,
        # so the edge opposite corner m is face_edges[g, (m + 1) % 3]
        ka = (f1 == a) + 2 * (f2 == a)
        kb = (f1 == b) + 2 * (f2 == b)
        e_ac = face_edges[g, (kb + 1) % 3]
        e_cb = face_edges[g, (ka + 1) % 3]
        la2 = _sq3(verts, c, a)
        lb2 = _sq3(verts, c, b)
        ex, ey = bx - ax, by - ay
        dd = np.sqrt(ex * ex + ey * ey)
        ex, ey = ex / dd, ey / dd
        along = (la2 - lb2 + dd * dd) / (2.0 * dd)
        h = np.sqrt(max(la2 - along * along, 0.0))
        cx = ax + along * ex - h * ey
        cy = ay + along * ey + h * ex
        # inside the cone up to rounding: a vertex exactly on a ray (a flat
        # regular grid) must not slip between the two cones that share the ray
        cc = np.sqrt(cx * cx + cy * cy)
        cr = _cross(rx, ry, cx, cy) + _RAY_TOL * np.sqrt(rx * rx + ry * ry) * cc
        cl = _cross(cx, cy, lx, ly) + _RAY_TOL * np.sqrt(lx * lx + ly * ly) * cc
        lo_t, hi_t = _targets_in(t_ptr, t_sorted, g)
        if hi_t > lo_t:
            for kk in range(3):
                v = faces[g, kk]
                if v == a:
                    pos[kk, 0], pos[kk, 1] = ax, ay
                elif v == b:
                    pos[kk, 0], pos[kk, 1] = bx, by
                else:
                    pos[kk, 0], pos[kk, 1] = cx, cy
            for q in range(lo_t, hi_t):
                j = t_idx[q]
                qx, qy = _face_point(t_bary, j, pos)
                qq = _RAY_TOL * np.sqrt(qx * qx + qy * qy)
                if _cross(rx, ry, qx, qy) >= -qq * np.sqrt(rx * rx + ry * ry) and \
                        _cross(qx, qy, lx, ly) >= -qq * np.sqrt(lx * lx + ly * ly):
                    d = sigma + np.sqrt(qx * qx + qy * qy)
                    if d < t_dist[j]:
                        t_dist[j] = d
                        t_win[j] = w
                        t_src[j] = w_src
        n_child = 0
        if cr >= 0.0 and cl >= 0.0:
            d = sigma + np.sqrt(cx * cx + cy * cy)
            if d < v_dist[c]:
                n_heap = _reach_vertex(verts, goal, rim, vertex_angle, v_dist, v_win, v_src,
                                       v_in, v_ang, hkeys, hitems, n_heap, c, d, w, w_src, g, a,
                                       _angle2(ax - cx, ay - cy, -cx, -cy))
            # one angle, one split (Chen and Han): a window reaching c later than
            # the best path keeps only the child away from that path's arrival
            drop = -1
            if d > v_dist[c] * (1.0 + 1e-12) and v_in[c, 0] >= 0:
                drop = _arrival_side(faces, face_edges, edge_faces, corner_angles, c, g, a, b,
                                     _angle2(ax - cx, ay - cy, -cx, -cy),
                                     _angle2(bx - cx, by - cy, -cx, -cy),
                                     v_in[c, 0], v_in[c, 1], v_ang[c])
            if drop != 0:  # the left child, on edge (a, c): from the left ray to c
                n_child = _set_child(child, child_ab, n_child, a, c, e_ac, ax, ay, cx, cy,
                                     _ray_hit(lx, ly, ax, ay, cx, cy), 1.0)
            if drop != 1:  # the right child, on edge (c, b): from c to the right ray
                n_child = _set_child(child, child_ab, n_child, c, b, e_cb, cx, cy, bx, by,
                                     0.0, _ray_hit(rx, ry, cx, cy, bx, by))
        elif cr < 0.0:  # c right of the cone: all of it crosses edge (a, c)
            n_child = _set_child(child, child_ab, 0, a, c, e_ac, ax, ay, cx, cy,
                                 _ray_hit(lx, ly, ax, ay, cx, cy),
                                 _ray_hit(rx, ry, ax, ay, cx, cy))
        else:  # c left of the cone: all of it crosses edge (c, b)
            n_child = _set_child(child, child_ab, 0, c, b, e_cb, cx, cy, bx, by,
                                 _ray_hit(lx, ly, cx, cy, bx, by),
                                 _ray_hit(rx, ry, cx, cy, bx, by))
        for s in range(n_child):
            c_ax, c_ay, c_bx, c_by = child[s, 0], child[s, 1], child[s, 2], child[s, 3]
            ctl, ctr = child[s, 4], child[s, 5]
            clx, cly = _along(c_ax, c_ay, c_bx, c_by, ctl)
            crx, cry = _along(c_ax, c_ay, c_bx, c_by, ctr)
            if _cross(crx, cry, clx, cly) <= 0.0:
                continue  # an empty cone
            ca, cb, e = child_ab[s, 0], child_ab[s, 1], child_ab[s, 2]
            g2 = _across(edge_faces, e, g)
            if g2 < 0:
                continue  # the rim
            if _dominated(v_dist[ca], v_dist[cb], sigma, c_ax, c_ay, c_bx, c_by, clx, cly,
                          crx, cry):
                continue
            key = _window_key(verts, ca, cb, sigma, c_ax, c_ay, c_bx, c_by, ctl, ctr, goal)
            if key > limit:
                continue
            n_win, n_heap = _add_window(win, wint, cold, hkeys, hitems, n_win, n_heap, ca, cb,
                                        e, g2, w, w_src, c_ax, c_ay, c_bx, c_by, ctl, ctr, key)
    return (t_dist, v_dist, t_win, t_src, v_win, v_src, cold[:n_win, 0], cold[:n_win, 1],
            (win, cold, hkeys, hitems))
