"""Plane geometry in an unfolding, for the numba kernels: cross products, segment
distances, ray hits, points along a segment and angles."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["angle2", "cross2", "point_along", "ray_hit", "seg_dist"]


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def cross2(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def seg_dist(px: float, py: float, qx: float, qy: float) -> float:
    """Distance from the origin to segment PQ."""
    dx, dy = qx - px, qy - py
    l2 = dx * dx + dy * dy
    t = 0.0
    if l2 > 0.0:
        t = min(max(-(px * dx + py * dy) / l2, 0.0), 1.0)
    x, y = px + t * dx, py + t * dy
    return np.sqrt(x * x + y * y)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def ray_hit(dx: float, dy: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Where the ray from the origin along D meets segment AB: the fraction of the way
    from A to B (clamped to the segment)."""
    ca = cross2(dx, dy, ax, ay)
    cb = cross2(dx, dy, bx, by)
    den = ca - cb
    return 0.5 if den == 0.0 else min(max(ca / den, 0.0), 1.0)


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def point_along(ax: float, ay: float, bx: float, by: float, t: float) -> tuple[float, float]:
    """The point a fraction ``t`` of the way from A to B (B itself at 1)."""
    if t >= 1.0:
        return bx, by
    return ax + t * (bx - ax), ay + t * (by - ay)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def angle2(ux: float, uy: float, wx: float, wy: float) -> float:
    """Angle between two plane vectors, 0 when either is zero."""
    nu = np.sqrt(ux * ux + uy * uy)
    nw = np.sqrt(wx * wx + wy * wy)
    if nu == 0.0 or nw == 0.0:
        return 0.0
    c = (ux * wx + uy * wy) / (nu * nw)
    return np.arccos(min(max(c, -1.0), 1.0))
