"""Uploading maps: parse, content id, limits, meshing, storing.

Runs in a worker thread (parsing a large body and meshing are CPU-bound).  Validating a
JSON body is one call into pydantic that holds the GIL throughout (a few seconds for a
2000 x 2000 heightmap), so a body above :data:`OFFLOAD_BYTES` is validated and turned
into arrays in a solver process (:meth:`WorkerPool.in_process`): the same code, the same
errors, and the event loop keeps answering meanwhile.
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

from planner.errors import InvalidInput
from planner.terrain import (
    TerrainMesh,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)
from schemas.maps import Bounds, MapCreate, MapCRS, MapMeta, Obstacle
from service.compute.progress import NO_PROGRESS, Progress
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.core.errors import TooBig, invalid_input
from service.core.settings import Settings
from service.store.maps import MapStore
from service.usecases.dem import (
    DemGrid,
    cell_metres,
    check_grid_size,
    grid_geo,
    grid_terrain,
    resample,
)
from service.usecases.geo import GeoFrame, choose_frame, crs_name, parse_crs, reprojection

__all__ = ["OFFLOAD_BYTES", "Upload", "build_terrain", "content_id", "create_map",
           "parse_map_create", "read_upload", "store_map"]

OFFLOAD_BYTES = 1024 * 1024
"""JSON uploads larger than this are validated in a solver process."""

_ID_SCHEME = b"surfplan-map-v1"

Source = Literal["heightmap", "points", "mesh"]


@dataclass(frozen=True, eq=False)
class Upload:
    """A terrain to store, as arrays: from a JSON body or from a terrain file.

    Exactly the arrays of ``source`` are set: ``z`` (rows, cols) float64 (or float32,
    from a file) with ``spacing`` ``(dx, dy)``, ``origin`` ``(2,)`` and optionally
    ``valid`` (rows, cols) bool (``False``: nodata); or ``points`` (K, 3) float64; or
    ``vertices`` (N, 3) float64 with ``faces`` (M, 3) int64.  Arrays are checked by
    :mod:`planner.terrain`.  Coordinates (obstacles' too) are in ``geo.source`` when
    ``geo`` is set; ``max_error`` asks for a TIN, ``resolution`` says the grid was
    resampled to that cell size (metres).
    """

    source: Source
    name: str | None = None
    obstacles: Sequence[Obstacle] = ()
    max_slope_deg: float | None = None
    z: NDArray[np.floating[Any]] | None = None
    spacing: tuple[float, float] | None = None
    origin: NDArray[np.float64] | None = None
    valid: NDArray[np.bool_] | None = None
    points: NDArray[np.float64] | None = None
    vertices: NDArray[np.float64] | None = None
    faces: NDArray[np.int64] | None = None
    geo: GeoFrame | None = None
    max_error: float | None = None
    resolution: float | None = None

    @classmethod
    def from_request(cls, request: MapCreate) -> Upload:
        """The arrays of a validated ``POST /v1/maps`` body (a heightmap resampled when
        ``resolution`` asks)."""
        common: dict[str, Any] = {"name": request.name, "obstacles": request.obstacles,
                                  "max_slope_deg": request.max_slope_deg}
        if request.heightmap is not None:
            hm = request.heightmap
            dx, dy = (hm.spacing, hm.spacing) if isinstance(hm.spacing, float | int) \
                else hm.spacing
            z = np.asarray(hm.z, dtype=np.float64)
            origin = (float(hm.origin[0]), float(hm.origin[1]))
            grid = DemGrid(z, (float(dx), float(dy)), origin,
                           geo=grid_geo(request.crs, request.frame, origin, (dx, dy), z.shape))
            if request.resolution is not None:
                grid = resample(grid, request.resolution)
            return cls.from_grid(grid, max_error=request.max_error, **common)
        geo = _points_geo(request)
        if request.points is not None:
            return cls("points", points=_float_rows(request.points, 3), geo=geo, **common)
        assert request.mesh is not None
        return cls("mesh", vertices=_float_rows(request.mesh.vertices, 3),
                   faces=np.asarray(request.mesh.faces, dtype=np.int64).reshape(-1, 3),
                   geo=geo, **common)

    @classmethod
    def from_grid(cls, grid: DemGrid, *, max_error: float | None = None,
                  **common: Any) -> Upload:
        """A heightmap upload of a DEM grid."""
        return cls("heightmap", z=grid.z, spacing=grid.spacing,
                   origin=np.asarray(grid.origin, dtype=np.float64), valid=grid.valid,
                   geo=grid.geo, max_error=max_error, resolution=grid.resolution, **common)

    def grid(self) -> DemGrid:
        """The heightmap as a :class:`DemGrid`."""
        assert self.z is not None and self.spacing is not None and self.origin is not None
        return DemGrid(self.z, self.spacing, (float(self.origin[0]), float(self.origin[1])),
                       self.valid, self.geo, self.resolution)

    @property
    def n_samples(self) -> int:
        """Terrain vertices given (before meshing)."""
        if self.z is not None:
            return int(self.z.size)
        if self.points is not None:
            return len(self.points)
        assert self.vertices is not None
        return len(self.vertices)


def _points_geo(request: MapCreate) -> GeoFrame | None:
    """The geo-reference of a points or mesh upload (its xy bounding box's centre picks
    the frame)."""
    if request.crs is None:
        if request.frame is not None:
            raise InvalidInput("frame needs a crs: the CRS the coordinates are in",
                               {"field": "frame"})
        return None
    rows = request.points if request.points is not None else \
        (request.mesh.vertices if request.mesh is not None else [])
    xy = np.array([p[:2] for p in rows], dtype=np.float64).reshape(-1, 2)
    centre = (float(xy[:, 0].min() + xy[:, 0].max()) / 2,
              float(xy[:, 1].min() + xy[:, 1].max()) / 2)
    source = parse_crs(request.crs)
    return GeoFrame(crs_name(source), crs_name(choose_frame(source, centre, request.frame)))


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

    def grid(tag: str, values: NDArray[Any], nodata: NDArray[np.bool_] | None) -> None:
        """As ``array(tag, where(nodata, 0, values))``, a block of rows at a time (a survey
        grid is not copied whole)."""
        rows, cols = values.shape
        h.update(tag.encode() + struct.pack(">Q", 2) + struct.pack(">2Q", rows, cols))
        step = max(1, (1 << 20) // max(cols, 1))
        for lo in range(0, rows, step):
            block = np.asarray(values[lo:lo + step], dtype=np.float64) + 0.0
            if nodata is not None:
                block[nodata[lo:lo + step]] = 0.0
            h.update(np.ascontiguousarray(block, dtype="<f8").tobytes())

    text("name", upload.name)
    text("source", upload.source)
    if upload.source == "heightmap":
        assert upload.z is not None
        nodata = None if upload.valid is None or upload.valid.all() else ~upload.valid
        grid("z", upload.z, nodata)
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
    # v1.2: only when given, so the ids of v1 uploads stay what they were
    if upload.geo is not None:
        text("crs", upload.geo.source)
        text("frame", upload.geo.frame)
    if upload.max_error is not None:
        text("max_error", repr(float(upload.max_error)))
    if upload.resolution is not None:
        text("resolution", repr(float(upload.resolution)))
    return "m_" + h.hexdigest()[:12]


def build_terrain(upload: Upload, max_vertices: int | None = None) -> TerrainMesh:
    """Mesh the upload in its frame with :mod:`planner.terrain` (raises
    InvalidMesh/InvalidInput; :class:`TooBig` when a TIN needs more than
    ``max_vertices``)."""
    obstacles = [_xy(o.polygon) for o in upload.obstacles]
    if upload.source == "heightmap":
        if upload.geo is None and upload.max_error is None:
            assert upload.z is not None and upload.spacing is not None
            assert upload.origin is not None
            return terrain_from_heightmap(upload.z, upload.spacing, tuple(upload.origin),
                                          obstacles=obstacles,
                                          max_slope_deg=upload.max_slope_deg,
                                          valid=upload.valid)
        terrain, _ = grid_terrain(upload.grid(), max_error=upload.max_error,
                                  max_vertices=max_vertices or 2**62, obstacles=obstacles,
                                  max_slope_deg=upload.max_slope_deg)
        return terrain
    geo = upload.geo
    if geo is not None and geo.source != geo.frame:
        project = reprojection(geo.source, geo.frame)

        def framed(xyz: NDArray[np.float64]) -> NDArray[np.float64]:
            out = np.array(xyz, dtype=np.float64)
            out[:, :2] = project.forward(out[:, :2])
            if not np.isfinite(out).all():
                raise InvalidInput(f"some points cannot be converted from {geo.source!r} to "
                                   f"{geo.frame!r}", {"field": "crs", "crs": geo.source})
            return out

        obstacles = [framed(np.column_stack([o, np.zeros(len(o))]))[:, :2] for o in obstacles]
    else:
        def framed(xyz: NDArray[np.float64]) -> NDArray[np.float64]:
            return xyz
    if upload.source == "points":
        assert upload.points is not None
        return terrain_from_points(framed(upload.points), obstacles=obstacles,
                                   max_slope_deg=upload.max_slope_deg)
    assert upload.vertices is not None and upload.faces is not None
    return terrain_from_mesh(framed(upload.vertices), upload.faces, obstacles=obstacles,
                             max_slope_deg=upload.max_slope_deg)


def read_upload(body: bytes, settings: Settings) -> Upload:
    """Validate a raw JSON upload, check its size, and give its arrays (raises
    :class:`InvalidInput` or :class:`TooBig`)."""
    request = parse_map_create(body)
    _check_size(request, settings)
    return Upload.from_request(request)


def create_map(store: MapStore, settings: Settings, body: bytes,
               progress: Progress = NO_PROGRESS, pool: WorkerPool | None = None,
               solvers: SolverCache | None = None) -> tuple[MapMeta, bool]:
    """Parse, mesh and store a JSON upload; ``(metadata, created)``, idempotent by content.

    With ``pool``, a body above :data:`OFFLOAD_BYTES` is read in one of its solver
    processes (see the module docstring); with ``solvers``, the new map's solver is
    prepared from its mesh while the map is written.
    """
    if pool is not None and len(body) > OFFLOAD_BYTES:
        upload = pool.in_process(read_upload, body, settings)
    else:
        upload = read_upload(body, settings)
    return store_map(store, settings, upload, progress, solvers)


def store_map(store: MapStore, settings: Settings, upload: Upload,
              progress: Progress = NO_PROGRESS, solvers: SolverCache | None = None
              ) -> tuple[MapMeta, bool]:
    """Mesh and store an upload unless its content is stored; ``(metadata, created)``.

    With ``solvers``, a new map's solver is prepared from the mesh while the map is
    written (:meth:`SolverCache.prepare_early`), so its first route does not wait for
    the write and a reload."""
    progress.phase("meshing")
    if upload.source == "heightmap" and (upload.max_error is not None or
                                         upload.resolution is not None):
        assert upload.z is not None
        grid = upload.grid()
        check_grid_size(upload.z.size, cell_metres(grid.geo, grid.origin, grid.spacing,
                                                   upload.z.shape),
                        max_error=upload.max_error, max_vertices=settings.max_map_vertices,
                        max_grid_cells=settings.max_grid_cells)
    else:
        _check_samples(upload.n_samples + sum(len(o.polygon) for o in upload.obstacles),
                       settings)
    map_id = content_id(upload)
    with store.lock(map_id):
        if store.exists(map_id):
            return store.get(map_id), False
        terrain = build_terrain(upload, settings.max_map_vertices)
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
            crs=None if upload.geo is None else MapCRS(source=upload.geo.source,
                                                       frame=upload.geo.frame),
            max_error=upload.max_error, resolution=upload.resolution,
        )
        early = solvers.prepare_early(map_id, terrain) if solvers is not None else None
        try:
            store.put(meta, terrain.to_arrays())
        except BaseException:
            if early is not None:
                early.abandon()
            raise
        if early is not None:
            early.stored()
    return meta, True


def _check_size(request: MapCreate, settings: Settings) -> None:
    """The limit on the parsed body, before any array is built (a heightmap with
    ``max_error`` or ``resolution`` is checked once it is a grid)."""
    if request.heightmap is not None and (request.max_error is not None or
                                          request.resolution is not None):
        return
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
