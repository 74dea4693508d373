"""Prepared :class:`planner.geodesic.SurfaceSolver` objects, one per map, in a bounded LRU.

A miss loads the map from the store (checksum verified) and prepares its solver; two
requests missing on the same map at once prepare it once.  Every lookup checks the
store first, so a map deleted by another process sharing the data directory is not
served (and its solver is dropped).  Called from worker threads.

:meth:`SolverCache.matrix` is the one place a matrix is computed: in this process, or
on the Dask cluster (:mod:`service.cluster`) when one is configured and the matrix is
large enough.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from planner.errors import PlannerError
from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh
from service.errors import MapNotFound, ServiceError
from service.metrics import Metrics
from service.store import MapStore

if TYPE_CHECKING:
    from service.cluster import Cluster

__all__ = ["SolverCache"]


class SolverCache:
    """LRU of prepared solvers keyed by map id.

    Parameters
    ----------
    store : MapStore
    size : int
        Solvers kept; the least recently used is dropped first.
    metrics : Metrics
    threads : int, optional
        Threads each solver's matrices use (default: the solver's own default).
    cluster : Cluster, optional
        Where large matrices go (None: every matrix is computed here).
    """

    def __init__(self, store: MapStore, size: int, metrics: Metrics, *,
                 threads: int | None = None, cluster: Cluster | None = None) -> None:
        self._store = store
        self._size = size
        self._metrics = metrics
        self._threads = threads
        self.cluster = cluster
        self._solvers: OrderedDict[str, SurfaceSolver] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[str, threading.Lock] = {}

    def __len__(self) -> int:
        with self._lock:
            return len(self._solvers)

    @property
    def nbytes(self) -> int:
        """Memory of the cached precomputations."""
        with self._lock:
            return sum(int(getattr(s, "nbytes", 0)) for s in self._solvers.values())

    def get(self, map_id: str) -> SurfaceSolver:
        """The prepared solver of ``map_id`` (raises MapNotFound if it is not stored)."""
        try:
            self._store.get(map_id)  # the entry must still be stored and intact
        except MapNotFound:
            self.evict(map_id)
            raise
        solver = self._lookup(map_id)
        if solver is not None:
            self._metrics.cache_hits.inc()
            return solver
        with self._lock:
            build_lock = self._building.setdefault(map_id, threading.Lock())
        with build_lock:
            solver = self._lookup(map_id)
            if solver is not None:
                self._metrics.cache_hits.inc()
                return solver
            self._metrics.cache_misses.inc()
            started = time.perf_counter()
            _, arrays = self._store.load_arrays(map_id)
            try:
                solver = SurfaceSolver(TerrainMesh.from_arrays(arrays), threads=self._threads)
            except (PlannerError, KeyError, ValueError) as exc:
                raise ServiceError(f"stored map {map_id} could not be prepared: {exc}",
                                   {"map_id": map_id}) from exc
            self._metrics.solver_build.observe(time.perf_counter() - started)
            with self._lock:
                self._solvers[map_id] = solver
                while len(self._solvers) > self._size:
                    self._solvers.popitem(last=False)
                self._building.pop(map_id, None)
        return solver

    def matrix(self, map_id: str, solver: SurfaceSolver, sources: NDArray[np.float64],
               destinations: NDArray[np.float64] | None = None, *, method: str = "extended",
               deadline: float | None = None, effort: str = "exact") -> NDArray[np.float64]:
        """``(S, D)`` distances between snapped points of ``map_id`` (``solver`` is its own).

        Computed by ``solver`` here, or as tasks on the cluster when one is configured
        and the matrix has at least its threshold of cells; the answers are the same.
        ``deadline`` is a ``time.monotonic()`` value.
        """
        n_dst = len(sources) if destinations is None else len(destinations)
        if self.cluster is not None and self.cluster.wants(len(sources), n_dst):
            self._metrics.cluster_matrices.inc()
            return self.cluster.matrix(map_id, sources, destinations, method=method,
                                       deadline=deadline, effort=effort)
        return solver.matrix(sources, destinations, method=method, deadline=deadline,
                             effort=effort)

    @property
    def prepared(self) -> float:
        """Solvers prepared (cache misses) since this cache was made."""
        value = self._metrics.registry.get_sample_value("surfplan_solver_cache_misses_total")
        return float(value or 0.0)

    def evict(self, map_id: str) -> None:
        """Forget ``map_id`` (after a delete)."""
        with self._lock:
            self._solvers.pop(map_id, None)

    def _lookup(self, map_id: str) -> SurfaceSolver | None:
        with self._lock:
            solver = self._solvers.get(map_id)
            if solver is not None:
                self._solvers.move_to_end(map_id)
            return solver
