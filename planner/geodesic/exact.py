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
reaches a vertex later than the best path, when that path comes in through the
same face, keeps only its child away from that path (Chen and Han's "one angle,
one split", 1990); flat vertices emit nothing.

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

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.geodesic.alt import Landmarks, goal_bounds
from planner.geodesic.ends import End
from planner.geodesic.heap import heap_pop, heap_push
from planner.geodesic.pivots import (
    across,
    arrival_side,
    emit_shadow,
    face_frame,
    face_point,
    reach_vertex,
    set_child,
    sq3,
    targets_in,
)
from planner.geodesic.planar import angle2, cross2, point_along, ray_hit, seg_dist
from planner.geodesic.windows import (
    COLD_EDGE,
    COLD_PARENT,
    WIN_A,
    WIN_B,
    WIN_FACE,
    WIN_SRC,
    SearchStore,
    Store,
    add_window,
    dominated,
    grow_store,
    rekey,
    window_key,
)
from planner.terrain.topology import MeshTopology

__all__ = ["NO_GOALS", "SearchResult", "SearchStore", "exact_search", "run_exact_search"]

_F1 = NDArray[np.float64]
_F2 = NDArray[np.float64]
_I1 = NDArray[np.int64]
_I2 = NDArray[np.int64]
_I32 = NDArray[np.int32]

_INF = np.inf
_RAY_TOL = 1e-12  # relative slack of the inside-the-cone tests
_FLAT_TOL = 1e-12  # relative to the face: an edge this near the source emits no window
_LATER_TOL = 1e-12  # relative: a window this much later at a vertex than its best is later
_FEW_TARGETS = 8  # up to this many targets, no table over the faces is built
_STOP_EVERY = 1024  # steps between two looks at the stop flag (a power of two; ~0.1 ms)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def exact_search(verts: NDArray[np.float64], faces: NDArray[np.int64],
                 face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                 vertex_faces_ptr: NDArray[np.int64], vertex_faces: NDArray[np.int64],
                 vertex_angle: NDArray[np.float64], corner_angles: NDArray[np.float64],
                 rim: NDArray[np.bool_], src_faces: NDArray[np.int64],
                 src_point: NDArray[np.float64], src_vertex: int, t_face: NDArray[np.int64],
                 t_bary: NDArray[np.float64], t_vertex: NDArray[np.int64],
                 limit: float, goals: NDArray[np.float64], max_windows: int,
                 stop: NDArray[np.int8], store: Store, lm: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                            NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                            NDArray[np.int32], NDArray[np.int32], Store, NDArray[np.int64]]:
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
        final, towards ``goals[1]``, and so on: each target in turn (see rekey)
    max_windows : give up (every target distance nan, but those of the goals passed)
        past this many windows, which bounds the memory of one search (about 90 bytes
        a window; below 2**31)
    stop : (1,) int8, a :class:`planner.cancel.CancelToken`'s flag: read every
        ``_STOP_EVERY`` steps; once it is non-zero the search gives up like past
        ``max_windows`` and the caller asks the token why
    store : the window and queue arrays to start from (:class:`SearchStore`); the
        search grows them as it needs and returns them, for the next search
    lm : (N, K) exact distances from K landmark vertices (inf where one does not
        reach), or (N, 0): with goals, the key's bound of the rest is the greater of
        the straight 3-D distance and the landmarks' bound (:mod:`planner.geodesic.alt`)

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
    counts : (4,) int64: entries taken from the queue, those that were vertices, windows
        the filter dropped when taken, entries keyed again towards a next goal
        (:data:`planner.geodesic.windows.SEARCH_COUNTS`)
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
    # add_window); its distance is the pseudo-source's, whose distance is final
    win, cold, hkeys, hitems = store  # cold: edge crossed, parent window
    wint = win.view(np.int32)
    v_in = np.full((n_v, 2), -1, dtype=np.int64)  # arrival face, reference neighbour
    v_ang = np.zeros(n_v)  # arrival direction: angle from the reference neighbour
    emitted = np.zeros(n_v, dtype=np.bool_)  # pivots that have been pseudo-sources
    n_goals = goals.shape[0]
    at_goal = 0
    goal = goals[0] if n_goals > 0 else np.full(3, np.nan)
    # each goal's bounds of its landmark distances; glm: the current goal's
    n_lm = lm.shape[1]
    if n_lm > 0 and lm.shape[0] != n_v:
        raise ValueError("landmarks: one row for each vertex")
    goal_lm = np.empty((max(n_goals, 1), n_lm, 2))
    goal_lm[0, :, 0], goal_lm[0, :, 1] = -np.inf, np.inf  # no bound
    for j in range(n_goals if n_lm > 0 else 0):
        goal_bounds(verts, faces, lm, t_face[j], t_bary[j], t_vertex[j], goals[j], goal_lm[j])
    glm = goal_lm[0]
    n_win = 0
    n_heap = 0
    counts = np.zeros(4, dtype=np.int64)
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
            win, cold = grow_store(win, cold, n_win, max(2 * win.shape[0], n_win + margin))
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
            key, item, n_heap = heap_pop(hkeys, hitems, n_heap)
            counts[0] += 1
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
                    glm = goal_lm[at_goal]
                    n_heap = heap_push(hkeys, hitems, n_heap, key, item)
                    counts[3] += n_heap
                    rekey(verts, win, wint, v_dist, hkeys, hitems, n_heap, goal, lm, glm)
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
                counts[1] += 1
                v = -item - 1
                if emitted[v]:
                    continue  # stale: a pivot is emitted once, at its final distance
                emitted[v] = True
                ps = v
                sigma = v_dist[v]
                init = vertex_faces[vertex_faces_ptr[v]:vertex_faces_ptr[v + 1]]
                if not rim[v] and v_in[v, 0] >= 0:
                    n_win, n_heap = emit_shadow(
                        verts, faces, face_edges, edge_faces, corner_angles, vertex_angle, v,
                        sigma, v_in[v, 0], v_in[v, 1], v_ang[v], t_ptr, t_idx, t_sorted, t_bary,
                        t_dist, t_win, t_src, v_dist, v_win, v_src, v_in, v_ang, rim, pos,
                        win, wint, cold, n_win, hkeys, hitems, n_heap, goal, lm, glm)
                    continue
            else:
                ps = -2  # a window: propagate it below
        if ps >= -1:
            for f in init:
                face_frame(verts, faces, f, pos)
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
                        ang = angle2(pos[k3, 0] - pos[k, 0], pos[k3, 1] - pos[k, 1],
                                      -pos[k, 0], -pos[k, 1])
                        n_heap = reach_vertex(verts, goal, lm, glm, rim, vertex_angle, v_dist,
                                               v_win, v_src, v_in, v_ang, hkeys, hitems, n_heap,
                                               v, d, -1, ps, f, faces[f, k3], ang)
                lo_t, hi_t = targets_in(t_ptr, t_sorted, f)
                for q in range(lo_t, hi_t):
                    j = t_idx[q]
                    qx, qy = face_point(t_bary, j, pos)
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
                    if seg_dist(xx, xy, yx, yy) <= _FLAT_TOL * scale:
                        continue
                    ia, ib = faces[f, k], faces[f, k2]
                    if cross2(yx, yy, xx, xy) < 0.0:
                        xx, xy, yx, yy = yx, yy, xx, xy
                        ia, ib = ib, ia
                    e = face_edges[f, k]
                    g = across(edge_faces, e, f)
                    if g < 0:
                        continue
                    key = window_key(verts, ia, ib, sigma, xx, xy, yx, yy, 0.0, 1.0, goal,
                                     lm, glm)
                    n_win, n_heap = add_window(win, wint, cold, hkeys, hitems, n_win, n_heap,
                                                ia, ib, e, g, -1, ps, xx, xy, yx, yy, 0.0, 1.0,
                                                key)
            continue

        # ------------------------------------------------------ propagate
        w = item
        a, b, g, w_src = wint[w, WIN_A], wint[w, WIN_B], wint[w, WIN_FACE], wint[w, WIN_SRC]
        sigma = 0.0 if w_src < 0 else v_dist[w_src]
        ax, ay, bx, by = win[w, 0], win[w, 1], win[w, 2], win[w, 3]
        lx, ly = point_along(ax, ay, bx, by, win[w, 4])
        rx, ry = point_along(ax, ay, bx, by, win[w, 5])
        # filter again: the end vertices may have come nearer since it was queued
        if dominated(v_dist[a], v_dist[b], sigma, ax, ay, bx, by, lx, ly, rx, ry):
            counts[2] += 1
            continue
        f0, f1, f2 = faces[g, 0], faces[g, 1], faces[g, 2]
        c = f0 + f1 + f2 - a - b
        # the edges (a, c) and (c, b) of face g: face_edges[g, k] joins corners k, k + 1,
        # so the edge opposite corner m is face_edges[g, (m + 1) % 3]
        ka = (f1 == a) + 2 * (f2 == a)
        kb = (f1 == b) + 2 * (f2 == b)
        e_ac = face_edges[g, (kb + 1) % 3]
        e_cb = face_edges[g, (ka + 1) % 3]
        la2 = sq3(verts, c, a)
        lb2 = sq3(verts, c, b)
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
        cr = cross2(rx, ry, cx, cy) + _RAY_TOL * np.sqrt(rx * rx + ry * ry) * cc
        cl = cross2(cx, cy, lx, ly) + _RAY_TOL * np.sqrt(lx * lx + ly * ly) * cc
        lo_t, hi_t = targets_in(t_ptr, t_sorted, g)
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
                qx, qy = face_point(t_bary, j, pos)
                qq = _RAY_TOL * np.sqrt(qx * qx + qy * qy)
                if cross2(rx, ry, qx, qy) >= -qq * np.sqrt(rx * rx + ry * ry) and \
                        cross2(qx, qy, lx, ly) >= -qq * np.sqrt(lx * lx + ly * ly):
                    d = sigma + np.sqrt(qx * qx + qy * qy)
                    if d < t_dist[j]:
                        t_dist[j] = d
                        t_win[j] = w
                        t_src[j] = w_src
        n_child = 0
        if cr >= 0.0 and cl >= 0.0:
            d = sigma + np.sqrt(cx * cx + cy * cy)
            if d < v_dist[c]:
                n_heap = reach_vertex(verts, goal, lm, glm, rim, vertex_angle, v_dist, v_win,
                                       v_src, v_in, v_ang, hkeys, hitems, n_heap, c, d, w, w_src,
                                       g, a, angle2(ax - cx, ay - cy, -cx, -cy))
            # one angle, one split (Chen and Han): a window reaching c later than
            # the best path keeps only the child away from that path's arrival
            # when the path arrives inside this face (see arrival_side)
            drop = -1
            if d > v_dist[c] * (1.0 + _LATER_TOL) and v_in[c, 0] >= 0:
                drop = arrival_side(faces, face_edges, edge_faces, corner_angles, c, g, a, b,
                                     angle2(ax - cx, ay - cy, -cx, -cy),
                                     angle2(bx - cx, by - cy, -cx, -cy),
                                     v_in[c, 0], v_in[c, 1], v_ang[c])
            if drop != 0:  # the left child, on edge (a, c): from the left ray to c
                n_child = set_child(child, child_ab, n_child, a, c, e_ac, ax, ay, cx, cy,
                                     ray_hit(lx, ly, ax, ay, cx, cy), 1.0)
            if drop != 1:  # the right child, on edge (c, b): from c to the right ray
                n_child = set_child(child, child_ab, n_child, c, b, e_cb, cx, cy, bx, by,
                                     0.0, ray_hit(rx, ry, cx, cy, bx, by))
        elif cr < 0.0:  # c right of the cone: all of it crosses edge (a, c)
            n_child = set_child(child, child_ab, 0, a, c, e_ac, ax, ay, cx, cy,
                                 ray_hit(lx, ly, ax, ay, cx, cy),
                                 ray_hit(rx, ry, ax, ay, cx, cy))
        else:  # c left of the cone: all of it crosses edge (c, b)
            n_child = set_child(child, child_ab, 0, c, b, e_cb, cx, cy, bx, by,
                                 ray_hit(lx, ly, cx, cy, bx, by),
                                 ray_hit(rx, ry, cx, cy, bx, by))
        for s in range(n_child):
            c_ax, c_ay, c_bx, c_by = child[s, 0], child[s, 1], child[s, 2], child[s, 3]
            ctl, ctr = child[s, 4], child[s, 5]
            clx, cly = point_along(c_ax, c_ay, c_bx, c_by, ctl)
            crx, cry = point_along(c_ax, c_ay, c_bx, c_by, ctr)
            if cross2(crx, cry, clx, cly) <= 0.0:
                continue  # an empty cone
            ca, cb, e = child_ab[s, 0], child_ab[s, 1], child_ab[s, 2]
            g2 = across(edge_faces, e, g)
            if g2 < 0:
                continue  # the rim
            if dominated(v_dist[ca], v_dist[cb], sigma, c_ax, c_ay, c_bx, c_by, clx, cly,
                          crx, cry):
                continue
            key = window_key(verts, ca, cb, sigma, c_ax, c_ay, c_bx, c_by, ctl, ctr, goal, lm,
                             glm)
            if key > limit:
                continue
            n_win, n_heap = add_window(win, wint, cold, hkeys, hitems, n_win, n_heap, ca, cb,
                                        e, g2, w, w_src, c_ax, c_ay, c_bx, c_by, ctl, ctr, key)
    return (t_dist, v_dist, t_win, t_src, v_win, v_src, cold[:n_win, COLD_EDGE],
            cold[:n_win, COLD_PARENT], (win, cold, hkeys, hitems), counts)


NO_GOALS = np.empty((0, 3))  # goals of a search in distance order (Dijkstra's)
_NO_LANDMARKS = np.empty((0, 0))  # sliced to (N, 0) by the kernel: no landmark bounds


class SearchResult(NamedTuple):
    """What one exact search found (see :func:`exact_search`'s Returns).

    Attributes
    ----------
    t_dist : (T,) ndarray of float
        Exact target distances, inf where not reached, nan where the search gave up.
    v_dist : (N,) ndarray of float
        Vertex distances (exact where below every target's).
    t_win, v_win : ndarray of int
        The window that reached each target / vertex (-1: straight from the
        pseudo-source inside one face).
    t_src, v_src : ndarray of int
        The pseudo-source each target / vertex was reached from (-1: the source).
    win_edge, win_parent : (W,) ndarray of int32
        Edge crossed by each window and the window it came from: views of the store,
        valid until its next search.
    """

    t_dist: NDArray[np.float64]
    v_dist: NDArray[np.float64]
    t_win: NDArray[np.int64]
    t_src: NDArray[np.int64]
    v_win: NDArray[np.int64]
    v_src: NDArray[np.int64]
    win_edge: NDArray[np.int32]
    win_parent: NDArray[np.int32]


def run_exact_search(topology: MeshTopology, source: End, point: NDArray[np.float64],
                     t_face: NDArray[np.int64], t_bary: NDArray[np.float64],
                     t_vertex: NDArray[np.int64], *, goals: NDArray[np.float64],
                     max_windows: int, stop: NDArray[np.int8],
                     store: SearchStore | None = None, limit: float = np.inf,
                     landmarks: Landmarks | None = None) -> SearchResult:
    """One exact search on ``topology`` from ``point`` (entering as ``source``).

    Parameters
    ----------
    topology : MeshTopology
        The passable surface.
    source : End
        How the source enters the search: the faces holding it and its vertex.
    point : (3,) ndarray of float
        The source.
    t_face, t_bary, t_vertex : ndarray
        The targets' faces (T,), barycentric coordinates (T, 3) and vertices (T,).
    goals : (G, 3) ndarray of float
        :data:`NO_GOALS` for distance order, else one per target (A* in turn).
    max_windows : int
        Give up past this many windows.
    stop : (1,) ndarray of int8
        A cancel token's flag.
    store : SearchStore, optional
        The calling thread's arrays, reused and kept grown; a fresh set without.
    limit : float
        Drop every window and vertex whose lower bound is beyond this.
    landmarks : Landmarks, optional
        Exact distances from a few vertices (:mod:`planner.geodesic.landmarks`): with
        goals, a bound of the rest tighter than the chord where the surface strays.

    Returns
    -------
    SearchResult
    """
    t = topology
    res = exact_search(t.vertices, t.faces, t.face_edges, t.edge_faces, t.vertex_faces_ptr,
                       t.vertex_faces, t.vertex_angle, t.corner_angles, t.rim_vertex,
                       source.faces, point, source.vertex, t_face, t_bary, t_vertex, limit,
                       goals, max_windows, stop,
                       SearchStore.fresh() if store is None else store.arrays,
                       _NO_LANDMARKS if landmarks is None else landmarks.distances)
    if store is not None:
        store.keep(res[8], res[9], len(res[6]))
    return SearchResult(*res[:8])
