"""Landmark (ALT) lower bounds of the exact search's rest, as numba kernels.

With the exact surface distances ``d(L, .)`` from a landmark vertex ``L`` (a full
propagation, :mod:`planner.geodesic.landmarks`), the triangle inequality gives
``d(x, g) >= |d(L, g) - d(L, x)|`` for any two surface points.  The search needs it
where it has no exact landmark distance:

- at the goal, a point inside face ``f``: the straight segment from a corner ``k`` to
  the goal lies on the face, so ``d(L, k) - |k g| <= d(L, g) <= d(L, k) + |k g|``; the
  goal's bounds ``glm[i] = (lo, hi)`` are the tightest over the three corners (exact at
  a vertex);
- at a point ``p`` a fraction ``t`` along an edge ``a b`` of 3-D length ``l``: likewise
  ``d(L, p)`` lies within ``[max(d(L,a) - t l, d(L,b) - (1-t) l), min(d(L,a) + t l,
  d(L,b) + (1-t) l)]``, so over an interval ``tl..tr`` of the edge the least bound of the
  rest is found at the two crossings of those lines.

``h(x) = max_i max(lo_i - d(L_i, x), d(L_i, x) - hi_i)`` is 1-Lipschitz in the surface
distance, so, beside the straight 3-D distance (also consistent), it keeps the A* order
consistent: a vertex is still final when its entry is taken.  Arrays: ``lm`` (N, K) the
landmark distances of every vertex (inf where a landmark does not reach), ``glm``
(K, 2) the current goal's bounds; K = 0 turns the bounds off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["ALT_TOL", "Landmarks", "goal_bounds", "interval_bound", "vertex_bound"]

_F1 = NDArray[np.float64]
_F2 = NDArray[np.float64]
_I2 = NDArray[np.int64]

ALT_TOL = 1e-12  # relative slack taken off a landmark bound for the rounding of its sums


@dataclass(frozen=True)
class Landmarks:
    """Exact surface distances from a few landmark vertices.

    Attributes
    ----------
    vertices : (K,) ndarray of int
        The landmark vertices.
    distances : (N, K) ndarray of float
        Exact distance of every vertex from each landmark (inf where one does not reach).
    """

    vertices: NDArray[np.int64]
    distances: NDArray[np.float64]

    @property
    def count(self) -> int:
        return len(self.vertices)


@njit(cache=True, fastmath={"contract"}, nogil=True)
def goal_bounds(verts: _F2, faces: _I2, lm: _F2, face: int, bary: _F1, vertex: int,
                point: _F1, out: _F2) -> None:
    """Write each landmark's ``(lo, hi)`` bounds of its distance to a goal into ``out``
    (K, 2): exact at ``vertex`` (>= 0), else over the corners of ``face``; ``(-inf, inf)``
    (no bound) where a landmark does not reach."""
    k_lm = lm.shape[1]
    for i in range(k_lm):
        lo, hi = -np.inf, np.inf
        if vertex >= 0:
            if lm[vertex, i] < np.inf:
                lo = hi = lm[vertex, i]
        else:
            for k in range(3):
                v = faces[face, k]
                dv = lm[v, i]
                if not dv < np.inf:
                    lo, hi = -np.inf, np.inf
                    break
                dx = verts[v, 0] - point[0]
                dy = verts[v, 1] - point[1]
                dz = verts[v, 2] - point[2]
                r = np.sqrt(dx * dx + dy * dy + dz * dz)
                lo = max(lo, dv - r)
                hi = min(hi, dv + r)
        out[i, 0], out[i, 1] = lo, hi


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def vertex_bound(lm: _F2, glm: _F2, v: int) -> float:
    """The landmarks' lower bound of the distance from vertex ``v`` to the goal (0 with
    none)."""
    best = 0.0
    for i in range(lm.shape[1]):
        dv = lm[v, i]
        lo, hi = glm[i, 0], glm[i, 1]
        if dv < np.inf and lo > -np.inf:
            best = max(best, lo - dv - ALT_TOL * lo, dv - hi - ALT_TOL * dv)
    return best


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def interval_bound(lm: _F2, glm: _F2, a: int, b: int, length: float, tl: float, tr: float
                   ) -> float:
    """The landmarks' lower bound of the distance to the goal from every point of edge
    ``a b`` (3-D ``length``) between fractions ``tl`` and ``tr`` of the way from a."""
    best = 0.0
    for i in range(lm.shape[1]):
        da, db = lm[a, i], lm[b, i]
        lo_g, hi_g = glm[i, 0], glm[i, 1]
        if not (da < np.inf and db < np.inf and lo_g > -np.inf):
            continue
        # the greatest upper bound of d(L, p) over the interval: where a + t l meets
        # b + (1 - t) l, moved into the interval (the bound is concave in t)
        t = min(max((db - da + length) / (2.0 * length), tl), tr)
        hi_p = min(da + t * length, db + (1.0 - t) * length)
        # the least lower bound: where a - t l meets b - (1 - t) l (convex in t)
        t = min(max((da - db + length) / (2.0 * length), tl), tr)
        lo_p = max(da - t * length, db - (1.0 - t) * length)
        best = max(best, lo_g - hi_p - ALT_TOL * lo_g, lo_p - hi_g - ALT_TOL * hi_p)
    return best
