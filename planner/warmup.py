"""Compile the numba kernels once, so the first real query does not pay for it.

numba caches the compiled kernels on disk (``cache=True``); a fresh install or
checkout compiles them on the first call.  ``python -m planner.warmup`` (or
:func:`warmup`) does that call on a tiny terrain.
"""

from __future__ import annotations

import time

__all__ = ["warmup"]


def warmup() -> float:
    """Run every compiled kernel once on a tiny terrain.

    Returns
    -------
    seconds : float
        Time it took (near zero once the on-disk cache is warm).
    """
    from planner.geodesic import SurfaceSolver
    from planner.terrain import terrain_from_heightmap

    began = time.perf_counter()
    z = [[0.0, 0.3, 0.1, 0.0], [0.2, 1.0, 0.8, 0.1], [0.1, 0.9, 1.2, 0.3], [0.0, 0.2, 0.4, 0.0]]
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0))
    solver.route([0.0, 0.0], [3.0, 3.0])
    solver.matrix([[0.0, 0.0], [3.0, 0.5], [0.2, 2.9]])
    solver.matrix([[0.0, 0.0], [3.0, 0.5], [0.2, 2.9]], effort="fast")
    return time.perf_counter() - began


if __name__ == "__main__":
    print(f"planner kernels ready in {warmup():.1f} s")
