"""A shaded picture of a terrain: hillshade on a raster, obstacles and impassable faces drawn.

The raster covers the map's xy extent, north up: pixel ``(row, col)`` has its centre at
``x = x_min + (col + 0.5) * dx`` and ``y = y_max - (row + 0.5) * dy``.  Each pixel
centre is found in its face, its normal interpolated from the area-weighted vertex
normals, and lit from the north-west (azimuth 315 deg, altitude 45 deg), the
cartographers' convention.  Faces are rasterised together: each
face's box of pixel centres is expanded into one flat array and the centres inside the
face kept (vectorised over faces and pixels, in blocks of faces to bound the memory).
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.errors import InvalidInput
from planner.terrain.mesh import TerrainMesh

__all__ = ["MAX_SIDE", "hillshade", "raster_shape"]

MAX_SIDE = 4096
"""Largest width or height of a picture, in pixels."""

_LAND = np.array([206.0, 196.0, 170.0])  # passable ground, lit fully
_IMPASSABLE = np.array([214.0, 72.0, 48.0])  # too steep
_OBSTACLE = np.array([110.0, 32.0, 36.0])  # inside an obstacle polygon
_BLOCK = 1 << 21  # pixel candidates examined at once


def raster_shape(terrain: TerrainMesh, width: int) -> tuple[int, int]:
    """``(rows, cols)`` of a picture ``width`` pixels wide (fewer when it would be taller
    than :data:`MAX_SIDE`), keeping the map's aspect ratio."""
    if not 1 <= width <= MAX_SIDE:
        raise InvalidInput(f"width must be between 1 and {MAX_SIDE}, got {width}",
                           {"field": "width"})
    lo, hi = terrain.bounds()
    span_x, span_y = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    rows = max(1, round(width * span_y / span_x))
    if rows > MAX_SIDE:
        width = max(1, round(width * MAX_SIDE / rows))
        rows = MAX_SIDE
    return rows, width


def hillshade(terrain: TerrainMesh, width: int = 800, *, azimuth_deg: float = 315.0,
              altitude_deg: float = 45.0) -> NDArray[np.uint8]:
    """Render ``terrain`` shaded, with its obstacles and impassable faces.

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
        red, those inside an obstacle polygon dark red.

    Examples
    --------
    >>> from planner.terrain import terrain_from_heightmap
    >>> picture = hillshade(terrain_from_heightmap([[0.0, 1.0], [0.0, 1.0]], 1.0), 4)
    >>> picture.shape, picture.dtype.name, int(picture[..., 3].min())
    ((4, 4, 4), 'uint8', 255)
    """
    rows, cols = raster_shape(terrain, width)
    lo, hi = terrain.bounds()
    dx = (hi[0] - lo[0]) / cols
    dy = (hi[1] - lo[1]) / rows
    x = lo[0] + (np.arange(cols) + 0.5) * dx
    y = hi[1] - (np.arange(rows) + 0.5) * dy
    xx, yy = np.meshgrid(x, y)
    xy = np.column_stack([xx.ravel(), yy.ravel()])

    pixel_face, pixel_bary = _rasterise(terrain.vertices, terrain.faces, rows, cols,
                                        float(lo[0]), float(hi[1]), float(dx), float(dy))
    inside = pixel_face >= 0
    face = pixel_face[inside]
    bary = pixel_bary[inside]
    normals = _vertex_normals(terrain.vertices, terrain.faces)
    # the pixel's normal: the barycentric blend of its face's corner normals
    n = np.einsum("kc,kcd->kd", bary, normals[terrain.faces[face]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    light = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    shade = np.clip(n @ light, 0.0, 1.0)
    lit = 0.35 + 0.65 * shade  # keep the shadows readable

    colour = np.outer(lit, _LAND)
    blocked = ~terrain.passable[face]
    colour[blocked] = 0.45 * colour[blocked] + 0.55 * np.outer(lit[blocked], _IMPASSABLE)
    if terrain.obstacles:
        rocks = shapely.union_all([shapely.Polygon(ring) for ring in terrain.obstacles])
        in_rock = shapely.contains_xy(rocks, xy[inside, 0], xy[inside, 1])
        colour[in_rock] = 0.25 * colour[in_rock] + 0.75 * _OBSTACLE

    rgba = np.zeros((rows * cols, 4), dtype=np.uint8)
    rgba[inside, :3] = np.clip(np.rint(colour), 0, 255).astype(np.uint8)
    rgba[inside, 3] = 255
    return rgba.reshape(rows, cols, 4)


def _rasterise(vertices: NDArray[np.float64], faces: NDArray[np.int64], rows: int, cols: int,
               x0: float, y1: float, dx: float, dy: float
               ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Face under each pixel centre: ``(rows * cols,)`` int64 (-1 off the mesh) and the
    ``(rows * cols, 3)`` barycentric coordinates in it."""
    tri = vertices[faces][:, :, :2]  # (M, 3, 2)
    c0 = np.ceil((tri[:, :, 0].min(axis=1) - x0) / dx - 0.5).astype(np.int64)
    c1 = np.floor((tri[:, :, 0].max(axis=1) - x0) / dx - 0.5).astype(np.int64)
    r0 = np.ceil((y1 - tri[:, :, 1].max(axis=1)) / dy - 0.5).astype(np.int64)
    r1 = np.floor((y1 - tri[:, :, 1].min(axis=1)) / dy - 0.5).astype(np.int64)
    c0, r0 = np.maximum(c0, 0), np.maximum(r0, 0)
    c1, r1 = np.minimum(c1, cols - 1), np.minimum(r1, rows - 1)
    width = np.maximum(c1 - c0 + 1, 0)
    count = width * np.maximum(r1 - r0 + 1, 0)
    pixel_face = np.full(rows * cols, -1, dtype=np.int64)
    pixel_bary = np.zeros((rows * cols, 3))
    ends = np.cumsum(count)
    start = 0
    while start < len(faces):
        # the next block of faces holding about _BLOCK candidates
        stop = max(start + 1, int(np.searchsorted(ends, ends[start] - count[start] + _BLOCK)))
        f = np.arange(start, min(stop, len(faces)))
        f = f[count[f] > 0]
        start = stop
        if not len(f):
            continue
        per = count[f]
        owner = np.repeat(f, per)
        k = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per)
        col = c0[owner] + k % width[owner]
        row = r0[owner] + k // width[owner]
        px = x0 + (col + 0.5) * dx
        py = y1 - (row + 0.5) * dy
        a, b, c = tri[owner, 0], tri[owner, 1], tri[owner, 2]
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        det = np.where(det == 0.0, np.inf, det)
        u = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det
        v = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
        w = 1.0 - u - v
        eps = -1e-9
        hit = (u >= eps) & (v >= eps) & (w >= eps)
        pixel = row[hit] * cols + col[hit]
        pixel_face[pixel] = owner[hit]
        pixel_bary[pixel] = np.column_stack([w[hit], u[hit], v[hit]])
    return pixel_face, pixel_bary


def _vertex_normals(vertices: NDArray[np.float64], faces: NDArray[np.int64]
                    ) -> NDArray[np.float64]:
    """``(N, 3)`` area-weighted unit normals, z up."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    cross[cross[:, 2] < 0] *= -1.0  # faces may wind either way; the surface faces up
    normals = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], cross)
    normals[:, 2] = np.where(np.abs(normals).sum(axis=1) > 0, normals[:, 2], 1.0)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)
