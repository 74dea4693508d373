"""Pictures of stored maps: the hillshade PNG, and the viewer page's static files.

Rendering runs in a worker thread.  The PNGs of the last few (map, width) pairs are
kept (map ids are content-derived, so a kept picture never goes stale), and so is the
:class:`planner.terrain.shade.Shading` of the last few maps (the light at each vertex:
every other width of the map starts from it).  A map whose solver is in the solver
cache is drawn from the terrain that solver holds (read only), not loaded again.  The
PNG is compressed in pieces on two threads (:mod:`service.usecases.png`).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from importlib import resources

from planner.terrain import TerrainMesh
from planner.terrain.shade import Shading, hillshade_indexed, shading
from service.compute.solvers import SolverCache
from service.store.maps import MapStore
from service.usecases.png import encode_indexed

__all__ = ["STATIC_FILES", "HillshadeCache", "static_file"]

STATIC_FILES = {"viewer.html": "text/html; charset=utf-8",
                "viewer.js": "text/javascript; charset=utf-8",
                "terrain.js": "text/javascript; charset=utf-8",
                "viewer.css": "text/css; charset=utf-8"}
"""The viewer's files (in ``service/static``) and their media types."""

_ENCODE_THREADS = 2  # pieces of a PNG compressed side by side (zlib releases the GIL)


class HillshadeCache:
    """PNG pictures of stored maps, the ``size`` most recent kept, and the shading of
    the ``maps`` most recent maps.

    Parameters
    ----------
    store : MapStore
    size : int
    solvers : SolverCache, optional
        Whose loaded terrains are drawn instead of loading the map again.
    maps : int
        Shadings kept (each holds its map's vertex and face arrays).
    """

    def __init__(self, store: MapStore, size: int = 16, *, solvers: SolverCache | None = None,
                 maps: int = 2) -> None:
        self._store = store
        self._size = size
        self._solvers = solvers
        self._maps = maps
        self._lock = threading.Lock()
        self._png: OrderedDict[tuple[str, int], bytes] = OrderedDict()
        self._shading: OrderedDict[str, Shading] = OrderedDict()

    def png(self, map_id: str, width: int) -> bytes:
        """The shaded picture of ``map_id``, ``width`` pixels across, as PNG bytes
        (raises MapNotFound, or InvalidInput for a width out of range)."""
        self._store.get(map_id)  # still stored
        key = (map_id, width)
        with self._lock:
            if key in self._png:
                self._png.move_to_end(key)
                return self._png[key]
        index, palette = hillshade_indexed(self._shading_of(map_id), width,
                                           threads=_ENCODE_THREADS)
        data = encode_indexed(index, palette, level=1, threads=_ENCODE_THREADS)
        with self._lock:
            self._png[key] = data
            while len(self._png) > self._size:
                self._png.popitem(last=False)
        return data

    def _shading_of(self, map_id: str) -> Shading:
        """The kept shading of ``map_id``, or a new one from its terrain."""
        with self._lock:
            kept = self._shading.get(map_id)
            if kept is not None:
                self._shading.move_to_end(map_id)
                return kept
        terrain = None if self._solvers is None else self._solvers.loaded_terrain(map_id)
        if terrain is None:
            _, arrays = self._store.load_arrays(map_id)
            terrain = TerrainMesh.from_arrays(arrays)
        made = shading(terrain)
        with self._lock:
            self._shading[map_id] = made
            while len(self._shading) > self._maps:
                self._shading.popitem(last=False)
        return made

    def evict(self, map_id: str) -> None:
        """Forget the pictures of ``map_id`` (after a delete)."""
        with self._lock:
            for key in [k for k in self._png if k[0] == map_id]:
                del self._png[key]
            self._shading.pop(map_id, None)


def static_file(name: str) -> bytes:
    """The bytes of one of :data:`STATIC_FILES` (shipped as package data)."""
    return resources.files("service").joinpath("static", name).read_bytes()
