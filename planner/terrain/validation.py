"""The one validation gate for arrays entering :mod:`planner`.

Every mesh, sample set, grid and polygon is converted here with
``np.asarray(..., dtype=...)`` and checked once; a failure raises
:class:`~planner.errors.InvalidMesh` (or :class:`~planner.errors.InvalidInput`)
naming what is wrong and where.  Code downstream trusts the arrays it gets.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidInput, InvalidMesh

__all__ = [
    "check_grid",
    "check_mesh",
    "check_points",
    "check_polygons",
    "check_query_points",
]


def _finite(arr: NDArray[np.float64], what: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvalidMesh(f"{what} holds a non-finite value (NaN or inf) at {list(index)}",
                          {"field": what, "index": list(index)})


def _as_float(values: ArrayLike, what: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidMesh(f"{what} must be a numeric array of consistent shape", {"field": what}) \
            from exc
    return arr


def check_grid(z: ArrayLike, spacing: float | Sequence[float],
               origin: Sequence[float]) -> tuple[NDArray[np.float64], float, float,
                                                 NDArray[np.float64]]:
    """Validate a height grid.

    Returns
    -------
    z : (rows, cols) float64
    dx, dy : float
    origin : (2,) float64
    """
    grid = _as_float(z, "heightmap.z")
    if grid.ndim != 2:
        raise InvalidMesh("heightmap.z must be a rectangular 2-D grid (rows of equal length)",
                          {"field": "heightmap.z", "shape": list(grid.shape)})
    if grid.shape[0] < 2 or grid.shape[1] < 2:
        raise InvalidMesh(f"heightmap.z must be at least 2x2, got {grid.shape[0]}x{grid.shape[1]}",
                          {"field": "heightmap.z", "shape": list(grid.shape)})
    _finite(grid, "heightmap.z")
    step = _as_float(spacing, "heightmap.spacing").reshape(-1)
    if step.size == 1:
        step = np.repeat(step, 2)
    if step.size != 2:
        raise InvalidMesh("heightmap.spacing must be a number or [dx, dy]",
                          {"field": "heightmap.spacing"})
    _finite(step, "heightmap.spacing")
    if (step <= 0).any():
        raise InvalidMesh("heightmap.spacing must be positive", {"field": "heightmap.spacing"})
    org = _as_float(origin, "heightmap.origin").reshape(-1)
    if org.size != 2:
        raise InvalidMesh("heightmap.origin must be [x, y]", {"field": "heightmap.origin"})
    _finite(org, "heightmap.origin")
    return grid, float(step[0]), float(step[1]), org


def check_points(points: ArrayLike) -> NDArray[np.float64]:
    """Validate scattered ``[x, y, z]`` samples.

    Returns
    -------
    points : (K, 3) float64
    """
    pts = _as_float(points, "points")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidMesh("points must be a list of [x, y, z] samples", {"field": "points"})
    if pts.shape[0] < 3:
        raise InvalidMesh(f"points needs at least 3 samples, got {pts.shape[0]}",
                          {"field": "points"})
    _finite(pts, "points")
    xy = pts[:, :2]
    _, first, counts = np.unique(xy, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = int(first[np.argmax(counts > 1)])
        raise InvalidMesh(f"points holds two samples at the same [x, y] (sample {dup})",
                          {"field": "points", "index": dup})
    centred = xy - xy.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[-1] <= 1e-12 * max(sv[0], 1e-300):
        raise InvalidMesh("points are collinear in the xy plane: they span no surface",
                          {"field": "points"})
    return pts


def check_mesh(vertices: ArrayLike, faces: ArrayLike) -> tuple[NDArray[np.float64],
                                                               NDArray[np.int64]]:
    """Validate an explicit triangle mesh.

    Checks shapes, finiteness, index range, repeated indices within a face,
    duplicate faces, zero-area faces and non-manifold edges (an edge shared by
    more than two faces) or vertices (more than two rim edges meet).

    Returns
    -------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    """
    verts = _as_float(vertices, "mesh.vertices")
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] < 3:
        raise InvalidMesh("mesh.vertices must be a list of at least 3 [x, y, z] points",
                          {"field": "mesh.vertices"})
    _finite(verts, "mesh.vertices")
    try:
        raw = np.asarray(faces)
        if raw.size and not np.issubdtype(raw.dtype, np.integer):
            as_float = np.asarray(raw, dtype=np.float64)
            if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)):
                raise InvalidMesh("mesh.faces must hold integer vertex indices",
                                  {"field": "mesh.faces"})
        tris = np.asarray(raw, dtype=np.int64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidMesh("mesh.faces must be a list of [i, j, k] vertex indices",
                          {"field": "mesh.faces"}) from exc
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.shape[0] < 1:
        raise InvalidMesh("mesh.faces must be a non-empty list of [i, j, k] vertex indices",
                          {"field": "mesh.faces"})
    out = (tris < 0) | (tris >= verts.shape[0])
    if out.any():
        f = int(np.argwhere(out)[0, 0])
        raise InvalidMesh(f"mesh.faces[{f}] refers to a vertex index outside 0..{len(verts) - 1}",
                          {"field": "mesh.faces", "index": f})
    rep = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 0] == tris[:, 2])
    if rep.any():
        f = int(np.argmax(rep))
        raise InvalidMesh(f"mesh.faces[{f}] repeats a vertex index", {"field": "mesh.faces",
                                                                      "index": f})
    _check_faces_geometry(verts, tris, "mesh.faces")
    return verts, tris


def _check_faces_geometry(verts: NDArray[np.float64], tris: NDArray[np.int64],
                          what: str) -> None:
    """Zero-area faces, duplicate faces and non-manifold edges/vertices.

    Faces and edges are compared through one int64 key each (sorted corner indices
    packed together), so a million-vertex mesh is checked with 1-D sorts.
    """
    p0, p1, p2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    area2 = np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
    scale = float(np.ptp(verts, axis=0).max()) or 1.0
    tiny = area2 <= 1e-12 * scale * scale
    if tiny.any():
        f = int(np.argmax(tiny))
        raise InvalidMesh(f"{what}[{f}] has zero area (its corners are collinear or coincide)",
                          {"field": what, "index": f})
    n = np.int64(len(verts))
    sorted_faces = np.sort(tris, axis=1)
    # faces: order by (a*n + b, c); equal neighbours are repeats
    ab = sorted_faces[:, 0] * n + sorted_faces[:, 1]
    order = np.lexsort((sorted_faces[:, 2], ab))
    same = (ab[order][1:] == ab[order][:-1]) & \
        (sorted_faces[order, 2][1:] == sorted_faces[order, 2][:-1])
    if same.any():
        k = int(np.argmax(same))
        f = int(min(order[k], order[k + 1]))
        raise InvalidMesh(f"{what}[{f}] is repeated", {"field": what, "index": f})
    pairs = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    edge_keys = pairs.min(axis=1) * n + pairs.max(axis=1)
    keys = np.sort(edge_keys)
    starts = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
    counts = np.diff(np.append(starts, len(keys)))
    uniq = keys[starts]
    if (counts > 2).any():
        key = int(uniq[int(np.argmax(counts > 2))])
        edge = [key // int(n), key % int(n)]
        f = int(np.argmax(edge_keys == key) % len(tris))
        raise InvalidMesh(f"{what}: edge {edge} is shared by more than two faces "
                          f"(non-manifold, e.g. face {f})",
                          {"field": what, "edge": edge, "index": f})
    rim = uniq[counts == 1]
    rim_degree = np.bincount(np.concatenate([rim // n, rim % n]), minlength=len(verts))
    if (rim_degree > 2).any():
        v = int(np.argmax(rim_degree > 2))
        raise InvalidMesh(f"{what}: vertex {v} joins separate pieces of surface (non-manifold "
                          f"vertex)", {"field": what, "vertex": v})


def check_polygons(polygons: Sequence[Any], what: str = "obstacles") -> list[shapely.Polygon]:
    """Validate obstacle rings in the xy plane.

    Each ring needs at least three distinct corners, a positive area and no
    self-intersection.

    Returns
    -------
    list of shapely.Polygon
    """
    out: list[shapely.Polygon] = []
    for i, ring in enumerate(polygons):
        arr = _as_float(ring, f"{what}[{i}]")
        if arr.ndim != 2 or arr.shape[1] not in (2, 3):
            raise InvalidInput(f"{what}[{i}] must be a list of [x, y] corners",
                               {"field": what, "index": i})
        _finite(arr, f"{what}[{i}]")
        xy = arr[:, :2]
        if len(xy) > 1 and np.array_equal(xy[0], xy[-1]):
            xy = xy[:-1]
        if len(np.unique(xy, axis=0)) < 3:
            raise InvalidInput(f"{what}[{i}] needs at least three distinct corners",
                               {"field": what, "index": i})
        poly = shapely.Polygon(xy)
        scale = float(np.ptp(xy, axis=0).max())
        sv = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
        if sv[-1] <= 1e-12 * max(sv[0], 1e-300):
            raise InvalidInput(f"{what}[{i}] has zero area (its corners are collinear)",
                               {"field": what, "index": i})
        if not poly.is_valid:
            reason = shapely.is_valid_reason(poly)
            raise InvalidInput(f"{what}[{i}] is not a simple polygon: {reason}",
                               {"field": what, "index": i})
        if poly.area <= 1e-12 * scale * scale:
            raise InvalidInput(f"{what}[{i}] has zero area", {"field": what, "index": i})
        out.append(poly)
    return out


def check_query_points(points: ArrayLike, what: str = "points") -> NDArray[np.float64]:
    """Validate query points ``[x, y]`` or ``[x, y, z]`` (z is ignored).

    Returns
    -------
    xy : (K, 2) float64
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be [x, y] or [x, y, z] points", {"field": what}) from exc
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise InvalidInput(f"{what} must be [x, y] or [x, y, z] points", {"field": what})
    bad = ~np.isfinite(arr[:, :2])
    if bad.any():
        i = int(np.argwhere(bad)[0, 0])
        raise InvalidInput(f"{what}[{i}] is not finite", {"field": what, "index": i})
    return np.ascontiguousarray(arr[:, :2])
