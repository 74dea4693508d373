"""Terrain files for ``POST /v1/maps/import``: read a file into an :class:`Upload`.

- GeoTIFF DEM (``.tif``, ``.tiff``, read by rasterio): band 1 is the height grid.
  The geotransform gives spacing and origin: each height is taken at its pixel's
  centre, and rows (columns) are reversed when the pixel height (width) is negative,
  so the grid follows the contract's ``z[row][col]`` at ``x = origin[0] + col*dx``,
  ``y = origin[1] + row*dy`` with ``dx, dy > 0``.  Nodata pixels (the nodata value,
  an internal mask, NaN or inf) are kept as a mask: faces touching them are
  impassable (:func:`planner.terrain.terrain_from_heightmap`'s ``valid``).  Read by
  windows, with its CRS, ``resolution`` and heights in feet, by
  :func:`service.usecases.dem.read_geotiff`.
- Meshes (``.ply``, ``.obj``, ``.stl``, read by trimesh, vertices and faces as
  stored).  STL holds every facet's corners separately, so equal corners are merged
  (vertices numbered in the order they first appear).
- Point clouds (``.las``, ``.laz``, read by laspy; LAZ through its lazrs backend):
  every point's scaled ``x, y, z`` is a sample, meshed as ``points``; the header's CRS
  (when it has one) is the map's.

A file equal to a JSON upload gives the same :class:`Upload`, hence the same map id.
Runs in a worker thread (reading and meshing are CPU-bound).
"""

from __future__ import annotations

import io
import re
from pathlib import PurePath
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from planner.errors import InvalidInput
from schemas.maps import ImportOptions, MapMeta
from service.core.errors import TooBig, invalid_input
from service.core.settings import Settings
from service.store.maps import MapStore
from service.usecases.dem import read_geotiff
from service.usecases.geo import GeoFrame, choose_frame, crs_name, parse_crs, same_crs
from service.usecases.maps import Upload, store_map

__all__ = ["FORMATS", "import_map", "parse_options", "plain_reason", "read_terrain_file"]

FORMATS: dict[str, str] = {
    ".tif": "GeoTIFF", ".tiff": "GeoTIFF",
    ".ply": "PLY", ".obj": "OBJ", ".stl": "STL",
    ".las": "LAS", ".laz": "LAZ",
}


def import_map(store: MapStore, settings: Settings, filename: str | None,
               data: bytes | BinaryIO, options: str | bytes | None) -> tuple[MapMeta, bool]:
    """Read, mesh and store a terrain file; ``(metadata, created)`` as ``POST /v1/maps``.

    ``data`` is the file's bytes or a binary file object (a GeoTIFF is then read by
    windows from it, never whole).
    """
    upload = read_terrain_file(filename, data, parse_options(options),
                               max_vertices=settings.max_map_vertices,
                               max_grid_cells=settings.max_grid_cells)
    return store_map(store, settings, upload)


def parse_options(text: str | bytes | None) -> ImportOptions:
    """Validate the ``options`` part (JSON; errors as :class:`InvalidInput`, under ``options``)."""
    if text is None or not text.strip():
        return ImportOptions()
    try:
        return ImportOptions.model_validate_json(text)
    except ValidationError as exc:
        raise invalid_input(exc, ("body", "options")) from None


def read_terrain_file(filename: str | None, data: bytes | BinaryIO, options: ImportOptions,
                      *, max_vertices: int | None = None,
                      max_grid_cells: int | None = None) -> Upload:
    """The :class:`Upload` of a terrain file, by its extension (raises InvalidInput).

    A raster the limits cannot take (``max_grid_cells``; ``max_vertices`` without
    ``max_error``), or a point cloud declaring more than ``max_vertices`` samples, is
    refused with :class:`TooBig` (naming the option that would fit) before it is read.
    """
    suffix = PurePath(filename or "").suffix.lower()
    kind = FORMATS.get(suffix)
    if kind is None:
        raise InvalidInput(
            f"unsupported terrain file {filename!r}: the name must end in one of "
            f"{', '.join(FORMATS)}", {"field": "file", "filename": filename,
                                      "supported": list(FORMATS)})
    if _empty(data):
        raise InvalidInput(f"the {kind} file {filename!r} is empty",
                           {"field": "file", "filename": filename})
    common: dict[str, Any] = {"name": options.name, "obstacles": options.obstacles,
                              "max_slope_deg": options.max_slope_deg}
    if kind != "GeoTIFF" and (options.max_error is not None or options.resolution is not None):
        raise InvalidInput(f"max_error and resolution apply to a DEM (GeoTIFF), not to a "
                           f"{kind} file", {"field": "options", "filename": filename})
    try:
        if kind == "GeoTIFF":
            grid = read_geotiff(data, crs=options.crs, frame=options.frame,
                                resolution=options.resolution, max_error=options.max_error,
                                max_vertices=max_vertices or 2**62,
                                max_grid_cells=max_grid_cells or 2**62)
            return Upload.from_grid(grid, max_error=options.max_error, **common)
        raw = data if isinstance(data, bytes) else data.read()
        if kind in ("LAS", "LAZ"):
            points, file_crs = _read_las(raw, max_vertices)
            return Upload("points", points=points,
                          geo=_points_geo(points, file_crs, options), **common)
        if options.frame is not None or options.crs is not None:
            vertices, faces = _read_mesh(raw, suffix[1:])
            return Upload("mesh", vertices=vertices, faces=faces,
                          geo=_points_geo(vertices, None, options), **common)
        vertices, faces = _read_mesh(raw, suffix[1:])
        return Upload("mesh", vertices=vertices, faces=faces, **common)
    except TooBig:
        raise
    except InvalidInput as exc:
        raise InvalidInput(f"the {kind} file {filename!r} cannot be used: {exc.message}",
                           {"field": "file", "filename": filename, "format": kind}) from None
    except Exception as exc:  # each reader raises its own kinds on a broken file
        reason = plain_reason(exc)
        raise InvalidInput(f"the {kind} file {filename!r} cannot be read: {reason}",
                           {"field": "file", "filename": filename, "format": kind}) from None


def _too_big(n: int, limit: int | None) -> None:
    if limit is not None and n > limit:
        raise TooBig(f"the file holds {n} samples; the limit is {limit}",
                     {"limit": "max_map_vertices", "max": limit, "got": n})


def _empty(data: bytes | BinaryIO) -> bool:
    if isinstance(data, bytes):
        return not data
    here = data.tell()
    data.seek(0, io.SEEK_END)
    size = data.tell()
    data.seek(here)
    return size == 0


def _points_geo(points: NDArray[np.float64], file_crs: str | None, options: ImportOptions
                ) -> GeoFrame | None:
    """The geo-reference of a point cloud or mesh: the file's CRS (a LAS header's), else
    ``options.crs``; the two must agree."""
    crs = options.crs
    if file_crs is not None:
        if crs is not None and not same_crs(parse_crs(crs, "options.crs"),
                                            parse_crs(file_crs, "file")):
            raise InvalidInput(f"the file's CRS {crs_name(parse_crs(file_crs))!r} and "
                               f"options.crs {crs!r} disagree",
                               {"field": "options.crs", "crs": crs})
        crs = file_crs
    if crs is None:
        if options.frame is not None:
            raise InvalidInput("frame needs a crs: the CRS the coordinates are in",
                               {"field": "frame"})
        return None
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    source = parse_crs(crs, "options.crs")
    centre = (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2)
    return GeoFrame(crs_name(source), crs_name(choose_frame(source, centre, options.frame)))


def plain_reason(exc: BaseException) -> str:
    """A reader's error without internal paths (GDAL's ``/vsimem/...`` names of the
    upload in memory) or the noise of chained errors."""
    text = str(exc).strip() or type(exc).__name__
    text = re.sub(r"/vsimem/\S*?(?=[\s:,'\"]|$)", "the file", text)
    text = re.sub(r"\s*Read failed\. See previous exception for details\.?", "", text)
    text = text.replace("the file: the file", "the file").strip(" :")
    return text or type(exc).__name__


def _check_ply_counts(data: bytes, vertices: int, faces: int) -> None:
    """A PLY file holds as many vertices and faces as its header declares."""
    head = data[:data.find(b"end_header")] if b"end_header" in data[:65536] else b""
    declared = dict(re.findall(rb"^element\s+(vertex|face)\s+(\d+)\s*$", head, re.M))
    for what, got in ((b"vertex", vertices), (b"face", faces)):
        if what in declared and int(declared[what]) != got:
            raise InvalidInput(f"it declares {int(declared[what])} {what.decode()} elements "
                               f"but holds {got} (truncated?)")


def _read_mesh(data: bytes, file_type: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``vertices`` (N, 3) float64 and ``faces`` (M, 3) int64 of a PLY, OBJ or STL file."""
    import trimesh

    mesh = trimesh.load(io.BytesIO(data), file_type=file_type, process=False, force="mesh")
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))),
                          dtype=np.float64).reshape(-1, 3)
    if len(faces) == 0:
        raise InvalidInput("it holds no triangles")
    if file_type == "ply":
        _check_ply_counts(data, len(vertices), len(faces))
    if file_type == "stl":
        vertices, faces = _merge_corners(vertices, faces)
    return vertices, faces


def _merge_corners(vertices: NDArray[np.float64], faces: NDArray[np.int64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Merge equal vertices; the merged ones numbered by first use in ``faces``."""
    corners = vertices[faces.reshape(-1)]
    _, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # unique rows in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return corners[first[order]], rank[inverse.reshape(-1)].reshape(-1, 3).astype(np.int64)


def _read_las(data: bytes, max_vertices: int | None
              ) -> tuple[NDArray[np.float64], str | None]:
    """``(K, 3)`` float64 scaled ``x, y, z`` of a LAS or LAZ point cloud, and its CRS
    (WKT, when its header has one)."""
    import laspy

    with laspy.open(io.BytesIO(data)) as reader:
        _too_big(int(reader.header.point_count), max_vertices)
        header_crs = reader.header.parse_crs()
        cloud = reader.read()
    points = np.column_stack([np.asarray(cloud.x, dtype=np.float64),
                              np.asarray(cloud.y, dtype=np.float64),
                              np.asarray(cloud.z, dtype=np.float64)])
    if len(points) == 0:
        raise InvalidInput("it holds no points")
    return points, None if header_crs is None else header_crs.to_wkt()
