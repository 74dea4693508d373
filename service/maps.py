"""Uploading maps: parse, content id, limits, meshing, storing.

Runs in a worker thread (parsing a large body and meshing are CPU-bound).
"""

from __future__ import annotations

import hashlib
import struct
import time
from typing import Any

import numpy as np
from fastapi.exceptions import RequestValidationError
from numpy.typing import NDArray
from pydantic import ValidationError

from planner.terrain import (
    TerrainMesh,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)
from schemas.maps import Bounds, MapCreate, MapMeta
from service.errors import TooBig
from service.progress import NO_PROGRESS, Progress
from service.settings import Settings
from service.store import MapStore

__all__ = ["build_terrain", "content_id", "create_map", "parse_map_create", "store_map"]

_ID_SCHEME = b"surfplan-map-v1"


def parse_map_create(body: bytes) -> MapCreate:
    """Validate a raw JSON body as :class:`MapCreate` (errors as FastAPI's 422)."""
    try:
        return MapCreate.model_validate_json(body)
    except ValidationError as exc:
        raise RequestValidationError(
            [{**err, "loc": ("body", *err["loc"])}
             for err in exc.errors(include_url=False, include_input=False)]
        ) from None


def content_id(request: MapCreate) -> str:
    """``m_`` + 12 hex digits of a sha256 over the canonicalised upload.

    Canonical form: every number as float64 (``1`` and ``1.0`` agree, ``-0.0`` is
    ``0.0``), spacing as ``[dx, dy]``, origin filled in, in a fixed field order.
    """
    h = hashlib.sha256(_ID_SCHEME)

    def text(tag: str, value: str | None) -> None:
        data = b"\x00" if value is None else b"\x01" + value.encode()
        h.update(tag.encode() + struct.pack(">Q", len(data)) + data)

    def array(tag: str, values: Any, dtype: type = np.float64) -> None:
        arr: NDArray[Any] = np.ascontiguousarray(np.asarray(values, dtype=dtype))
        if dtype is np.float64:
            arr = arr + 0.0
        arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
        h.update(tag.encode() + struct.pack(">Q", arr.ndim)
                 + struct.pack(f">{arr.ndim}Q", *arr.shape) + arr.tobytes())

    text("name", request.name)
    text("source", request.source)
    if request.heightmap is not None:
        spacing = request.heightmap.spacing
        array("z", request.heightmap.z)
        array("spacing", [spacing, spacing] if isinstance(spacing, float) else spacing)
        array("origin", request.heightmap.origin)
    elif request.points is not None:
        array("points", request.points)
    elif request.mesh is not None:
        array("vertices", request.mesh.vertices)
        array("faces", request.mesh.faces, np.int64)
    array("n_obstacles", [len(request.obstacles)], np.int64)
    for obstacle in request.obstacles:
        text("obstacle_id", obstacle.id)
        array("polygon", _xy(obstacle.polygon))
    text("max_slope_deg", None if request.max_slope_deg is None else repr(request.max_slope_deg))
    return "m_" + h.hexdigest()[:12]


def build_terrain(request: MapCreate) -> TerrainMesh:
    """Mesh the upload with :mod:`planner.terrain` (raises InvalidMesh/InvalidInput)."""
    obstacles = [_xy(o.polygon) for o in request.obstacles]
    if request.heightmap is not None:
        hm = request.heightmap
        return terrain_from_heightmap(np.asarray(hm.z, dtype=np.float64), hm.spacing,
                                      tuple(hm.origin), obstacles=obstacles,
                                      max_slope_deg=request.max_slope_deg)
    if request.points is not None:
        return terrain_from_points(np.asarray(request.points, dtype=np.float64),
                                   obstacles=obstacles, max_slope_deg=request.max_slope_deg)
    assert request.mesh is not None
    return terrain_from_mesh(np.asarray(request.mesh.vertices, dtype=np.float64),
                             np.asarray(request.mesh.faces, dtype=np.int64),
                             obstacles=obstacles, max_slope_deg=request.max_slope_deg)


def create_map(store: MapStore, settings: Settings, body: bytes,
               progress: Progress = NO_PROGRESS) -> tuple[MapMeta, bool]:
    """Parse, mesh and store an upload; ``(metadata, created)``, idempotent by content."""
    return store_map(store, settings, parse_map_create(body), progress)


def store_map(store: MapStore, settings: Settings, request: MapCreate,
              progress: Progress = NO_PROGRESS) -> tuple[MapMeta, bool]:
    """Mesh and store a parsed upload; ``(metadata, created)``, idempotent by content."""
    progress.phase("meshing")
    _check_size(request, settings)
    map_id = content_id(request)
    with store.lock(map_id):
        if store.exists(map_id):
            return store.get(map_id), False
        terrain = build_terrain(request)
        progress.advance(0.9)
        if terrain.n_vertices > settings.max_map_vertices:
            raise TooBig(f"the meshed map has {terrain.n_vertices} vertices; the limit is "
                         f"{settings.max_map_vertices}",
                         {"limit": "max_map_vertices", "max": settings.max_map_vertices,
                          "got": terrain.n_vertices})
        lo, hi = terrain.bounds()
        meta = MapMeta(
            map_id=map_id, name=request.name, vertices=terrain.n_vertices,
            faces=terrain.n_faces, passable_faces=terrain.n_passable,
            obstacles=len(request.obstacles),
            bounds=Bounds(min=lo.tolist(), max=hi.tolist()),
            created_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            source=request.source,
        )
        store.put(meta, terrain.to_arrays())
    return meta, True


def _check_size(request: MapCreate, settings: Settings) -> None:
    if request.heightmap is not None:
        n = len(request.heightmap.z) * len(request.heightmap.z[0])
    elif request.points is not None:
        n = len(request.points)
    else:
        assert request.mesh is not None
        n = len(request.mesh.vertices)
    n += sum(len(o.polygon) for o in request.obstacles)
    if n > settings.max_map_vertices:
        raise TooBig(f"the map has {n} vertices (terrain and obstacles); the limit is "
                     f"{settings.max_map_vertices}",
                     {"limit": "max_map_vertices", "max": settings.max_map_vertices, "got": n})


def _xy(points: list[list[float]]) -> NDArray[np.float64]:
    """``(K, 2)`` xy of request points given as ``[x, y]`` or ``[x, y, z]``."""
    return np.array([p[:2] for p in points], dtype=np.float64).reshape(-1, 2)
