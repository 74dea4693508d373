"""Prepared :class:`planner.geodesic.SurfaceSolver` objects, one per map, in a bounded LRU.

A miss loads the map from the store (checksum verified) and prepares its solver; two
requests missing on the same map at once prepare it once.  Called from worker threads.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

from planner.errors import PlannerError
from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh
from service.errors import ServiceError
from service.metrics import Metrics
from service.store import MapStore

__all__ = ["SolverCache"]


class SolverCache:
    """LRU of prepared solvers keyed by map id.

    Parameters
    ----------
    store : MapStore
    size : int
        Solvers kept; the least recently used is dropped first.
    metrics : Metrics
    """

    def __init__(self, store: MapStore, size: int, metrics: Metrics) -> None:
        self._store = store
        self._size = size
        self._metrics = metrics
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
        self._store.get(map_id)  # the entry must still be stored and intact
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
                solver = SurfaceSolver(TerrainMesh.from_arrays(arrays))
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
