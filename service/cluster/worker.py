"""The worker side of the Dask cluster (:mod:`service.cluster.client` is the replica's).

A worker runs the tasks a replica's :class:`service.cluster.client.Cluster` submits: a block
of a matrix (:func:`matrix_block`), a run of a plan's exact pairs (:func:`pair_block`)
and the preparation of a plan's surfaces before its time starts
(:func:`worker_prepare`).  A task names its map by id and the store's path, never
carries a mesh: the worker loads the map from the shared store (checksum verified) and
keeps its prepared solvers in a process-wide LRU (:func:`worker_solver`), so a map is
prepared once per worker, not once per task.  A task's deadline travels as a
wall-clock time and becomes this process's monotonic one, so the task stops itself.

Start workers with ``dask worker SCHEDULER --preload service.cluster.worker``: the path
kernels then load before the first task (:func:`dask_setup`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import SolveTimeout
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile

__all__ = ["dask_setup", "matrix_block", "pair_block", "worker_prepare", "worker_solver",
           "worker_stats"]

log = logging.getLogger("surfplan.cluster")

_worker_lock = threading.Lock()
_worker_caches: OrderedDict[str, Any] = OrderedDict()
_WORKER_STORES = 4  # stores (data directories) a worker keeps solvers for
_worker_pairs: dict[str, int] = {}  # data directory -> pairs answered by pair tasks


def worker_solver(data_dir: str, map_id: str, profile: Profile | None = None
                  ) -> SurfaceSolver:
    """The prepared solver of ``map_id`` (its ``profile``'s surface, default the map as
    stored) in the store at ``data_dir``, cached per process.

    The cache (``SURFPLAN_SOLVER_CACHE_SIZE`` solvers, as in a replica) checks the store
    on each call (a deleted map is not served) and loads a miss checksum verified; its
    solvers search with one thread, since the worker's threads are the cluster's unit
    of parallelism.
    """
    from service.compute.solvers import SolverCache
    from service.core.metrics import Metrics
    from service.core.settings import Settings
    from service.store.maps import MapStore

    with _worker_lock:
        cache = _worker_caches.get(data_dir)
        if cache is None:
            _keep_freed_memory()
            size = Settings(data_dir=Path(data_dir)).solver_cache_size
            cache = SolverCache(MapStore(Path(data_dir)), size, Metrics(), threads=1)
            _worker_caches[data_dir] = cache
        _worker_caches.move_to_end(data_dir)
        while len(_worker_caches) > _WORKER_STORES:
            _worker_caches.popitem(last=False)
    solver: SurfaceSolver = cache.get(map_id, profile)
    return solver


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
_MMAP_FROM = 32 * 2**20  # glibc's own largest dynamic mmap threshold (64-bit)


def _keep_freed_memory() -> None:
    """Undo, in this worker process, the ``MALLOC_TRIM_THRESHOLD_=65536`` a Dask nanny
    sets: with it glibc maps every array above 128 KiB afresh and returns it on free,
    and the exact searches, which allocate per-vertex arrays on each call, spent 1.6x
    the CPU on the page faults (519 pair searches on the real DEM: 4.4 s of CPU against
    2.7 s).  Freed memory is kept for reuse up to 64 MiB, as glibc does by default once
    its thresholds have adapted.  No-op off glibc."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_FROM)
        libc.mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_FROM)
    except (OSError, AttributeError):
        log.debug("mallopt is not available; the allocator keeps its settings")


def worker_stats() -> dict[str, dict[str, float]]:
    """Per store in this worker process: solvers held, solvers prepared so far and the
    pairs answered by plans' pair tasks.

    ``client.run(service.cluster.worker.worker_stats)`` asks every worker.
    """
    with _worker_lock:
        caches = dict(_worker_caches)
        pairs = dict(_worker_pairs)
    return {data_dir: {"solvers": float(len(cache)), "prepared": cache.prepared,
                       "pairs": float(pairs.get(data_dir, 0))}
            for data_dir, cache in caches.items()}


def matrix_block(data_dir: str, map_id: str, sources: NDArray[np.float64],
                 destinations: NDArray[np.float64], method: str, effort: str,
                 deadline_wall: float | None, profile: Profile | None = None
                 ) -> NDArray[np.float64]:
    """A task: ``(len(sources), len(destinations))`` distances on ``profile``'s surface
    of ``map_id`` (default: the map as stored).

    ``deadline_wall`` is a ``time.time()`` value (clocks of other processes and hosts
    do not share a monotonic origin); it becomes this process's monotonic deadline.
    """
    solver = worker_solver(data_dir, map_id, profile)
    deadline = _local_deadline(deadline_wall)
    return solver.matrix(sources, destinations, method=method, deadline=deadline, effort=effort)


def pair_block(data_dir: str, map_id: str, profile: Profile | None, a: NDArray[np.float64],
               b: NDArray[np.float64], deadline_wall: float | None) -> NDArray[np.float64]:
    """A task: the exact distance of each pair ``(a[k], b[k])`` of snapped points on
    ``profile``'s surface of ``map_id`` (:meth:`SurfaceSolver.pair_distances`)."""
    solver = worker_solver(data_dir, map_id, profile)
    values = solver.pair_distances(a, b, deadline=_local_deadline(deadline_wall))
    with _worker_lock:
        _worker_pairs[data_dir] = _worker_pairs.get(data_dir, 0) + len(values)
    return values


_kernels_ready = threading.Event()


def worker_prepare(data_dir: str, map_id: str, profiles: Sequence[Profile | None]) -> float:
    """A task: load the path kernels (once per process) and prepare ``profiles``'
    surfaces of ``map_id`` here, before a plan's timed searches; returns its seconds."""
    began = time.perf_counter()
    if not _kernels_ready.is_set():
        from planner.warmup import warmup

        warmup()
        _kernels_ready.set()
    for profile in profiles:
        worker_solver(data_dir, map_id, profile)
    return time.perf_counter() - began


def _local_deadline(deadline_wall: float | None) -> float | None:
    """A ``time.time()`` deadline as this process's ``time.monotonic()`` one (clocks of
    other processes and hosts do not share a monotonic origin); raises past it."""
    if deadline_wall is None:
        return None
    deadline = time.monotonic() + (deadline_wall - time.time())
    if deadline <= time.monotonic():
        raise SolveTimeout("the distance matrix did not finish within its time bound")
    return deadline


def dask_setup(worker: Any) -> None:
    """``dask worker --preload service.cluster.worker``: load the path kernels before any task.

    Optional (a task loads them on first use); with it the first matrix on a fresh
    worker does not pay the kernels' loading (or compiling, after an install).
    """
    from planner.warmup import warmup

    seconds = warmup()
    _kernels_ready.set()
    log.info("path kernels ready on worker %s in %.1f s", getattr(worker, "address", "?"),
             seconds)
