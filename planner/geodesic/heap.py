"""A 4-ary min-heap held as two arrays (keys, items), for the numba kernels.

The exact search (:mod:`planner.geodesic.exact`) queues its windows and vertices in
it; the arrays are the caller's, grown between steps, so no array is returned.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["heap_pop", "heap_push", "sift_down"]


@njit(cache=True, fastmath={"contract"}, nogil=True)
def heap_push(keys: NDArray[np.float64], items: NDArray[np.int64], n: int, key: float,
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
def heap_pop(keys: NDArray[np.float64], items: NDArray[np.int64], n: int
              ) -> tuple[float, int, int]:
    """Take the smallest key of the heap (``n`` > 0)."""
    key, item = keys[0], items[0]
    n -= 1
    if n > 0:
        sift_down(keys, items, n, 0, keys[n], items[n])
    return key, item, n


@njit(cache=True, fastmath={"contract"}, nogil=True, inline="always")
def sift_down(keys: NDArray[np.float64], items: NDArray[np.int64], n: int, i: int,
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
