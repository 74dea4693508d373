"""A shaded picture of a terrain: hillshade on a raster, closed ground tinted by its cause.

The raster covers the map's xy extent, north up: pixel ``(row, col)`` has its centre at
``x = x_min + (col + 0.5) * dx`` and ``y = y_max - (row + 0.5) * dy``.  The light is
worked out once per vertex (its area-weighted normal lit from the north-west, azimuth
315 deg, altitude 45 deg, the cartographers' convention) by a compiled pass over the
faces and one over the vertices, which also find the picture's box (:func:`shading`:
what every width of one map shares, so a caller may keep it).  Each face's colour
class is why it is closed (an obstacle, a slope above the limit, missing data).  The
mesh is then sampled once at the picture's resolution: a compiled scan over the faces
writes, for each pixel centre, its face's class and the vertices' light blended by its
barycentric coordinates there, as one palette index (each face visits only the pixels
of its own box, so the work is the pixels plus the faces; bands of rows are drawn on
threads side by side).  A palette picture is also what a PNG encoder writes fastest.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.errors import InvalidInput
from planner.terrain.causes import NODATA, OBSTACLE, OPEN, PROFILE, SLOPE
from planner.terrain.mesh import TerrainMesh

__all__ = ["LEVELS", "MAX_SIDE", "Shading", "hillshade", "hillshade_indexed", "raster_shape",
           "shading"]

MAX_SIDE = 4096
"""Largest width or height of a picture, in pixels."""

_LAND = np.array([206.0, 196.0, 170.0])  # passable ground, lit fully
# the tint of closed ground by cause and the share of it mixed in; obstacles are drawn
# unlit, the rest keeps the shade
_TINTS = {OPEN: (_LAND, 0.0, True),
          OBSTACLE: (np.array([110.0, 32.0, 36.0]), 0.75, False),  # inside an obstacle
          SLOPE: (np.array([214.0, 72.0, 48.0]), 0.55, True),  # too steep
          PROFILE: (np.array([214.0, 72.0, 48.0]), 0.55, True),
          NODATA: (np.array([120.0, 120.0, 128.0]), 0.7, True)}  # no data
LEVELS = 51
"""Shade levels of each cause's colours in the palette (5 causes x 51 + transparent)."""
_LEVELS = LEVELS  # the same, as a compiled kernel reads it
_DARKEST = 0.35  # the light of a face turned away from the sun (shadows stay readable)


def raster_shape(terrain: TerrainMesh, width: int) -> tuple[int, int]:
    """``(rows, cols)`` of a picture ``width`` pixels wide (fewer when it would be taller
    than :data:`MAX_SIDE`), keeping the map's aspect ratio."""
    lo, hi = terrain.bounds()
    return _shape(lo, hi, width)


def _shape(lo: NDArray[np.float64], hi: NDArray[np.float64], width: int) -> tuple[int, int]:
    if not 1 <= width <= MAX_SIDE:
        raise InvalidInput(f"width must be between 1 and {MAX_SIDE}, got {width}",
                           {"field": "width"})
    span_x, span_y = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    rows = max(1, round(width * span_y / span_x))
    if rows > MAX_SIDE:
        width = max(1, round(width * MAX_SIDE / rows))
        rows = MAX_SIDE
    return rows, width


def hillshade(terrain: TerrainMesh, width: int = 800, *, azimuth_deg: float = 315.0,
              altitude_deg: float = 45.0) -> NDArray[np.uint8]:
    """Render ``terrain`` shaded, with its closed ground tinted by cause.

    Parameters
    ----------
    terrain : TerrainMesh
    width : int
        Pixels across (1 to :data:`MAX_SIDE`); the height follows the aspect ratio.
    azimuth_deg, altitude_deg : float
        Direction of the light (clockwise from north) and its height above the horizon.

    Returns
    -------
    rgba : (rows, cols, 4) uint8
        Opaque where the surface is, transparent outside the mesh.  Passable ground is a
        sand colour scaled by the shade; faces steeper than the slope limit are tinted
        red, those inside an obstacle polygon dark red, those without data grey.

    Examples
    --------
    >>> from planner.terrain import terrain_from_heightmap
    >>> picture = hillshade(terrain_from_heightmap([[0.0, 1.0], [0.0, 1.0]], 1.0), 4)
    >>> picture.shape, picture.dtype.name, int(picture[..., 3].min())
    ((4, 4, 4), 'uint8', 255)
    """
    index, palette = hillshade_indexed(terrain, width, azimuth_deg=azimuth_deg,
                                       altitude_deg=altitude_deg)
    return palette[index]


@dataclass(frozen=True, eq=False)
class Shading:
    """A terrain made ready to draw at any width: its arrays, each vertex's light as a
    shade level and the xy box of the vertices its faces use.

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    cause : (M,) int8
        Why each face is closed (0: passable).
    level : (N,) float32
        The light at each vertex, ``0 .. LEVELS - 1``.
    lo, hi : (2,) float64
        The xy box.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    cause: NDArray[np.int8]
    level: NDArray[np.float32]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]

    @property
    def nbytes(self) -> int:
        """Memory of the arrays (shared with the terrain they came from)."""
        return int(self.vertices.nbytes + self.faces.nbytes + self.cause.nbytes +
                   self.level.nbytes)


def shading(terrain: TerrainMesh, *, azimuth_deg: float = 315.0,
            altitude_deg: float = 45.0) -> Shading:
    """What every picture of ``terrain`` lit from ``azimuth_deg``, ``altitude_deg``
    shares: the light of each vertex (its area-weighted normal's) and the xy box, in
    one compiled pass over the faces and one over the vertices."""
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    light = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    vertices = np.ascontiguousarray(terrain.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(terrain.faces, dtype=np.int64)
    if len(faces) == 0:
        raise InvalidInput("a terrain without faces has no picture", {"field": "map_id"})
    level, box = _vertex_levels(vertices, faces, light, float(LEVELS - 1))
    cause = np.ascontiguousarray(terrain.cause, dtype=np.int8)
    return Shading(vertices, faces, cause, level, box[0], box[1])


def hillshade_indexed(terrain: TerrainMesh | Shading, width: int = 800, *,
                      azimuth_deg: float = 315.0, altitude_deg: float = 45.0,
                      threads: int = 1) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """:func:`hillshade` as palette indices: what a PNG encoder writes fastest.

    ``terrain`` may be its :func:`shading` already (then the light it was made with
    is the picture's, and ``azimuth_deg``, ``altitude_deg`` are not used).  ``threads``
    bands of rows are drawn side by side.

    Returns
    -------
    index : (rows, cols) uint8
        0 off the mesh (transparent), else ``1 + cause * LEVELS + shade level``.
    palette : (256, 4) uint8
        The RGBA colour of each index.
    """
    shade = terrain if isinstance(terrain, Shading) else shading(
        terrain, azimuth_deg=azimuth_deg, altitude_deg=altitude_deg)
    lo, hi = shade.lo, shade.hi
    rows, cols = _shape(lo, hi, width)
    dx = float(hi[0] - lo[0]) / cols
    dy = float(hi[1] - lo[1]) / rows
    index = np.zeros((rows, cols), dtype=np.uint8)
    bands = max(1, min(threads, rows))
    cuts = np.linspace(0, rows, bands + 1).round().astype(np.int64)

    def band(k: int) -> None:
        _rasterise(shade.vertices, shade.faces, shade.level, shade.cause, index,
                   int(cuts[k]), int(cuts[k + 1]), float(lo[0]), float(hi[1]), dx, dy)

    if bands == 1:
        band(0)
    else:  # the kernel releases the GIL: each band of rows on its own thread
        with ThreadPoolExecutor(max_workers=bands) as run:
            list(run.map(band, range(bands)))
    return index, _palette()


def _palette() -> NDArray[np.uint8]:
    """``(256, 4) uint8``: index 0 transparent, then each cause's :data:`LEVELS` shades."""
    palette = np.zeros((256, 4), dtype=np.uint8)
    shade = _DARKEST + (1.0 - _DARKEST) * np.linspace(0.0, 1.0, LEVELS)
    for code, (tint, share, lit) in _TINTS.items():
        ground = np.outer(shade, _LAND)
        colour = (1.0 - share) * ground + share * (np.outer(shade, tint) if lit else tint)
        rows = 1 + code * LEVELS + np.arange(LEVELS)
        palette[rows, :3] = np.clip(np.rint(colour), 0, 255).astype(np.uint8)
        palette[rows, 3] = 255
    return palette


@njit(cache=True, nogil=True)
def _rasterise(verts: NDArray[np.float64], faces: NDArray[np.int64], level: NDArray[np.float32],
               cause: NDArray[np.int8], out: NDArray[np.uint8], row_lo: int, row_hi: int,
               x0: float, y1: float, dx: float, dy: float) -> None:
    """Write rows ``row_lo .. row_hi - 1`` of ``out`` (``(rows, cols)`` uint8): the
    palette index under each pixel centre, 0 off the mesh, else its face's
    ``1 + LEVELS * cause`` plus the vertices' ``level`` blended by the pixel centre's
    barycentric coordinates (rounded).  A pixel centre on an edge takes the last face
    that holds it.  Along a row of a face's box the barycentric coordinates step by
    two additions a pixel."""
    cols = out.shape[1]
    for f in range(faces.shape[0]):
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay = verts[ia, 0], verts[ia, 1]
        bx, by = verts[ib, 0], verts[ib, 1]
        cx, cy = verts[ic, 0], verts[ic, 1]
        r0 = max(int(np.ceil((y1 - max(ay, by, cy)) / dy - 0.5)), row_lo)
        r1 = min(int(np.floor((y1 - min(ay, by, cy)) / dy - 0.5)), row_hi - 1)
        if r1 < r0:
            continue  # no pixel centre of this band in its box
        c0 = max(int(np.ceil((min(ax, bx, cx) - x0) / dx - 0.5)), 0)
        c1 = min(int(np.floor((max(ax, bx, cx) - x0) / dx - 0.5)), cols - 1)
        if c1 < c0:
            continue  # a small face at a coarse width
        det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
        if det == 0.0:
            continue
        la, lb, lc = level[ia], level[ib], level[ic]
        b = np.float32(1 + _LEVELS * cause[f]) + 0.5
        du = (cy - ay) / det * dx  # the change of u and v from one column to the next
        dv = -(by - ay) / det * dx
        px = x0 + (c0 + 0.5) * dx
        for row in range(r0, r1 + 1):
            py = y1 - (row + 0.5) * dy
            u = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / det
            v = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / det
            for col in range(c0, c1 + 1):
                if u >= -1e-9 and v >= -1e-9 and u + v <= 1.0 + 1e-9:
                    w = min(max(1.0 - u - v, 0.0), 1.0)
                    out[row, col] = np.uint8(b + w * la + min(max(u, 0.0), 1.0) * lb +
                                             min(max(v, 0.0), 1.0) * lc)
                u += du
                v += dv


@njit(cache=True, nogil=True)
def _vertex_levels(vertices: NDArray[np.float64], faces: NDArray[np.int64],
                   light: NDArray[np.float64], top: float
                   ) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """Each vertex's light as a shade level ``0 .. top`` and the xy box of the vertices
    the faces use, ``(2, 2)`` (min row, max row).

    The light is the unit vector ``light`` against the vertex's area-weighted normal,
    z up (the sum over its faces of their upward cross products: twice their area
    times their unit normal), clipped at 0; a vertex of no face (or of faces of no
    area) counts as flat.  One pass over the faces, one over the vertices.
    """
    n = vertices.shape[0]
    acc = np.zeros((n, 3))
    used = np.zeros(n, dtype=np.bool_)
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1x = vertices[b, 0] - vertices[a, 0]
        e1y = vertices[b, 1] - vertices[a, 1]
        e1z = vertices[b, 2] - vertices[a, 2]
        e2x = vertices[c, 0] - vertices[a, 0]
        e2y = vertices[c, 1] - vertices[a, 1]
        e2z = vertices[c, 2] - vertices[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if nz < 0:  # faces may wind either way; the surface faces up
            nx, ny, nz = -nx, -ny, -nz
        for v in (a, b, c):
            acc[v, 0] += nx
            acc[v, 1] += ny
            acc[v, 2] += nz
            used[v] = True
    level = np.empty(n, dtype=np.float32)
    box = np.empty((2, 2))
    box[0, :] = np.inf
    box[1, :] = -np.inf
    for v in range(n):
        nx, ny, nz = acc[v, 0], acc[v, 1], acc[v, 2]
        if abs(nx) + abs(ny) + abs(nz) == 0.0:
            nz = 1.0
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        lit = nx / norm * light[0] + ny / norm * light[1] + nz / norm * light[2]
        level[v] = np.float32(min(max(lit, 0.0), 1.0) * top)
        if used[v]:
            for k in range(2):
                box[0, k] = min(box[0, k], vertices[v, k])
                box[1, k] = max(box[1, k], vertices[v, k])
    return level, box
