"""Unfold a channel of faces into the plane and take the straight route inside it.

A *channel* is a sequence of faces ``c[0], ..., c[m-1]`` in which each two
consecutive faces share an edge (a *portal*).  Unfolding places every next face
across its portal keeping all edge lengths, so the surface distance inside the
channel becomes the Euclidean distance in the plane.  The shortest route
inside the unfolded channel is found by the funnel algorithm (Lee and
Preparata 1984, in the "simple stupid funnel" form of Mononen 2010); it bends
only at channel vertices.

Portal arrays have ``m + 1`` rows: row 0 is the start point, rows ``1..m-1``
the shared edges (``left``/``right`` seen in the direction of travel) and row
``m`` the end point.  The kernels are compiled with numba; they loop over one
channel, never over the mesh.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["funnel", "unfold"]


@njit(cache=True, nogil=True)
def _frame(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x = b - a
    x = x / np.sqrt(np.sum(x * x))
    n = np.cross(b - a, c - a)
    n = n / np.sqrt(np.sum(n * n))
    y = np.cross(n, x)
    return x, y


@njit(cache=True, nogil=True)
def _cross2(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True, nogil=True)
def unfold(vertices: NDArray[np.float64], faces: NDArray[np.int64], channel: NDArray[np.int64],
           start: NDArray[np.float64], end: NDArray[np.float64]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                      NDArray[np.int64]]:
    """Unfold ``channel`` into the plane.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    channel : (m,) int64, faces; consecutive faces share an edge
    start : (3,) point in ``channel[0]``; end : (3,) point in ``channel[-1]``

    Returns
    -------
    left, right : (m + 1, 2) float64, portal end points in the plane
    left_id, right_id : (m + 1,) int64, their vertex ids (-1 for start/end rows)
    """
    m = channel.shape[0]
    left = np.empty((m + 1, 2))
    right = np.empty((m + 1, 2))
    left_id = np.full(m + 1, -1, dtype=np.int64)
    right_id = np.full(m + 1, -1, dtype=np.int64)
    ids = faces[channel[0]].copy()
    pos = np.zeros((3, 2))
    a, b, c = vertices[ids[0]], vertices[ids[1]], vertices[ids[2]]
    x, y = _frame(a, b, c)
    for k in range(3):
        d = vertices[ids[k]] - a
        pos[k, 0] = np.sum(d * x)
        pos[k, 1] = np.sum(d * y)
    d = start - a
    left[0, 0] = np.sum(d * x)
    left[0, 1] = np.sum(d * y)
    right[0] = left[0]
    for i in range(m - 1):
        nxt = faces[channel[i + 1]]
        shared = np.full(2, -1, dtype=np.int64)
        spos = np.zeros((2, 2))
        ns = 0
        new_id = -1
        for kk in range(3):
            v = nxt[kk]
            found = -1
            for k in range(3):
                if ids[k] == v:
                    found = k
            if found >= 0 and ns < 2:
                shared[ns] = v
                spos[ns] = pos[found]
                ns += 1
            else:
                new_id = v
        opp = 0
        for k in range(3):
            if ids[k] != shared[0] and ids[k] != shared[1]:
                opp = k
        o = pos[opp]
        p, q = spos[0], spos[1]
        # left/right seen from the previous face
        if _cross2(p[0] - o[0], p[1] - o[1], q[0] - o[0], q[1] - o[1]) < 0.0:
            left[i + 1] = p
            right[i + 1] = q
            left_id[i + 1] = shared[0]
            right_id[i + 1] = shared[1]
        else:
            left[i + 1] = q
            right[i + 1] = p
            left_id[i + 1] = shared[1]
            right_id[i + 1] = shared[0]
        # place the new vertex across the portal
        vp, vq, vr = vertices[shared[0]], vertices[shared[1]], vertices[new_id]
        rp2 = np.sum((vr - vp) ** 2)
        rq2 = np.sum((vr - vq) ** 2)
        ex, ey = q[0] - p[0], q[1] - p[1]
        ll = np.sqrt(ex * ex + ey * ey)
        along = (rp2 - rq2 + ll * ll) / (2.0 * ll)
        h = np.sqrt(max(rp2 - along * along, 0.0))
        bx, by = p[0] + along * ex / ll, p[1] + along * ey / ll
        nx, ny = -ey / ll, ex / ll
        side_o = _cross2(ex, ey, o[0] - p[0], o[1] - p[1])
        if side_o > 0.0:
            rx, ry = bx - h * nx, by - h * ny
        else:
            rx, ry = bx + h * nx, by + h * ny
        ids[0], ids[1], ids[2] = shared[0], shared[1], new_id
        pos[0] = p
        pos[1] = q
        pos[2, 0] = rx
        pos[2, 1] = ry
    # end point by barycentric coordinates in the last face
    a, b, c = vertices[ids[0]], vertices[ids[1]], vertices[ids[2]]
    x, y = _frame(a, b, c)
    loc = np.zeros((3, 2))
    for k in range(3):
        d = vertices[ids[k]] - a
        loc[k, 0] = np.sum(d * x)
        loc[k, 1] = np.sum(d * y)
    d = end - a
    tx, ty = np.sum(d * x), np.sum(d * y)
    det = _cross2(loc[1, 0] - loc[0, 0], loc[1, 1] - loc[0, 1],
                  loc[2, 0] - loc[0, 0], loc[2, 1] - loc[0, 1])
    u = _cross2(tx - loc[0, 0], ty - loc[0, 1], loc[2, 0] - loc[0, 0], loc[2, 1] - loc[0, 1]) / det
    w = _cross2(loc[1, 0] - loc[0, 0], loc[1, 1] - loc[0, 1], tx - loc[0, 0], ty - loc[0, 1]) / det
    left[m] = (1.0 - u - w) * pos[0] + u * pos[1] + w * pos[2]
    right[m] = left[m]
    return left, right, left_id, right_id


@njit(cache=True, nogil=True)
def funnel(left: NDArray[np.float64], right: NDArray[np.float64]
           ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Shortest route through unfolded portals.

    Returns
    -------
    bend_portal : (K,) int64, portal row of each corner of the route (first 0, last m)
    bend_side : (K,) int64, 0 when the corner is the portal's left point, 1 right
    lam : (m + 1,) float64, where the route crosses each portal, from left (0) to
        right (1); nan on the first and last rows
    """
    n = left.shape[0]
    bp = np.empty(n + 1, dtype=np.int64)
    bs = np.empty(n + 1, dtype=np.int64)
    nb = 0
    bp[nb] = 0
    bs[nb] = 0
    nb += 1
    ax, ay = left[0, 0], left[0, 1]
    lx, ly = ax, ay
    rx, ry = ax, ay
    ai, li, ri = 0, 0, 0
    i = 1
    while i < n:
        nlx, nly = left[i, 0], left[i, 1]
        nrx, nry = right[i, 0], right[i, 1]
        # right side
        if _cross2(rx - ax, ry - ay, nrx - ax, nry - ay) >= 0.0:
            if (rx == ax and ry == ay) or (lx == ax and ly == ay) or \
                    (nrx == lx and nry == ly) or \
                    _cross2(lx - ax, ly - ay, nrx - ax, nry - ay) < 0.0:
                rx, ry, ri = nrx, nry, i
            else:
                ax, ay, ai = lx, ly, li
                bp[nb] = li
                bs[nb] = 0
                nb += 1
                lx, ly, rx, ry, ri = ax, ay, ax, ay, ai
                i = ai + 1
                continue
        # left side
        if _cross2(lx - ax, ly - ay, nlx - ax, nly - ay) <= 0.0:
            if (lx == ax and ly == ay) or (rx == ax and ry == ay) or \
                    (nlx == rx and nly == ry) or \
                    _cross2(rx - ax, ry - ay, nlx - ax, nly - ay) > 0.0:
                lx, ly, li = nlx, nly, i
            else:
                ax, ay, ai = rx, ry, ri
                bp[nb] = ri
                bs[nb] = 1
                nb += 1
                lx, ly, li, rx, ry = ax, ay, ai, ax, ay
                i = ai + 1
                continue
        i += 1
    bp[nb] = n - 1
    bs[nb] = 0
    nb += 1
    lam = np.full(n, np.nan)
    for k in range(nb - 1):
        p0, p1 = bp[k], bp[k + 1]
        if bs[k] == 0:
            sx, sy = left[p0, 0], left[p0, 1]
        else:
            sx, sy = right[p0, 0], right[p0, 1]
        if bs[k + 1] == 0:
            ex, ey = left[p1, 0], left[p1, 1]
        else:
            ex, ey = right[p1, 0], right[p1, 1]
        if 0 < p0 < n - 1:
            lam[p0] = 0.0 if bs[k] == 0 else 1.0
        for j in range(p0 + 1, p1):
            qx, qy = left[j, 0], left[j, 1]
            dx, dy = right[j, 0] - qx, right[j, 1] - qy
            sdx, sdy = ex - sx, ey - sy
            den = _cross2(sdx, sdy, dx, dy)
            if den == 0.0:
                t = 0.0
            else:
                t = _cross2(sdx, sdy, sx - qx, sy - qy) / den
            lam[j] = min(max(t, 0.0), 1.0)
    return bp[:nb].copy(), bs[:nb].copy(), lam
