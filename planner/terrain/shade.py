"""A shaded picture of a terrain: hillshade on a raster, closed ground tinted by its cause.

The raster covers the map's xy extent, north up: pixel ``(row, col)`` has its centre at
``x = x_min + (col + 0.5) * dx`` and ``y = y_max - (row + 0.5) * dy``.  The light is
worked out once per vertex, vectorised (its area-weighted normal lit from the
north-west, azimuth 315 deg, altitude 45 deg, the cartographers' convention), and so is
each face's colour class, by why it is closed (an obstacle, a slope above the limit,
missing data).  The mesh is then sampled once at the picture's resolution: a compiled
scan over the faces writes, for each pixel centre, its face's class and the vertices'
light blended by its barycentric coordinates there, as one palette index (each face
visits only the pixels of its own box, so the work is the pixels plus the faces).
A palette picture is also what a PNG encoder writes fastest.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.errors import InvalidInput
from planner.terrain.causes import NODATA, OBSTACLE, OPEN, PROFILE, SLOPE
from planner.terrain.mesh import TerrainMesh

__all__ = ["LEVELS", "MAX_SIDE", "hillshade", "hillshade_indexed", "raster_shape"]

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


def hillshade_indexed(terrain: TerrainMesh, width: int = 800, *, azimuth_deg: float = 315.0,
                      altitude_deg: float = 45.0
                      ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """:func:`hillshade` as palette indices: what a PNG encoder writes fastest.

    Returns
    -------
    index : (rows, cols) uint8
        0 off the mesh (transparent), else ``1 + cause * LEVELS + shade level``.
    palette : (256, 4) uint8
        The RGBA colour of each index.
    """
    lo, hi = terrain.bounds()
    rows, cols = _shape(lo, hi, width)
    dx = float(hi[0] - lo[0]) / cols
    dy = float(hi[1] - lo[1]) / rows
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    light = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    # the light at each vertex as a shade level, blended across each face
    lit = np.clip(_vertex_normals(terrain.vertices, terrain.faces) @ light, 0.0, 1.0)
    level = (lit * (LEVELS - 1)).astype(np.float32)
    base = (1 + LEVELS * terrain.cause.astype(np.int64)).astype(np.float32)
    index = _rasterise(np.ascontiguousarray(terrain.vertices[:, :2]),
                       np.ascontiguousarray(terrain.faces), level, base, rows, cols,
                       float(lo[0]), float(hi[1]), dx, dy)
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
def _rasterise(xy: NDArray[np.float64], faces: NDArray[np.int64], level: NDArray[np.float32],
               base: NDArray[np.float32], rows: int, cols: int, x0: float, y1: float,
               dx: float, dy: float) -> NDArray[np.uint8]:
    """The palette index under each pixel centre, ``(rows, cols)`` uint8: 0 off the
    mesh, else its face's ``base`` plus the vertices' ``level`` blended by the pixel
    centre's barycentric coordinates (rounded).  A pixel centre on an edge takes the
    last face that holds it."""
    out = np.zeros((rows, cols), dtype=np.uint8)
    for f in range(faces.shape[0]):
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, bx, by, cx, cy = xy[ia, 0], xy[ia, 1], xy[ib, 0], xy[ib, 1], xy[ic, 0], xy[ic, 1]
        det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
        if det == 0.0:
            continue
        la, lb, lc, b = level[ia], level[ib], level[ic], base[f] + 0.5
        c0 = max(int(np.ceil((min(ax, bx, cx) - x0) / dx - 0.5)), 0)
        c1 = min(int(np.floor((max(ax, bx, cx) - x0) / dx - 0.5)), cols - 1)
        r0 = max(int(np.ceil((y1 - max(ay, by, cy)) / dy - 0.5)), 0)
        r1 = min(int(np.floor((y1 - min(ay, by, cy)) / dy - 0.5)), rows - 1)
        for row in range(r0, r1 + 1):
            py = y1 - (row + 0.5) * dy
            for col in range(c0, c1 + 1):
                px = x0 + (col + 0.5) * dx
                u = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / det
                v = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / det
                if u >= -1e-9 and v >= -1e-9 and u + v <= 1.0 + 1e-9:
                    w = min(max(1.0 - u - v, 0.0), 1.0)
                    u = min(max(u, 0.0), 1.0)
                    v = min(max(v, 0.0), 1.0)
                    out[row, col] = np.uint8(b + w * la + u * lb + v * lc)
    return out


def _vertex_normals(vertices: NDArray[np.float64], faces: NDArray[np.int64]
                    ) -> NDArray[np.float64]:
    """``(N, 3)`` area-weighted unit normals, z up."""
    normals = _normal_sums(np.ascontiguousarray(vertices), np.ascontiguousarray(faces))
    normals[:, 2] = np.where(np.abs(normals).sum(axis=1) > 0, normals[:, 2], 1.0)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


@njit(cache=True, nogil=True)
def _normal_sums(vertices: NDArray[np.float64], faces: NDArray[np.int64]
                 ) -> NDArray[np.float64]:
    """Sum over each vertex's faces of their upward cross products (twice their area
    times their unit normal), ``(N, 3)``: one pass over the faces."""
    out = np.zeros((vertices.shape[0], 3))
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1 = vertices[b] - vertices[a]
        e2 = vertices[c] - vertices[a]
        nx = e1[1] * e2[2] - e1[2] * e2[1]
        ny = e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        if nz < 0:  # faces may wind either way; the surface faces up
            nx, ny, nz = -nx, -ny, -nz
        for v in (a, b, c):
            out[v, 0] += nx
            out[v, 1] += ny
            out[v, 2] += nz
    return out
