"""Cheap numbers that steer the exact search: bounds, candidate pairs and a cost model.

Nothing here is an answer.  These functions decide *which* exact searches to run and
give the fleet solver certified *upper bounds* where no exact search ran:

- :func:`neighbour_pairs`: the pairs a plan is likely to use (each point's nearest
  others by the straight 3-D chord, a lower bound of the surface distance);
- :func:`close_upper_bounds`: every pair's bound from chains of known pairs (a chain
  of surface paths is a surface path, so the sum of upper bounds is an upper bound);
- :func:`one_to_many_rows`: which sources of a matrix are cheaper as one propagation
  to all their destinations than as A* searches;
- :func:`goal_rows`: how a matrix's A* pairs group into searches that take one
  source's targets in turn.

Conventions as in :mod:`planner.terrain.mesh`: ``np.inf`` is unknown or unreachable.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

__all__ = ["close_upper_bounds", "ellipse_area", "goal_rows", "neighbour_pairs",
           "one_to_many_rows"]

# A geodesic's typical excess over its chord on terrain (the A* ellipse's size); only
# the cost model reads it, never an answer.
_TYPICAL_EXCESS = 0.05
# A propagation serves at least this many destinations: below it the model's error (its
# densities are running estimates) outweighs what a row could save
_ROW_MIN_TARGETS = 16


def neighbour_pairs(chord: NDArray[np.float64], k: int) -> NDArray[np.int64]:
    """Each point's ``k`` nearest other points by ``chord``, as pairs ``i < j``.

    Parameters
    ----------
    chord : (P, P) float64, symmetric straight distances
    k : int

    Returns
    -------
    pairs : (K, 2) int64, each unordered pair once, ordered by the rank at which it
        was first chosen (every point's nearest first, then every point's second...),
        then by length, so a search cut short has covered the likeliest legs

    Examples
    --------
    >>> x = np.array([0.0, 1.0, 3.0, 7.0])
    >>> neighbour_pairs(np.abs(x[:, None] - x), 1).tolist()
    [[0, 1], [1, 2], [2, 3]]
    """
    p = chord.shape[0]
    k = min(int(k), p - 1)
    if k <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    masked = chord + np.diag(np.full(p, np.inf))
    nearest = np.argsort(masked, axis=1, kind="stable")[:, :k]  # (P, k)
    rank = np.broadcast_to(np.arange(k), (p, k)).reshape(-1)
    i = np.repeat(np.arange(p), k)
    j = nearest.reshape(-1)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    length = chord[lo, hi]
    order = np.lexsort((length, rank))
    code = (lo * p + hi)[order]
    _, first = np.unique(code, return_index=True)
    keep = order[np.sort(first)]
    return np.stack([lo[keep], hi[keep]], axis=1).astype(np.int64)


def close_upper_bounds(upper: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shortest chains over the finite entries of a symmetric upper-bound matrix.

    Parameters
    ----------
    upper : (P, P) float64, upper bounds of the surface distance, ``np.inf`` unknown

    Returns
    -------
    (P, P) float64, never above ``upper``; ``np.inf`` where no chain of known pairs
    joins the two points

    Examples
    --------
    >>> inf = np.inf
    >>> float(close_upper_bounds(np.array([[0, 1, inf], [1, 0, 2], [inf, 2, 0.0]]))[0, 2])
    3.0
    """
    p = upper.shape[0]
    finite = np.isfinite(upper) & ~np.eye(p, dtype=bool)
    rows, cols = np.nonzero(finite)
    weights = np.maximum(upper[rows, cols], 1e-300)  # csgraph drops explicit zeros
    graph = csr_matrix((weights, (rows, cols)), shape=(p, p))
    closed = shortest_path(graph, method="D", directed=False)
    zero = np.isfinite(upper) & (upper <= 1e-300)
    closed[zero] = 0.0
    return np.minimum(closed, upper)


def ellipse_area(chord: NDArray[np.float64], excess: float = _TYPICAL_EXCESS
                 ) -> NDArray[np.float64]:
    """Area of the A* search ellipse of pairs with these chords (foci at the ends).

    The search of a pair covers about the points ``p`` with ``|a p| + |p b| <= L``, L
    the answer, here taken as ``(1 + excess) * chord``.
    """
    major = 0.5 * (1.0 + excess) * chord
    minor = np.sqrt(np.maximum(major * major - 0.25 * chord * chord, 0.0))
    return np.pi * major * minor


def one_to_many_rows(chord: NDArray[np.float64], todo: NDArray[np.bool_],
                     lo: NDArray[np.float64], hi: NDArray[np.float64],
                     sources: NDArray[np.float64], *, pair_density: float,
                     row_density: float, max_windows: int) -> NDArray[np.bool_]:
    """Which sources to answer with one propagation to all their open destinations.

    The cost model: a propagation in distance order covers the disc out to its
    farthest destination (clipped to the map's box); A* towards the same destinations
    covers their ellipses (:func:`ellipse_area`), which overlap round the source.  Each
    costs its own density of windows per unit of area (measured by the solver's
    searches of each kind: a propagation in distance order meets far more windows per
    area than A*'s thin ellipses, and A* towards several targets in turn fewer per
    unit of their summed area than one pair's), so a row goes to one propagation when
    it has at least 16 destinations, its disc's windows are fewer than its ellipses',
    and they fit in ``max_windows``.

    Parameters
    ----------
    chord : (S, D) float64, straight distances
    todo : (S, D) bool, the pairs still to answer
    lo, hi : (2,) the map's xy box
    sources : (S, 3)
    pair_density, row_density : float, windows per unit of area seen so far by A*
        searches (per unit of summed ellipse area) and by propagations of rows
    max_windows : int, the memory cap of one search

    Returns
    -------
    (S,) bool
    """
    reach = np.where(todo, chord, 0.0).max(axis=1) * (1.0 + _TYPICAL_EXCESS)
    disc = _clipped_disc_area(sources[:, :2], reach, lo, hi)
    pairs = np.where(todo, ellipse_area(chord), 0.0).sum(axis=1)
    fits = disc * row_density < 0.8 * max_windows
    many = todo.sum(axis=1) >= _ROW_MIN_TARGETS
    return (disc * row_density < pairs * pair_density) & fits & many


def goal_rows(a: NDArray[np.int64], b: NDArray[np.int64], span: NDArray[np.float64],
              cost: NDArray[np.float64], budget: float, most: int | None = None, *,
              near_first: bool = False) -> list[tuple[int, NDArray[np.int64]]]:
    """Group pairs into A* searches from one source that take its targets in turn.

    Such a search covers the union of its pairs' ellipses, which overlap round the
    source, instead of their sum; the union grows slower than the count, so few
    large groups beat many middling ones (on a real DEM's 30-point matrix, 29
    groups of 29 down to 1 pairs took 12 s, 30 groups of 3-26 pairs 16 s).  So the
    point with the most pairs left takes them all, and so on; between points with as
    many, the one whose pairs are longest in sum, on the rim of the points: its
    ellipses fan out over a half-plane and overlap more (the same matrix with the
    outermost points first took 0.95x the time of an arbitrary order, with the
    innermost first 1.6x).  A group's targets are
    nearest first, cut into pieces whose predicted windows (``cost``, the sum: the
    union is less) stay within ``budget``, of at most ``most`` targets.  Pieces come
    largest first, for threads that share them out; with ``near_first`` (a deadline
    may cut the work short), every source's first piece before any second one,
    nearest first, so what is finished covers the likeliest legs.

    Parameters
    ----------
    a, b : (K,) int64, the pairs' points
    span : (K,) float64, each pair's chord
    cost : (K,) float64, each pair's predicted windows
    budget : float
    most : int, optional
    near_first : bool

    Returns
    -------
    list of (source, (k,) int64 pair indices, nearest first)

    Examples
    --------
    >>> rows = goal_rows(np.array([0, 0, 1, 0]), np.array([1, 2, 2, 3]),
    ...                  np.array([3.0, 1.0, 2.0, 2.0]), np.ones(4), budget=2.0)
    >>> [(u, r.tolist()) for u, r in rows]
    [(0, [1, 3]), (0, [0]), (2, [2])]
    """
    p = int(max(a.max(), b.max())) + 1 if len(a) else 0
    left = np.ones(len(a), dtype=bool)
    rows: list[tuple[int, NDArray[np.int64]]] = []
    rank: list[int] = []
    while left.any():
        degree = np.bincount(a[left], minlength=p) + np.bincount(b[left], minlength=p)
        reach = np.bincount(a[left], span[left], minlength=p) + \
            np.bincount(b[left], span[left], minlength=p)
        u = int(np.lexsort((reach, degree))[-1])  # the most pairs, then the longest
        mine = np.flatnonzero(left & ((a == u) | (b == u)))
        left[mine] = False
        mine = mine[np.argsort(span[mine], kind="stable")]
        start = 0
        while start < len(mine):
            end, total = start + 1, cost[mine[start]]
            while end < len(mine) and total + cost[mine[end]] <= budget and \
                    (most is None or end - start < most):
                total += cost[mine[end]]
                end += 1
            rank.append(0 if start == 0 else rank[-1] + 1)
            rows.append((u, mine[start:end]))
            start = end
    if not near_first:
        size = np.array([cost[r].sum() for _, r in rows])
        return [rows[k] for k in np.argsort(-size, kind="stable")]
    near = np.array([span[r[0]] for _, r in rows])
    return [rows[k] for k in np.lexsort((near, np.array(rank)))]


def _clipped_disc_area(centre: NDArray[np.float64], radius: NDArray[np.float64],
                       lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Area of each disc inside the box, estimated on a fixed 48 x 48 lattice."""
    n = 48
    f = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    gx, gy = np.meshgrid(f, f)
    inside = gx * gx + gy * gy <= 1.0
    ux, uy = gx[inside], gy[inside]  # (L,) unit-disc lattice points
    px = centre[:, :1] + radius[:, None] * ux[None, :]
    py = centre[:, 1:2] + radius[:, None] * uy[None, :]
    share = ((px >= lo[0]) & (px <= hi[0]) & (py >= lo[1]) & (py <= hi[1])).mean(axis=1)
    return np.pi * radius * radius * share
