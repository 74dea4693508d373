"""The windows of the exact search: their storage, their queue keys and the filter.

A window is one 64-byte row of a float64 array ``win`` (:data:`WINDOW_COLUMNS`): the
portal A, B in the unfolding (``win[w, 0:4]``), the fractions of its interval along
AB (``win[w, 4:6]``) and, read as int32 through ``wint = win.view(np.int32)``, its
portal vertices, the face it enters and its pseudo-source (``wint[w, WIN_A]`` ...
``wint[w, WIN_SRC]``).  ``cold`` holds what only the path needs: the edge crossed and
the parent window (``cold[w, COLD_EDGE]``, ``cold[w, COLD_PARENT]``).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.geodesic.alt import interval_bound, vertex_bound
from planner.geodesic.heap import heap_push, sift_down
from planner.geodesic.planar import point_along, seg_dist

__all__ = ["COLD_EDGE", "COLD_PARENT", "DOMINANCE_TOL", "ROOM_FACTOR", "ROOM_PER_VERTEX",
           "SEARCH_COUNTS", "STORE_START",
           "WINDOW_COLUMNS", "WIN_A", "WIN_B", "WIN_FACE", "WIN_SRC", "SearchStore", "Store",
           "add_window", "dominated", "grow_store", "rekey", "to_goal", "window_key"]

_F1 = NDArray[np.float64]
_F2 = NDArray[np.float64]
_I1 = NDArray[np.int64]
_I32 = NDArray[np.int32]
Store = tuple[_F2, _I32, _F1, _I1]  # windows, their cold part, heap keys, heap items

WINDOW_COLUMNS = 8  # float64 columns of a window row (64 bytes)
# int32 columns of a window row (its float64 columns 6 and 7, read through the view)
WIN_A = 12  # portal vertex A
WIN_B = 13  # portal vertex B
WIN_FACE = 14  # the face the window enters
WIN_SRC = 15  # its pseudo-source vertex (-1: the source point)
COLD_EDGE = 0  # the edge the window crosses
COLD_PARENT = 1  # the window it came from (-1 at a pseudo-source)

# what a search counts (exact_search's counts): entries taken from the queue, those that
# were vertices, windows the filter dropped when taken, entries keyed again
SEARCH_COUNTS = ("taken", "vertices taken", "dropped when taken", "keyed again")
STORE_START = 4096  # windows a fresh store has room for
ROOM_FACTOR = 2.0  # a lone search's store: room for this many times its expected windows
ROOM_PER_VERTEX = 16  # ... but for at most this many windows a vertex
DOMINANCE_TOL = 1e-12  # relative margin by which a vertex must beat a window to drop it


class SearchStore:
    """The window and queue arrays of one thread's searches, reused from one to the
    next: a search of millions of windows otherwise maps, faults in and zeroes a few
    hundred megabytes afresh (on the real DEM's matrix a sixth of the CPU time).  It
    holds the memory of the largest search so far (about 90 bytes a window), so it
    lives as long as one matrix's work, not longer.

    ``room``: windows (and queue entries) it has room for from the start.  A search that
    outgrows its arrays copies them into twice the room, which for a moment holds both
    (a 2M-window route peaked at 138 bytes a window that way); room reserved up front is
    only address space until a search writes to it, so a caller that expects a big search
    reserves generously."""

    def __init__(self, room: int = STORE_START) -> None:
        self.arrays = self.fresh(room)
        # what its searches did, summed (SEARCH_COUNTS, then the windows they made)
        self.counts = np.zeros(len(SEARCH_COUNTS) + 1, dtype=np.int64)

    @classmethod
    def reserved(cls, expected: float, n_vertices: int) -> SearchStore | None:
        """A store with room for ``ROOM_FACTOR`` times the ``expected`` windows of one
        search (at most ``ROOM_PER_VERTEX`` a vertex of the mesh); None (the kernel's
        small start) where that is little, or where the address space is refused."""
        room = min(ROOM_FACTOR * expected, ROOM_PER_VERTEX * n_vertices)
        if not room > 8 * STORE_START:
            return None
        try:
            return cls(int(room))
        except MemoryError:
            return None

    @staticmethod
    def fresh(room: int = STORE_START) -> Store:
        room = max(int(room), STORE_START)
        return (np.empty((room, WINDOW_COLUMNS)), np.empty((room, 2), dtype=np.int32),
                np.empty(room), np.empty(room, dtype=np.int64))

    def keep(self, grown: Store, counts: NDArray[np.int64] | None = None,
             windows: int = 0) -> None:
        """Take a search's grown arrays for the next one, and add up its counts."""
        self.arrays = grown
        if counts is not None:
            self.counts[:-1] += counts
        self.counts[-1] += windows


@njit(cache=True, fastmath={"contract"}, nogil=True)
def grow_store(win: NDArray[np.float64], cold: NDArray[np.int32], n: int, cap: int
                ) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """The window arrays with room for ``cap`` windows, the first ``n`` kept."""
    w2 = np.empty((cap, win.shape[1]))
    w2[:n] = win[:n]
    c2 = np.empty((cap, cold.shape[1]), dtype=np.int32)
    c2[:n] = cold[:n]
    return w2, c2


@njit(cache=True, fastmath={"contract"}, nogil=True)
def to_goal(verts: NDArray[np.float64], v: int, goal: NDArray[np.float64],
            lm: NDArray[np.float64], glm: NDArray[np.float64]) -> float:
    """A lower bound of the rest from vertex ``v``: the straight 3-D distance to the goal,
    or the landmarks' bound where it is greater (:mod:`planner.geodesic.alt`)."""
    if np.isnan(goal[0]):
        return 0.0
    dx = verts[v, 0] - goal[0]
    dy = verts[v, 1] - goal[1]
    dz = verts[v, 2] - goal[2]
    chord = np.sqrt(dx * dx + dy * dy + dz * dz)
    if lm.shape[1] == 0:
        return chord
    return max(chord, vertex_bound(lm, glm, v))


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def window_key(verts: NDArray[np.float64], a: int, b: int, sigma: float, ax: float, ay: float,
                bx: float, by: float, tl: float, tr: float, goal: NDArray[np.float64],
                lm: NDArray[np.float64], glm: NDArray[np.float64]) -> float:
    """Lower bound of any path through the window.

    Without a goal: the distance to the window's nearest point.  With one: the
    least of ``sigma + |O p| + |p goal|`` over the points ``p`` of the interval L..R
    (fractions ``tl``, ``tr`` of the way from A to B),
    the first term in the unfolded plane (pseudo-source at the origin O), the
    second in 3-D.  Turning the goal about the edge's line into the plane, onto
    the side away from O, makes both terms plane distances: the least sum is where
    the straight line from O to the turned goal crosses the edge, moved to the
    nearer end of the interval when it crosses outside (the sum is convex along
    the edge).  With landmarks (``lm``, ``glm``: :mod:`planner.geodesic.alt`), the
    greater of that and the distance to the interval's nearest point plus the
    landmarks' least bound over the interval.
    """
    if np.isnan(goal[0]):
        lx, ly = point_along(ax, ay, bx, by, tl)
        rx, ry = point_along(ax, ay, bx, by, tr)
        return sigma + seg_dist(lx, ly, rx, ry)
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
    key = sigma + np.sqrt(px * px + py * py) + np.sqrt(qx * qx + qy * qy + qz * qz)
    if lm.shape[1] == 0:
        return key
    lx, ly = point_along(ax, ay, bx, by, tl)
    rx, ry = point_along(ax, ay, bx, by, tr)
    rest = interval_bound(lm, glm, a, b, np.sqrt(ab2), tl, tr)
    return max(key, sigma + seg_dist(lx, ly, rx, ry) + rest)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def dominated(da: float, db: float, sigma: float, ax: float, ay: float, bx: float, by: float,
               lx: float, ly: float, rx: float, ry: float) -> bool:
    """An end vertex of the portal (distances ``da``, ``db``) reaches the whole interval
    L..R more cheaply than the window (the filter of Xin and Wang).

    Along the portal the distance from B falls exactly as fast as one moves towards
    B and the window's distance at most that fast, so B winning at L, the end
    farthest from it, means B wins everywhere; likewise A at R.
    """
    if db + np.sqrt((bx - lx) ** 2 + (by - ly) ** 2) < \
            sigma + np.sqrt(lx * lx + ly * ly) * (1.0 - DOMINANCE_TOL):
        return True
    return da + np.sqrt((ax - rx) ** 2 + (ay - ry) ** 2) < \
        sigma + np.sqrt(rx * rx + ry * ry) * (1.0 - DOMINANCE_TOL)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def add_window(win: _F2, wint: _I32, cold: _I32, hkeys: _F1, hitems: _I1, n_win: int,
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
    wint[n_win, WIN_A], wint[n_win, WIN_B] = a, b
    wint[n_win, WIN_FACE], wint[n_win, WIN_SRC] = into, src
    cold[n_win, COLD_EDGE], cold[n_win, COLD_PARENT] = e, parent
    return n_win + 1, heap_push(hkeys, hitems, n_heap, key, n_win)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def rekey(verts: _F2, win: _F2, wint: _I32, v_dist: _F1, hkeys: _F1, hitems: _I1, n: int,
           goal: _F1, lm: _F2, glm: _F2) -> None:
    """Key every queued entry towards a new ``goal`` and restore the heap order.

    The entries keep their distances (a window's is its pseudo-source's, final),
    only the lower bound of the rest changes, so the search goes on as an A* search
    towards the new goal from all that it has settled so far.
    """
    for i in range(n):
        item = hitems[i]
        if item < 0:
            hkeys[i] = v_dist[-item - 1] + to_goal(verts, -item - 1, goal, lm, glm)
        else:
            src = wint[item, WIN_SRC]
            hkeys[i] = window_key(verts, wint[item, WIN_A], wint[item, WIN_B],
                                   0.0 if src < 0 else v_dist[src], win[item, 0], win[item, 1],
                                   win[item, 2], win[item, 3], win[item, 4], win[item, 5], goal,
                                   lm, glm)
    for top in range((n - 2) // 4, -1, -1):  # sift each parent down, the last one first
        sift_down(hkeys, hitems, n, top, hkeys[top], hitems[top])
