"""Prepared :class:`planner.geodesic.SurfaceSolver` objects, one per map and robot profile,
in a bounded LRU.

A miss loads the map from the store (checksum verified) and its prepared arrays, kept
beside it by :class:`service.prepared.PreparedStore` (checked the same way); only when
those are missing or damaged is the solver prepared afresh, and its arrays are then
written back in the background.  Two requests missing on the same map at once prepare
it once; :meth:`SolverCache.prepare_soon` starts that right after an upload.  The LRU is
bounded both in solvers and in bytes.  A robot profile's solver is
prepared the same way, once, from the map's own (cached) terrain restricted by
:func:`planner.terrain.profile_surface`.  Called from worker threads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict

from planner.errors import PlannerError
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile, TerrainMesh, profile_surface
from service.errors import ServiceError
from service.metrics import Metrics
from service.prepared import PreparedStore
from service.store import MapStore

__all__ = ["SolverCache"]

log = logging.getLogger("surfplan.solvers")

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

    def __init__(self, store: MapStore, size: int, metrics: Metrics, *,
                 max_bytes: int | None = None) -> None:
        self._store = store
        self._prepared = PreparedStore(store)
        self._size = size
        self._max_bytes = max_bytes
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
            return self._bytes_locked()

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
                while len(self._solvers) > self._size or (
                        len(self._solvers) > 1 and self._max_bytes is not None and
                        self._bytes_locked() > self._max_bytes):
                    self._solvers.popitem(last=False)
                self._building.pop(key, None)
        return solver

    def prepare_soon(self, map_id: str) -> None:
        """Prepare ``map_id``'s solver in the background (after an upload), so the first
        request on it finds it ready or being prepared."""
        def run() -> None:
            try:
                self.get(map_id)
            except Exception:  # the map may be gone again; a request will say so
                log.debug("background preparation of %s failed", map_id, exc_info=True)

        threading.Thread(target=run, name=f"prepare-{map_id}", daemon=True).start()

    def _bytes_locked(self) -> int:
        unique = {id(s): s for s in self._solvers.values()}
        return sum(int(getattr(s, "nbytes", 0)) for s in unique.values())

    def evict(self, map_id: str) -> None:
        """Forget ``map_id`` and every profile of it (after a delete)."""
        with self._lock:
            for key in [k for k in self._solvers if k[0] == map_id]:
                del self._solvers[key]
        self._prepared.delete(map_id)

    def _prepare(self, map_id: str) -> SurfaceSolver:
        """Load ``map_id`` from the store and prepare its solver (a cache miss)."""
        self._metrics.cache_misses.inc()
        started = time.perf_counter()
        _, arrays = self._store.load_arrays(map_id)
        try:
            terrain = TerrainMesh.from_arrays(arrays)
        except (PlannerError, KeyError, ValueError) as exc:
            raise ServiceError(f"stored map {map_id} could not be prepared: {exc}",
                               {"map_id": map_id}) from exc
        prepared = self._prepared.load(map_id)
        solver = None
        if prepared is not None:
            try:
                solver = SurfaceSolver(terrain, prepared=prepared)
            except ValueError as exc:
                log.warning("prepared arrays of map %s do not fit it (%s); rebuilding them",
                            map_id, exc)
                self._prepared.delete(map_id)
        if solver is None:
            try:
                solver = SurfaceSolver(terrain)
            except (PlannerError, KeyError, ValueError) as exc:
                raise ServiceError(f"stored map {map_id} could not be prepared: {exc}",
                                   {"map_id": map_id}) from exc
            # written beside the map in the background: the request does not wait for it
            threading.Thread(target=self._keep, args=(map_id, solver), daemon=True,
                             name=f"keep-{map_id}").start()
        self._metrics.solver_build.observe(time.perf_counter() - started)
        return solver

    def _keep(self, map_id: str, solver: SurfaceSolver) -> None:
        try:
            if self._store.exists(map_id):
                self._prepared.put(map_id, solver.prepared_arrays())
        except Exception:  # a map deleted meanwhile, a full disk: the next miss rebuilds
            log.warning("could not keep the prepared arrays of map %s", map_id, exc_info=True)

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
