"""Uploading maps: parse, content id, limits, meshing, storing.

Runs in a worker thread (parsing a large body and meshing are CPU-bound).
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from planner.terrain import (
    TerrainMesh,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)
from schemas.maps import Bounds, MapCreate, MapMeta, Obstacle
from service.compute.progress import NO_PROGRESS, Progress
from service.core.errors import TooBig, invalid_input
from service.core.settings import Settings
from service.store.maps import MapStore

__all__ = ["Upload", "build_terrain", "content_id", "create_map", "parse_map_create",
           "store_map"]

_ID_SCHEME = b"surfplan-map-v1"

Source = Literal["heightmap", "points", "mesh"]


@dataclass(frozen=True, eq=False)
class Upload:
    """A terrain to store, as arrays: from a JSON body or from a terrain file.

    Exactly the arrays of ``source`` are set: ``z`` (rows, cols) float64 with
    ``spacing`` ``(dx, dy)``, ``origin`` ``(2,)`` and optionally ``valid`` (rows, cols)
    bool (``False``: nodata); or ``points`` (K, 3) float64; or ``vertices`` (N, 3)
    float64 with ``faces`` (M, 3) int64.  Arrays are checked by :mod:`planner.terrain`.
    """

    source: Source
    name: str | None = None
    obstacles: Sequence[Obstacle] = ()
    max_slope_deg: float | None = None
    z: NDArray[np.float64] | None = None
    spacing: tuple[float, float] | None = None
    origin: NDArray[np.float64] | None = None
    valid: NDArray[np.bool_] | None = None
    points: NDArray[np.float64] | None = None
    vertices: NDArray[np.float64] | None = None
    faces: NDArray[np.int64] | None = None

    @classmethod
    def from_request(cls, request: MapCreate) -> Upload:
        """The arrays of a validated ``POST /v1/maps`` body."""
        common: dict[str, Any] = {"name": request.name, "obstacles": request.obstacles,
                                  "max_slope_deg": request.max_slope_deg}
        if request.heightmap is not None:
            hm = request.heightmap
            dx, dy = (hm.spacing, hm.spacing) if isinstance(hm.spacing, float | int) \
                else hm.spacing
            return cls("heightmap", z=np.asarray(hm.z, dtype=np.float64),
                       spacing=(float(dx), float(dy)),
                       origin=np.asarray(hm.origin, dtype=np.float64), **common)
        if request.points is not None:
            return cls("points", points=_float_rows(request.points, 3), **common)
        assert request.mesh is not None
        return cls("mesh", vertices=_float_rows(request.mesh.vertices, 3),
                   faces=np.asarray(request.mesh.faces, dtype=np.int64).reshape(-1, 3),
                   **common)

    @property
    def n_samples(self) -> int:
        """Terrain vertices given (before meshing)."""
        if self.z is not None:
            return int(self.z.size)
        if self.points is not None:
            return len(self.points)
        assert self.vertices is not None
        return len(self.vertices)


def parse_map_create(body: bytes) -> MapCreate:
    """Validate a raw JSON body as :class:`MapCreate` (errors as :class:`InvalidInput`)."""
    try:
        return MapCreate.model_validate_json(body)
    except ValidationError as exc:
        raise invalid_input(exc, ("body",)) from None


def content_id(upload: Upload) -> str:
    """``m_`` + 12 hex digits of a sha256 over the canonicalised upload.

    Canonical form: every number as float64 (``1`` and ``1.0`` agree, ``-0.0`` is
    ``0.0``), spacing as ``[dx, dy]``, origin filled in, in a fixed field order.  A
    nodata mask (terrain files only) adds the mask, with the nodata heights as 0.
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

    text("name", upload.name)
    text("source", upload.source)
    if upload.source == "heightmap":
        assert upload.z is not None
        nodata = None if upload.valid is None or upload.valid.all() else ~upload.valid
        array("z", upload.z if nodata is None else np.where(nodata, 0.0, upload.z))
        array("spacing", upload.spacing)
        array("origin", upload.origin)
        if nodata is not None:
            array("nodata", nodata, np.uint8)
    elif upload.source == "points":
        array("points", upload.points)
    else:
        array("vertices", upload.vertices)
        array("faces", upload.faces, np.int64)
    array("n_obstacles", [len(upload.obstacles)], np.int64)
    for obstacle in upload.obstacles:
        text("obstacle_id", obstacle.id)
        array("polygon", _xy(obstacle.polygon))
    text("max_slope_deg", None if upload.max_slope_deg is None else repr(upload.max_slope_deg))
    return "m_" + h.hexdigest()[:12]


def build_terrain(upload: Upload) -> TerrainMesh:
    """Mesh the upload with :mod:`planner.terrain` (raises InvalidMesh/InvalidInput)."""
    obstacles = [_xy(o.polygon) for o in upload.obstacles]
    if upload.source == "heightmap":
        assert upload.z is not None and upload.spacing is not None and upload.origin is not None
        return terrain_from_heightmap(upload.z, upload.spacing, tuple(upload.origin),
                                      obstacles=obstacles, max_slope_deg=upload.max_slope_deg,
                                      valid=upload.valid)
    if upload.source == "points":
        assert upload.points is not None
        return terrain_from_points(upload.points, obstacles=obstacles,
                                   max_slope_deg=upload.max_slope_deg)
    assert upload.vertices is not None and upload.faces is not None
    return terrain_from_mesh(upload.vertices, upload.faces, obstacles=obstacles,
                             max_slope_deg=upload.max_slope_deg)


def create_map(store: MapStore, settings: Settings, body: bytes,
               progress: Progress = NO_PROGRESS) -> tuple[MapMeta, bool]:
    """Parse, mesh and store a JSON upload; ``(metadata, created)``, idempotent by content."""
    request = parse_map_create(body)
    _check_size(request, settings)
    return store_map(store, settings, Upload.from_request(request), progress)


def store_map(store: MapStore, settings: Settings, upload: Upload,
              progress: Progress = NO_PROGRESS) -> tuple[MapMeta, bool]:
    """Mesh and store an upload unless its content is stored; ``(metadata, created)``."""
    progress.phase("meshing")
    _check_samples(upload.n_samples + sum(len(o.polygon) for o in upload.obstacles), settings)
    map_id = content_id(upload)
    with store.lock(map_id):
        if store.exists(map_id):
            return store.get(map_id), False
        terrain = build_terrain(upload)
        progress.advance(0.9)
        if terrain.n_vertices > settings.max_map_vertices:
            raise TooBig(f"the meshed map has {terrain.n_vertices} vertices; the limit is "
                         f"{settings.max_map_vertices}",
                         {"limit": "max_map_vertices", "max": settings.max_map_vertices,
                          "got": terrain.n_vertices})
        lo, hi = terrain.bounds()
        meta = MapMeta(
            map_id=map_id, name=upload.name, vertices=terrain.n_vertices,
            faces=terrain.n_faces, passable_faces=terrain.n_passable,
            obstacles=len(upload.obstacles),
            bounds=Bounds(min=lo.tolist(), max=hi.tolist()),
            created_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            source=upload.source,
        )
        store.put(meta, terrain.to_arrays())
    return meta, True


def _check_size(request: MapCreate, settings: Settings) -> None:
    """The limit on the parsed body, before any array is built."""
    if request.heightmap is not None:
        n = len(request.heightmap.z) * len(request.heightmap.z[0])
    elif request.points is not None:
        n = len(request.points)
    else:
        assert request.mesh is not None
        n = len(request.mesh.vertices)
    _check_samples(n + sum(len(o.polygon) for o in request.obstacles), settings)


def _check_samples(n: int, settings: Settings) -> None:
    if n > settings.max_map_vertices:
        raise TooBig(f"the map has {n} vertices (terrain and obstacles); the limit is "
                     f"{settings.max_map_vertices}",
                     {"limit": "max_map_vertices", "max": settings.max_map_vertices, "got": n})


def _float_rows(rows: list[list[float]], width: int) -> NDArray[np.float64]:
    """``(K, width)`` float64 of request rows (all of that width, by the schema)."""
    return np.asarray(rows, dtype=np.float64).reshape(-1, width)


def _xy(points: list[list[float]]) -> NDArray[np.float64]:
    """``(K, 2)`` xy of request points given as ``[x, y]`` or ``[x, y, z]``."""
    return np.array([p[:2] for p in points], dtype=np.float64).reshape(-1, 2)
