"""Prepared :class:`planner.geodesic.SurfaceSolver` objects, one per map and robot profile,
in a bounded LRU.

A miss loads the map from the store (checksum verified) and prepares its solver; two
requests missing on the same map at once prepare it once.  A robot profile's solver is
prepared the same way, once, from the map's own (cached) terrain restricted by
:func:`planner.terrain.profile_surface`.  Called from worker threads.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

from planner.errors import PlannerError
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile, TerrainMesh, profile_surface
from service.errors import ServiceError
from service.metrics import Metrics
from service.store import MapStore

__all__ = ["SolverCache"]

_Key = tuple[str, Profile | None]  # (map id, profile); None: the map as stored


class SolverCache:
    """LRU of prepared solvers keyed by map id and robot profile.

    Every (map, profile) surface takes one place in the LRU and is counted in
    :attr:`nbytes`; a profile that restricts nothing (:attr:`Profile.unrestricted`)
    is the map itself, and a profile that closes nothing on this map shares the
    map's solver.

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
        self._solvers: OrderedDict[_Key, SurfaceSolver] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[_Key, threading.Lock] = {}

    def __len__(self) -> int:
        with self._lock:
            return len(self._solvers)

    @property
    def nbytes(self) -> int:
        """Memory of the cached precomputations (a solver shared by two keys counted once)."""
        with self._lock:
            unique = {id(s): s for s in self._solvers.values()}
            return sum(int(getattr(s, "nbytes", 0)) for s in unique.values())

    def get(self, map_id: str, profile: Profile | None = None) -> SurfaceSolver:
        """The prepared solver of ``map_id`` for ``profile`` (default: the map as stored).

        Raises MapNotFound if the map is not stored.
        """
        self._store.get(map_id)  # the entry must still be stored and intact
        key: _Key = (map_id, None if profile is None or profile.unrestricted else profile)
        solver = self._lookup(key)
        if solver is not None:
            self._metrics.cache_hits.inc()
            return solver
        with self._lock:
            build_lock = self._building.setdefault(key, threading.Lock())
        with build_lock:
            solver = self._lookup(key)
            if solver is not None:
                self._metrics.cache_hits.inc()
                return solver
            if key[1] is not None:
                solver = self._prepare_profile(map_id, key[1])
            else:
                solver = self._prepare(map_id)
            with self._lock:
                self._solvers[key] = solver
                while len(self._solvers) > self._size:
                    self._solvers.popitem(last=False)
                self._building.pop(key, None)
        return solver

    def evict(self, map_id: str) -> None:
        """Forget ``map_id`` and every profile of it (after a delete)."""
        with self._lock:
            for key in [k for k in self._solvers if k[0] == map_id]:
                del self._solvers[key]

    def _prepare(self, map_id: str) -> SurfaceSolver:
        """Load ``map_id`` from the store and prepare its solver (a cache miss)."""
        self._metrics.cache_misses.inc()
        started = time.perf_counter()
        _, arrays = self._store.load_arrays(map_id)
        try:
            solver = SurfaceSolver(TerrainMesh.from_arrays(arrays))
        except (PlannerError, KeyError, ValueError) as exc:
            raise ServiceError(f"stored map {map_id} could not be prepared: {exc}",
                               {"map_id": map_id}) from exc
        self._metrics.solver_build.observe(time.perf_counter() - started)
        return solver

    def _prepare_profile(self, map_id: str, profile: Profile) -> SurfaceSolver:
        """Prepare the solver of ``profile``'s surface of ``map_id`` (a cache miss).

        The map's own solver (from the cache, or prepared now) gives the terrain; a
        profile that closes nothing on this map shares that solver.
        """
        base = self.get(map_id)
        self._metrics.cache_misses.inc()
        started = time.perf_counter()
        surface = profile_surface(base.terrain, max_slope_deg=profile.max_slope_deg,
                                  clearance=profile.clearance)
        solver = base if surface is base.terrain else SurfaceSolver(surface)
        self._metrics.solver_build.observe(time.perf_counter() - started)
        return solver

    def _lookup(self, key: _Key) -> SurfaceSolver | None:
        with self._lock:
            solver = self._solvers.get(key)
            if solver is not None:
                self._solvers.move_to_end(key)
            return solver
