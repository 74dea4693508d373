"""DEM grids: GeoTIFFs read by windows, resampling, size limits and geo-referenced meshes.

A GeoTIFF is read in blocks of rows (and, with ``resolution``, averaged down by GDAL
while it is read, from the file's overviews when it has them), so the server holds the
grid once, in the file's own precision (float32 for 8- to 16-bit integers and float32,
float64 otherwise), never the file at full resolution beside it.  Its CRS (rasterio's,
as pyproj's) picks the map's frame (:mod:`service.usecases.geo`); heights in feet (a
compound CRS's vertical axis, or the band's unit) become metres.

:func:`grid_terrain` meshes a grid: the v1 heightmap mesh when the grid is in its frame
and every node is kept, else the nodes kept by :func:`planner.terrain.grid_mesh` (all,
or an error-bounded TIN) placed in the frame (projected with pyproj from a geographic
grid: the grid's own cells, not resampled).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidInput
from planner.terrain import (
    TerrainMesh,
    TINTooBig,
    grid_mesh,
    terrain_from_heightmap,
    terrain_from_mesh,
)
from service.core.errors import TooBig
from service.usecases.geo import (
    GeoFrame,
    choose_frame,
    crs_name,
    grid_node_xy,
    height_factor,
    parse_crs,
    reprojection,
    same_crs,
)

__all__ = ["DemGrid", "cell_metres", "check_grid_size", "grid_geo", "grid_terrain",
           "read_geotiff", "resample"]

_BLOCK_CELLS = 1 << 22  # source cells read at once
_GDAL_CACHE_MB = 64


@dataclass(frozen=True, eq=False)
class DemGrid:
    """A height grid as the contract's heightmap: ``z[row][col]`` at
    ``origin + (col*dx, row*dy)`` in the grid's CRS (row 0 south, column 0 west).

    ``z`` is float32 or float64 metres; ``valid`` False marks nodata (None: none);
    ``geo`` is the grid's CRS and the map's frame (None: a local metric grid);
    ``resolution`` the metric cell size when the grid was resampled.
    """

    z: NDArray[np.floating[Any]]
    spacing: tuple[float, float]
    origin: tuple[float, float]
    valid: NDArray[np.bool_] | None = None
    geo: GeoFrame | None = None
    resolution: float | None = None


def grid_geo(crs: str | None, frame: str | None, origin: Sequence[float],
             spacing: Sequence[float], shape: tuple[int, int]) -> GeoFrame | None:
    """The geo-reference of a grid given in ``crs`` (None: a local grid; ``frame``
    then may not be given)."""
    if crs is None:
        if frame is not None:
            raise InvalidInput("frame needs a crs: the CRS the coordinates are in",
                               {"field": "frame"})
        return None
    source = parse_crs(crs)
    rows, cols = shape
    centre = (origin[0] + spacing[0] * (cols - 1) / 2, origin[1] + spacing[1] * (rows - 1) / 2)
    return GeoFrame(crs_name(source), crs_name(choose_frame(source, centre, frame)))


def cell_metres(geo: GeoFrame | None, origin: Sequence[float], spacing: Sequence[float],
                shape: tuple[int, int]) -> tuple[float, float]:
    """Ground size ``(dx, dy)`` in metres of the cell at the grid's centre."""
    if geo is None or same_crs(parse_crs(geo.source), parse_crs(geo.frame)):
        return abs(float(spacing[0])), abs(float(spacing[1]))
    rows, cols = shape
    c, r = (cols - 1) // 2, (rows - 1) // 2
    c1, r1 = min(c + 1, cols - 1), min(r + 1, rows - 1)
    pts = np.array([[origin[0] + c * spacing[0], origin[1] + r * spacing[1]],
                    [origin[0] + c1 * spacing[0], origin[1] + r * spacing[1]],
                    [origin[0] + c * spacing[0], origin[1] + r1 * spacing[1]]])
    xy = reprojection(geo.source, geo.frame).forward(pts)
    dx = float(np.linalg.norm(xy[1] - xy[0])) / max(c1 - c, 1)
    dy = float(np.linalg.norm(xy[2] - xy[0])) / max(r1 - r, 1)
    return dx, dy


def _fitting_resolution(cells: int, limit: int, cell: tuple[float, float]) -> float:
    """A cell size (metres, 3 significant digits, rounded up) that brings ``cells`` under
    ``limit``."""
    need = math.sqrt(cell[0] * cell[1] * cells / limit) * 1.01
    digits = 2 - math.floor(math.log10(need))
    return math.ceil(need * 10 ** digits) / 10 ** digits


def check_grid_size(cells: int, cell: tuple[float, float], *, max_error: float | None,
                    max_vertices: int, max_grid_cells: int) -> None:
    """Refuse a grid the limits cannot take, naming the option that would fit it.

    ``cells`` counts the grid to mesh (after resampling); without ``max_error`` every
    cell is a vertex, so ``max_vertices`` bounds it too.
    """
    if cells > max_grid_cells:
        fit = _fitting_resolution(cells, max_grid_cells, cell)
        raise TooBig(f"the grid has {cells} cells; the limit is {max_grid_cells} "
                     f"(max_grid_cells): resolution {fit:g} or coarser would fit",
                     {"limit": "max_grid_cells", "max": max_grid_cells, "got": cells,
                      "fits_with": {"resolution": fit}})
    if max_error is None and cells > max_vertices:
        fit = _fitting_resolution(cells, max_vertices, cell)
        raise TooBig(f"the grid has {cells} cells; the map limit is {max_vertices} vertices "
                     f"(max_map_vertices): give max_error (an error-bounded TIN keeps fewer "
                     f"vertices) or resolution {fit:g} or coarser",
                     {"limit": "max_map_vertices", "max": max_vertices, "got": cells,
                      "fits_with": {"max_error": "a TIN may fit", "resolution": fit}})


def _out_shape(shape: tuple[int, int], cell: tuple[float, float],
               resolution: float | None) -> tuple[int, int]:
    rows, cols = shape
    if resolution is None:
        return rows, cols
    out_cols = cols if resolution <= cell[0] else max(2, round(cols * cell[0] / resolution))
    out_rows = rows if resolution <= cell[1] else max(2, round(rows * cell[1] / resolution))
    return out_rows, out_cols


@contextmanager
def _open(source: bytes | BinaryIO | str) -> Iterator[Any]:
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning
    from rasterio.io import MemoryFile

    # GDAL's block cache defaults to a share of the machine's memory: a bounded one
    with warnings.catch_warnings(), rasterio.Env(GDAL_CACHEMAX=_GDAL_CACHE_MB):
        warnings.simplefilter("error", NotGeoreferencedWarning)
        if isinstance(source, bytes):
            with MemoryFile(source) as memory, memory.open() as ds:
                yield ds
        else:
            with rasterio.open(source) as ds:
                yield ds


def read_geotiff(source: bytes | BinaryIO | str, *, crs: str | None = None,
                 frame: str | None = None, resolution: float | None = None,
                 max_error: float | None = None, max_vertices: int,
                 max_grid_cells: int) -> DemGrid:
    """Band 1 of a GeoTIFF as a :class:`DemGrid`, read by windows.

    ``crs`` (the upload's) must agree with the file's CRS when the file has one;
    ``frame`` names the map's frame.  Raises InvalidInput for what cannot be used and
    :class:`TooBig` before reading a grid the limits cannot take.
    """
    from rasterio.enums import Resampling
    from rasterio.windows import Window

    with _open(source) as ds:
        if ds.driver != "GTiff":
            raise InvalidInput(f"it is a {ds.driver} raster, not a GeoTIFF")
        if ds.count < 1:
            raise InvalidInput("it has no raster band")
        dtype = np.dtype(ds.dtypes[0])
        if dtype.kind not in "uif":
            raise InvalidInput(f"band 1 holds {ds.dtypes[0]} values, not heights")
        t = ds.transform
        if t.b != 0 or t.d != 0:
            raise InvalidInput("its geotransform is rotated or sheared; only north-up "
                               "(axis-aligned) grids are supported")
        if t.is_identity or t.a == 0 or t.e == 0:
            raise InvalidInput("it has no geotransform (pixel size and origin)")
        rows, cols = ds.height, ds.width
        if rows < 2 or cols < 2:
            raise InvalidInput(f"the grid must be at least 2x2 pixels, got {rows}x{cols}")
        file_crs = None if ds.crs is None else parse_crs(ds.crs.to_wkt(), "file")
        if crs is not None and file_crs is not None and \
                not same_crs(parse_crs(crs, "options.crs"), file_crs):
            raise InvalidInput(f"the file's CRS {crs_name(file_crs)!r} and options.crs "
                               f"{crs!r} disagree", {"field": "options.crs", "crs": crs,
                                                     "file_crs": crs_name(file_crs)})
        if file_crs is None and crs is not None:
            file_crs = parse_crs(crs, "options.crs")
        factor = height_factor(file_crs, (ds.units or (None,))[0])
        dx, dy = abs(float(t.a)), abs(float(t.e))
        origin = _centre_origin(t.a, t.c, cols), _centre_origin(t.e, t.f, rows)
        geo = grid_geo(None if file_crs is None else crs_name(file_crs), frame, origin,
                       (dx, dy), (rows, cols))
        cell = cell_metres(geo, origin, (dx, dy), (rows, cols))
        out_rows, out_cols = _out_shape((rows, cols), cell, resolution)
        check_grid_size(out_rows * out_cols, (cell[0] * cols / out_cols,
                                              cell[1] * rows / out_rows),
                        max_error=max_error, max_vertices=max_vertices,
                        max_grid_cells=max_grid_cells)
        keep32 = factor == 1.0 and (dtype == np.float32 or (dtype.kind in "ui"
                                                             and dtype.itemsize <= 2))
        z = np.empty((out_rows, out_cols), dtype=np.float32 if keep32 else np.float64)
        valid = np.empty((out_rows, out_cols), dtype=bool)
        fy = rows / out_rows
        step = max(1, int(_BLOCK_CELLS // max(cols * fy, 1)))
        resampled = (out_rows, out_cols) != (rows, cols)
        for lo in range(0, out_rows, step):
            hi = min(out_rows, lo + step)
            window = Window(0, lo * fy, cols, (hi - lo) * fy) if resampled else \
                Window(0, lo, cols, hi - lo)
            block = ds.read(1, window=window, out_shape=(hi - lo, out_cols), masked=True,
                            resampling=Resampling.average, out_dtype=z.dtype)
            values = np.ma.getdata(block)
            ok = ~np.ma.getmaskarray(block) & np.isfinite(values)
            if factor != 1.0:
                values = values * factor
            if t.a < 0:
                values, ok = values[:, ::-1], ok[:, ::-1]
            if t.e < 0:  # the file's first row is the north edge
                z[out_rows - hi:out_rows - lo] = values[::-1]
                valid[out_rows - hi:out_rows - lo] = ok[::-1]
            else:
                z[lo:hi] = values
                valid[lo:hi] = ok
    if resampled:
        a, e = float(t.a) * cols / out_cols, float(t.e) * rows / out_rows
        spacing = (abs(a), abs(e))
        origin = _centre_origin(a, t.c, out_cols), _centre_origin(e, t.f, out_rows)
    else:
        spacing = (dx, dy)
    all_valid = bool(valid.all())
    if not all_valid:
        z[~valid] = 0.0
    return DemGrid(z=z, spacing=spacing, origin=origin, valid=None if all_valid else valid,
                   geo=geo, resolution=None if resolution is None else
                   max(cell[0] * cols / out_cols, cell[1] * rows / out_rows))


def _centre_origin(step: float, edge: float, n: int) -> float:
    """The first (west or south) pixel centre of a raster axis: ``edge`` is the file's
    first pixel edge, ``step`` its (signed) pixel size, ``n`` its pixels."""
    return float(edge + step * 0.5) if step > 0 else float(edge + step * (n - 0.5))


def resample(grid: DemGrid, resolution: float) -> DemGrid:
    """``grid`` averaged down to cells of about ``resolution`` metres (unchanged when its
    cells are that size or larger), by rasterio's average resampling."""
    from rasterio.enums import Resampling
    from rasterio.transform import Affine
    from rasterio.warp import reproject

    rows, cols = grid.z.shape
    cell = cell_metres(grid.geo, grid.origin, grid.spacing, (rows, cols))
    out_rows, out_cols = _out_shape((rows, cols), cell, resolution)
    if (out_rows, out_cols) == (rows, cols):
        return DemGrid(grid.z, grid.spacing, grid.origin, grid.valid, grid.geo,
                       max(cell))
    dx, dy = grid.spacing
    west, south = grid.origin[0] - dx / 2, grid.origin[1] - dy / 2
    spacing = (dx * cols / out_cols, dy * rows / out_rows)
    nodata = np.nan
    src = np.asarray(grid.z, dtype=np.float64)
    if grid.valid is not None:
        src = np.where(grid.valid, src, nodata)
    out = np.full((out_rows, out_cols), nodata)
    # north-up rasters in a local frame (the grid's own units, its south-west corner at
    # 0): the warp only averages, it moves nothing
    local = "+proj=tmerc +lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
    reproject(src[::-1], out, src_transform=Affine(dx, 0, 0, 0, -dy, rows * dy),
              dst_transform=Affine(spacing[0], 0, 0, 0, -spacing[1], rows * dy),
              src_crs=local, dst_crs=local, src_nodata=nodata, dst_nodata=nodata,
              resampling=Resampling.average)
    out = out[::-1]
    valid = np.isfinite(out)
    return DemGrid(np.where(valid, out, 0.0), spacing,
                   (west + spacing[0] / 2, south + spacing[1] / 2),
                   None if valid.all() else valid, grid.geo,
                   max(cell[0] * cols / out_cols, cell[1] * rows / out_rows))


def grid_terrain(grid: DemGrid, *, max_error: float | None, max_vertices: int,
                 obstacles: Sequence[NDArray[np.float64]] = (),
                 max_slope_deg: float | None = None) -> tuple[TerrainMesh, float | None]:
    """Mesh a grid in its map's frame; ``(terrain, achieved max_error or None)``.

    ``obstacles`` are rings in the grid's CRS.  Raises :class:`TooBig` when the TIN at
    ``max_error`` needs more than ``max_vertices`` vertices.
    """
    rows, cols = grid.z.shape
    geo = grid.geo
    in_frame = geo is None or same_crs(parse_crs(geo.source), parse_crs(geo.frame))
    if in_frame and max_error is None:
        return terrain_from_heightmap(grid.z, grid.spacing, grid.origin, obstacles=obstacles,
                                      max_slope_deg=max_slope_deg, valid=grid.valid), None
    cell = cell_metres(geo, grid.origin, grid.spacing, (rows, cols))
    try:
        mesh = grid_mesh(grid.z, spacing=cell, valid=grid.valid, max_error=max_error,
                         max_vertices=max_vertices)
    except TINTooBig:
        fit = _fitting_resolution(rows * cols, max_vertices, cell)
        raise TooBig(f"the TIN at max_error {max_error:g} needs more than {max_vertices} "
                     f"vertices (max_map_vertices): a larger max_error or resolution "
                     f"{fit:g} or coarser would fit",
                     {"limit": "max_map_vertices", "max": max_vertices,
                      "fits_with": {"max_error": "larger", "resolution": fit}}) from None
    r, c = mesh.rows_cols(cols)
    if in_frame:
        xy = np.column_stack([grid.origin[0] + c * grid.spacing[0],
                              grid.origin[1] + r * grid.spacing[1]])
    else:
        assert geo is not None
        xy = grid_node_xy(mesh.nodes, cols, grid.origin, grid.spacing, geo.source, geo.frame)
        obstacles = [reprojection(geo.source, geo.frame).forward(np.asarray(o)[:, :2])
                     for o in obstacles]
    vertices = np.column_stack([xy, mesh.heights])
    terrain = terrain_from_mesh(vertices, mesh.faces, obstacles=obstacles,
                                max_slope_deg=max_slope_deg, passable=mesh.passable)
    return terrain, mesh.max_error

