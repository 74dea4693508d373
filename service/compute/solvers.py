"""Prepared :class:`planner.geodesic.SurfaceSolver` objects, one per map and robot profile,
in a bounded LRU.

A miss loads the map from the store (checksum verified) and its prepared arrays, kept
beside it by :class:`service.store.prepared.PreparedStore` (checked the same way); only when
those are missing or damaged is the solver prepared afresh, and its arrays are then
written back in the background.  Two requests missing on the same map at once prepare
it once; :meth:`SolverCache.prepare_soon` starts that right after an upload.  The LRU is
bounded both in solvers and in bytes.  A robot profile's solver is
prepared the same way, once, from the map's own (cached) terrain restricted by
:func:`planner.terrain.profile_surface`.  Called from worker threads.

:meth:`SolverCache.matrix` is the one place a matrix is computed: in this process, or
by an :class:`Offloader` (the Dask cluster, :mod:`service.cluster.client`) when one is
configured and the matrix is large enough.  Every lookup checks the store first, so a
map deleted by another process sharing the data directory is not served (and its
solvers are dropped).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from contextlib import suppress
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from planner.cancel import CancelToken
from planner.errors import PlannerError
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile, TerrainMesh, profile_surface
from service.core.errors import MapNotFound, ServiceError
from service.core.metrics import Metrics
from service.store.maps import MapStore
from service.store.prepared import PreparedStore

__all__ = ["EarlyPreparation", "Offloader", "PairSearch", "SolverCache"]

log = logging.getLogger("surfplan.solvers")

_Key = tuple[str, Profile | None]  # (map id, profile); None: the map as stored
_KEEPER_NICE = 10  # the niceness of a thread writing a prepared file

PairSearch = Callable[[NDArray[np.float64], NDArray[np.float64], CancelToken],
                      NDArray[np.float64]]
"""Exact distances of point pairs ``(a[k], b[k])``, stopping when the token is set."""


class Offloader(Protocol):
    """What the solver cache asks of whatever runs searches in other processes.

    The cache hands it the matrices it :meth:`wants`; a plan's bounded matrix has it
    :meth:`prepare` the plan's surfaces and runs its exact pair searches through
    :meth:`pairs`.  Every answer is the one the embedded solver gives.
    """

    def wants(self, n_sources: int, n_destinations: int) -> bool:
        """Whether an ``(S, D)`` matrix goes to the off-loader."""
        ...

    def matrix(self, map_id: str, sources: NDArray[np.float64],
               destinations: NDArray[np.float64] | None = None, *, method: str = "extended",
               deadline: float | None = None, effort: str = "exact",
               profile: Profile | None = None) -> NDArray[np.float64]:
        """``(S, D)`` distances of snapped points on stored map ``map_id`` (``profile``'s
        surface of it when given); ``deadline`` is a ``time.monotonic()`` value."""
        ...

    def prepare(self, map_id: str, profiles: Sequence[Profile | None], *,
                timeout_s: float) -> None:
        """Prepare ``profiles``' surfaces of ``map_id`` before searches are timed
        (waiting at most ``timeout_s``)."""
        ...

    def pairs(self, map_id: str, profile: Profile | None = None) -> PairSearch:
        """The pair search on ``profile``'s surface of ``map_id``."""
        ...


class EarlyPreparation:
    """What :meth:`SolverCache.prepare_early` waits to hear: whether the map was stored."""

    _WAIT_S = 3600.0  # a write that never reports back: the preparation is dropped

    def __init__(self) -> None:
        self._done = threading.Event()
        self._stored = False

    def stored(self) -> None:
        """The map is stored: the solver joins the cache."""
        self._stored = True
        self._done.set()

    def abandon(self) -> None:
        """The map was not stored: the solver is dropped."""
        self._done.set()

    def wait(self) -> bool:
        return self._done.wait(self._WAIT_S) and self._stored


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
    threads : int, optional
        Threads each solver's matrices use (default: the solver's own default).
    cluster : Offloader, optional
        Where large matrices go (None: every matrix is computed here).
    """

    def __init__(self, store: MapStore, size: int, metrics: Metrics, *,
                 max_bytes: int | None = None, threads: int | None = None,
                 cluster: Offloader | None = None) -> None:
        self._store = store
        self._prepared = PreparedStore(store)
        self._prepared.remove_stale()
        self._size = size
        self._max_bytes = max_bytes
        self._metrics = metrics
        self._threads = threads
        self.cluster = cluster
        self._solvers: OrderedDict[_Key, SurfaceSolver] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[_Key, threading.Lock] = {}
        self._keepers: list[threading.Thread] = []  # prepared files being written

    def __len__(self) -> int:
        with self._lock:
            return len(self._solvers)

    @property
    def store(self) -> MapStore:
        """The map store the solvers are loaded from."""
        return self._store

    @property
    def nbytes(self) -> int:
        """Memory of the cached precomputations (a solver shared by two keys counted once)."""
        with self._lock:
            return self._bytes_locked()

    def get(self, map_id: str, profile: Profile | None = None, *,
            counted: bool = True) -> SurfaceSolver:
        """The prepared solver of ``map_id`` for ``profile`` (default: the map as stored).

        ``counted=False``: not a request's lookup (a prefetch), left out of the hit and
        miss counts.  Raises MapNotFound if the map is not stored.
        """
        try:
            self._store.get(map_id)  # the entry must still be stored and intact
        except MapNotFound:
            self.evict(map_id)
            raise
        key: _Key = (map_id, None if profile is None or profile.unrestricted else profile)
        solver = self._lookup(key)
        if solver is not None:
            if counted:
                self._metrics.cache_hits.inc()
            return solver
        with self._lock:
            build_lock = self._building.setdefault(key, threading.Lock())
        with build_lock:
            solver = self._lookup(key)
            if solver is not None:
                if counted:
                    self._metrics.cache_hits.inc()
                return solver
            if counted:
                self._metrics.cache_misses.inc()
            if key[1] is not None:
                solver = self._prepare_profile(map_id, key[1])
            else:
                solver = self._prepare(map_id)
            self._insert(key, solver)
        return solver

    def loaded_terrain(self, map_id: str) -> TerrainMesh | None:
        """The terrain of ``map_id``'s solver (the map as stored) when the cache holds it,
        else None: nothing is loaded or prepared, nor counted.  Read only."""
        with self._lock:
            solver = self._solvers.get((map_id, None))
        return None if solver is None else solver.terrain

    def _insert(self, key: _Key, solver: SurfaceSolver) -> None:
        """Put a prepared solver in the LRU (its builder holds the key's build lock)."""
        with self._lock:
            self._solvers[key] = solver
            while len(self._solvers) > self._size or (
                    len(self._solvers) > 1 and self._max_bytes is not None and
                    self._bytes_locked() > self._max_bytes):
                self._solvers.popitem(last=False)
            self._building.pop(key, None)

    def prepare_soon(self, map_id: str) -> None:
        """Prepare ``map_id``'s solver in the background (after an upload), so the first
        request on it finds it ready or being prepared."""
        with self._lock:  # prepared while the upload wrote it (prepare_early): nothing to do
            if (map_id, None) in self._solvers or (map_id, None) in self._building:
                return

        def run() -> None:
            try:
                self.get(map_id)
            except Exception:  # the map may be gone again; a request will say so
                log.debug("background preparation of %s failed", map_id, exc_info=True)

        threading.Thread(target=run, name=f"prepare-{map_id}", daemon=True).start()

    def prepare_early(self, map_id: str, terrain: TerrainMesh) -> EarlyPreparation:
        """Start preparing ``map_id``'s solver from its ``terrain`` in memory while the map
        is still being written (an upload); it joins the cache once the caller says the
        map is stored, and is dropped if the write fails.

        A request on the map meanwhile waits for this preparation instead of starting
        its own (it holds the map's build lock from before this returns).  Saves the
        upload's first route the reload of the map and the wait for the write.
        """
        key: _Key = (map_id, None)
        with self._lock:
            build_lock = self._building.setdefault(key, threading.Lock())
        early = EarlyPreparation()
        holding = threading.Event()

        def run() -> None:
            with build_lock:
                holding.set()
                if self._lookup(key) is not None:
                    return
                started = time.perf_counter()
                try:
                    solver = SurfaceSolver(terrain, threads=self._threads)
                except Exception:  # a request will prepare it (and say what is wrong)
                    log.debug("early preparation of %s failed", map_id, exc_info=True)
                    return
                if not early.wait() or not self._store.exists(map_id):
                    with self._lock:  # the write failed: nothing to cache
                        self._building.pop(key, None)
                    return
                self._metrics.cache_misses.inc()  # a preparation, as a miss's
                self._metrics.solver_build.observe(time.perf_counter() - started)
                self._insert(key, solver)
                self._start_keeper(map_id, solver)

        threading.Thread(target=run, name=f"prepare-early-{map_id}", daemon=True).start()
        holding.wait()
        return early

    def prefetch(self, count: int, after: Callable[[], object] | None = None) -> None:
        """Load the prepared solvers of the ``count`` most recently used maps in the
        background (at start: the first requests after a restart find them ready).

        At most the cache's size; the oldest of them is loaded first, so the most recent
        ends up the last to be evicted.  ``after`` is called first, in the background
        thread (the service waits for its path kernels: a prepared file of an older
        format is rebuilt, and that must not compile them in the server).
        """
        chosen = self._prepared.recent()[:min(count, self._size)]
        if not chosen:
            return

        def run() -> None:
            if after is not None:
                after()
            for map_id in reversed(chosen):
                try:
                    self.get(map_id, counted=False)
                except Exception:  # a map gone or damaged: a request will say so
                    log.debug("prefetching %s failed", map_id, exc_info=True)

        threading.Thread(target=run, name="prefetch-solvers", daemon=True).start()

    def close(self, timeout_s: float = 60.0) -> None:
        """Let the prepared files being written finish (at most ``timeout_s``), so a
        restart right after an upload loads its map instead of preparing it again."""
        end = time.monotonic() + timeout_s
        with self._lock:
            keepers = list(self._keepers)
        for keeper in keepers:
            keeper.join(max(end - time.monotonic(), 0.0))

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
                solver = SurfaceSolver(terrain, prepared=prepared, threads=self._threads)
            except ValueError as exc:
                log.warning("prepared arrays of map %s do not fit it (%s); rebuilding them",
                            map_id, exc)
                self._prepared.delete(map_id)
        if solver is None:
            try:
                solver = SurfaceSolver(terrain, threads=self._threads)
            except (PlannerError, KeyError, ValueError) as exc:
                raise ServiceError(f"stored map {map_id} could not be prepared: {exc}",
                                   {"map_id": map_id}) from exc
            self._start_keeper(map_id, solver)
        self._metrics.solver_build.observe(time.perf_counter() - started)
        return solver

    def _start_keeper(self, map_id: str, solver: SurfaceSolver) -> None:
        """Write the prepared arrays beside the map in the background (no request waits)."""
        keeper = threading.Thread(target=self._keep, args=(map_id, solver), daemon=True,
                                  name=f"keep-{map_id}")
        with self._lock:  # started before close() can see it (it joins what it sees)
            keeper.start()
            self._keepers = [t for t in self._keepers if t.is_alive()] + [keeper]

    def _keep(self, map_id: str, solver: SurfaceSolver) -> None:
        """Write ``map_id``'s prepared arrays (its own thread), letting the requests
        beside it go first for the processors: on Linux a thread has its own niceness."""
        with suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), _KEEPER_NICE)
        try:
            if self._store.exists(map_id):
                self._prepared.put(map_id, solver.prepared_arrays())
        except Exception:  # a map deleted meanwhile, a full disk: the next miss rebuilds
            log.warning("could not keep the prepared arrays of map %s", map_id, exc_info=True)

    def matrix(self, map_id: str, solver: SurfaceSolver, sources: NDArray[np.float64],
               destinations: NDArray[np.float64] | None = None, *, method: str = "extended",
               deadline: float | None = None, effort: str = "exact",
               progress: Callable[[float], None] | None = None,
               profile: Profile | None = None) -> NDArray[np.float64]:
        """``(S, D)`` distances between snapped points of ``map_id`` (``solver`` is its own).

        Computed by ``solver`` (``profile``'s surface of the map) here, or as tasks on
        the cluster when one is configured and the matrix has at least its threshold of
        cells (the workers prepare the same surface); the answers are the same.
        ``deadline`` is a ``time.monotonic()`` value.
        """
        n_dst = len(sources) if destinations is None else len(destinations)
        if self.cluster is not None and self.cluster.wants(len(sources), n_dst):
            self._metrics.cluster_matrices.inc()
            return self.cluster.matrix(map_id, sources, destinations, method=method,
                                       deadline=deadline, effort=effort,
                                       profile=None if profile is None or profile.unrestricted
                                       else profile)
        return solver.matrix(sources, destinations, method=method, deadline=deadline,
                             effort=effort, progress=progress)

    @property
    def prepared_files(self) -> PreparedStore:
        """Where the prepared arrays of this cache's maps are kept."""
        return self._prepared

    @property
    def prepared(self) -> float:
        """Solvers prepared (cache misses) since this cache was made."""
        value = self._metrics.registry.get_sample_value("surfplan_solver_cache_misses_total")
        return float(value or 0.0)

    def _prepare_profile(self, map_id: str, profile: Profile) -> SurfaceSolver:
        """Prepare the solver of ``profile``'s surface of ``map_id`` (a cache miss).

        The map's own solver (from the cache, or prepared now) gives the terrain; a
        profile that closes nothing on this map shares that solver.
        """
        base = self.get(map_id)
        started = time.perf_counter()
        surface = profile_surface(base.terrain, max_slope_deg=profile.max_slope_deg,
                                  clearance=profile.clearance)
        solver = base if surface is base.terrain else SurfaceSolver(surface,
                                                                    threads=self._threads)
        self._metrics.solver_build.observe(time.perf_counter() - started)
        return solver

    def _lookup(self, key: _Key) -> SurfaceSolver | None:
        with self._lock:
            solver = self._solvers.get(key)
            if solver is not None:
                self._solvers.move_to_end(key)
            return solver
