"""Compile the numba kernels once, so the first real query does not pay for it.

numba caches the compiled kernels on disk (``cache=True``); a fresh install or
checkout compiles them on the first call.  ``python -m planner.warmup`` (or
:func:`warmup`) does that call on a tiny terrain; ``--parent PID`` makes the process
exit when process PID is gone (the service compiles in such a child process).
"""

from __future__ import annotations

import hashlib
import importlib
import time
from typing import Any

__all__ = ["KERNEL_MODULES", "UNWARMED_MODULES", "kernels_cached", "warmup"]

KERNEL_MODULES = tuple(f"planner.{name}" for name in (
    "geodesic.exact", "geodesic.windows", "geodesic.pivots", "geodesic.heap",
    "geodesic.planar", "geodesic.channel", "geodesic.steiner", "geodesic.funnel",
    "geodesic.refine", "geodesic.drape", "terrain.locate", "terrain.topology",
    "terrain.shade"))
"""The modules whose compiled kernels :func:`warmup` runs and :func:`kernels_cached`
checks: every one a request may reach (a kernel compiled in the server instead would
hold its GIL for seconds)."""

UNWARMED_MODULES = {"planner.geodesic.alt": "landmark bounds: off unless a caller builds them"}
"""Modules with compiled kernels that :func:`warmup` leaves alone, and why."""


def kernels_cached() -> bool:
    """Whether numba's on-disk cache holds every path kernel, compiled for this machine.

    Then :func:`warmup` only loads them (seconds); otherwise it compiles them (one to
    two minutes on two cores, holding the GIL for long stretches).  Reads numba's
    cache index (an internal of numba): any doubt answers ``False``.
    """
    try:
        from numba.core.registry import CPUDispatcher

        for name in KERNEL_MODULES:
            module = importlib.import_module(name)
            for kernel in vars(module).values():
                if not isinstance(kernel, CPUDispatcher) or kernel.__module__ != module.__name__:
                    continue
                if kernel.targetoptions.get("inline") == "always":
                    continue  # compiled into its callers only
                internals: Any = kernel  # numba's cache and codegen are not typed
                magic = internals.targetctx.codegen().magic_tuple()
                code = hashlib.sha256(kernel.py_func.__code__.co_code).hexdigest()
                index = internals._cache._cache_file._load_index()
                if not any(key[1] == magic and key[2][0] == code for key in index):
                    return False
        return True
    except Exception:
        return False


def warmup() -> float:
    """Run every compiled kernel once on a tiny terrain.

    Returns
    -------
    seconds : float
        Time it took (near zero once the on-disk cache is warm).
    """
    import numpy as np

    from planner.geodesic import SurfaceSolver
    from planner.geodesic.drape import draped_bounds
    from planner.terrain import terrain_from_heightmap
    from planner.terrain.shade import hillshade_indexed

    began = time.perf_counter()
    z = [[0.0, 0.3, 0.1, 0.0], [0.2, 1.0, 0.8, 0.1], [0.1, 0.9, 1.2, 0.3], [0.0, 0.2, 0.4, 0.0]]
    terrain = terrain_from_heightmap(z, 1.0)
    solver = SurfaceSolver(terrain)
    solver.route([0.0, 0.0], [3.0, 3.0])
    t = solver.topology  # a big map's plan bounds its pairs by draped paths
    ends = np.array([0, len(t.faces) - 1])
    middles = t.vertices[t.faces[ends]].mean(axis=1)
    draped_bounds(t, middles, ends, np.array([[0, 1]]))
    solver.seeded.pair(0, middles[0], int(ends[1]), middles[1])  # the pinch vertex's fallback
    hillshade_indexed(terrain, 8, threads=2)  # the viewer's picture
    solver.matrix([[0.0, 0.0], [3.0, 0.5], [0.2, 2.9]])
    solver.matrix([[0.0, 0.0], [3.0, 0.5], [0.2, 2.9]], effort="fast")
    return time.perf_counter() - began


def _main(argv: list[str]) -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m planner.warmup")
    parser.add_argument("--parent", type=int, help="exit when this process is gone")
    args = parser.parse_args(argv)
    if args.parent is not None:
        from planner.parallel import exit_with_parent

        exit_with_parent(args.parent)
    print(f"planner kernels ready in {warmup():.1f} s")


if __name__ == "__main__":
    import sys

    _main(sys.argv[1:])
