"""Pictures of stored maps: the hillshade PNG, and the viewer page's static files.

Rendering runs in a worker thread; the PNGs of the last few (map, width) pairs are
kept (map ids are content-derived, so a kept picture never goes stale).
"""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from importlib import resources

from PIL import Image

from planner.terrain import TerrainMesh, hillshade
from service.store.maps import MapStore

__all__ = ["STATIC_FILES", "HillshadeCache", "static_file"]

STATIC_FILES = {"viewer.html": "text/html; charset=utf-8",
                "viewer.js": "text/javascript; charset=utf-8",
                "viewer.css": "text/css; charset=utf-8"}
"""The viewer's files (in ``service/static``) and their media types."""


class HillshadeCache:
    """PNG pictures of stored maps, the ``size`` most recent kept.

    Parameters
    ----------
    store : MapStore
    size : int
    """

    def __init__(self, store: MapStore, size: int = 16) -> None:
        self._store = store
        self._size = size
        self._lock = threading.Lock()
        self._png: OrderedDict[tuple[str, int], bytes] = OrderedDict()

    def png(self, map_id: str, width: int) -> bytes:
        """The shaded picture of ``map_id``, ``width`` pixels across, as PNG bytes
        (raises MapNotFound, or InvalidInput for a width out of range)."""
        self._store.get(map_id)  # still stored
        key = (map_id, width)
        with self._lock:
            if key in self._png:
                self._png.move_to_end(key)
                return self._png[key]
        _, arrays = self._store.load_arrays(map_id)
        rgba = hillshade(TerrainMesh.from_arrays(arrays), width)
        buffer = io.BytesIO()
        Image.fromarray(rgba, "RGBA").save(buffer, "PNG")
        data = buffer.getvalue()
        with self._lock:
            self._png[key] = data
            while len(self._png) > self._size:
                self._png.popitem(last=False)
        return data

    def evict(self, map_id: str) -> None:
        """Forget the pictures of ``map_id`` (after a delete)."""
        with self._lock:
            for key in [k for k in self._png if k[0] == map_id]:
                del self._png[key]


def static_file(name: str) -> bytes:
    """The bytes of one of :data:`STATIC_FILES` (shipped as package data)."""
    return resources.files("service").joinpath("static", name).read_bytes()
