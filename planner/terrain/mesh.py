"""Terrain meshes: building, obstacle cutting and passability.

Conventions used throughout :mod:`planner`
------------------------------------------
- ``vertices`` is an ``(N, 3) float64`` array of ``[x, y, z]`` in the map's local
  metric frame (x east, y north, z up).
- ``faces`` is an ``(M, 3) int64`` array of 0-based vertex indices.
- ``passable`` is an ``(M,) bool`` array; impassable faces (inside an obstacle,
  steeper than the slope limit) stay in the mesh but no path enters them.
- ``cause`` is an ``(M,) int8`` array saying why each impassable face is closed
  (:mod:`planner.terrain.causes`; 0 for a passable face).
- Unreachable distances are ``np.inf``; "no predecessor / no face" is ``-1``.

Obstacles are cut into the mesh: every face that an obstacle's rim crosses is
split along the rim (its pieces keep the plane of the original face), so the
passable region follows the polygon exactly and paths may run along its edge.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import Delaunay, QhullError, cKDTree

from planner.errors import InvalidInput, InvalidMesh
from planner.terrain.causes import derive_causes, map_causes
from planner.terrain.validation import check_grid, check_mesh, check_points, check_polygons

__all__ = [
    "TerrainMesh",
    "cut_obstacles",
    "face_slopes_deg",
    "grid_faces",
    "terrain_from_heightmap",
    "terrain_from_mesh",
    "terrain_from_points",
]


@dataclass(frozen=True, eq=False)
class TerrainMesh:
    """A meshed terrain with its passable faces.

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    passable : (M,) bool
    obstacles : tuple of (K, 2) float64
        The obstacle rings as given (validated), used to tell "in obstacle"
        from "outside the map".
    max_slope_deg : float or None
    cause : (M,) int8
        Why each closed face is closed (:mod:`planner.terrain.causes`); derived from
        the rest when not given (a map stored before causes were recorded).
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    passable: NDArray[np.bool_]
    obstacles: tuple[NDArray[np.float64], ...] = field(default_factory=tuple)
    max_slope_deg: float | None = None
    cause: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))

    def __post_init__(self) -> None:
        if len(self.cause) != len(self.faces):
            steep = np.zeros(len(self.faces), dtype=bool) if self.max_slope_deg is None else \
                face_slopes_deg(self.vertices, self.faces) > self.max_slope_deg + 1e-9
            object.__setattr__(self, "cause", derive_causes(
                self.vertices, self.faces, self.passable, self.obstacles, steep))

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_passable(self) -> int:
        return int(np.count_nonzero(self.passable))

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return ``(min, max)``, each ``(3,)``, over the vertices used by faces."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.faces.reshape(-1)] = True
        picked = self.vertices[used] if not used.all() else self.vertices
        return picked.min(axis=0), picked.max(axis=0)

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """Plain numeric arrays for storage (``np.savez``, no object arrays)."""
        rings = list(self.obstacles)
        lengths = np.array([len(r) for r in rings], dtype=np.int64)
        flat = np.concatenate(rings) if rings else np.zeros((0, 2))
        return {
            "vertices": self.vertices,
            "faces": self.faces,
            "passable": self.passable,
            "obstacle_lengths": lengths,
            "obstacle_points": flat.astype(np.float64),
            "max_slope_deg": np.array(
                [np.nan if self.max_slope_deg is None else self.max_slope_deg]),
            "cause": self.cause,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[Any]]) -> TerrainMesh:
        """Rebuild from :meth:`to_arrays` output."""
        lengths = np.asarray(arrays["obstacle_lengths"], dtype=np.int64)
        flat = np.asarray(arrays["obstacle_points"], dtype=np.float64).reshape(-1, 2)
        splits = np.cumsum(lengths)[:-1]
        rings = tuple(np.split(flat, splits)) if len(lengths) else ()
        slope = float(np.asarray(arrays["max_slope_deg"]).reshape(-1)[0])
        return cls(
            vertices=np.ascontiguousarray(arrays["vertices"], dtype=np.float64),
            faces=np.ascontiguousarray(arrays["faces"], dtype=np.int64),
            passable=np.ascontiguousarray(arrays["passable"], dtype=bool),
            obstacles=rings,
            max_slope_deg=None if np.isnan(slope) else slope,
            cause=np.asarray(arrays["cause"], dtype=np.int8) if "cause" in arrays
            else np.zeros(0, dtype=np.int8),
        )


def grid_faces(rows: int, cols: int, z: NDArray[np.float64] | None = None, dx: float = 1.0,
               dy: float = 1.0) -> NDArray[np.int64]:
    """Split every grid cell into two triangles, along the shorter 3-D diagonal.

    Vertex ``r * cols + c`` is grid node ``(row r, col c)``.

    Returns
    -------
    faces : (2 * (rows - 1) * (cols - 1), 3) int64, counter-clockwise seen from above.
    """
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).reshape(-1)  # (r, c)
    b = a + 1  # (r, c+1)
    d = a + cols  # (r+1, c)
    e = d + 1  # (r+1, c+1)
    if z is None:
        main = np.ones(a.shape, dtype=bool)
    else:
        zf = z.reshape(-1)
        diag_ae = dx * dx + dy * dy + (zf[e] - zf[a]) ** 2
        diag_bd = dx * dx + dy * dy + (zf[d] - zf[b]) ** 2
        main = diag_ae <= diag_bd
    t1 = np.where(main[:, None], np.stack([a, b, e], 1), np.stack([a, b, d], 1))
    t2 = np.where(main[:, None], np.stack([a, e, d], 1), np.stack([b, e, d], 1))
    return np.concatenate([t1, t2]).astype(np.int64)


def face_slopes_deg(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """Angle between each face's plane and the horizontal, in degrees.

    Returns
    -------
    slopes : (M,) float64
    """
    p0, p1, p2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(n, axis=1)
    cos = np.abs(n[:, 2]) / np.where(norm > 0, norm, 1.0)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def terrain_from_heightmap(z: ArrayLike, spacing: float | Sequence[float],
                           origin: Sequence[float] = (0.0, 0.0), *,
                           obstacles: Sequence[ArrayLike] = (),
                           max_slope_deg: float | None = None,
                           robot_radius: float = 0.0,
                           valid: ArrayLike | None = None) -> TerrainMesh:
    """Mesh a height grid: ``z[row][col]`` at ``origin + (col*dx, row*dy)``.

    Parameters
    ----------
    z : (rows, cols) array_like
    spacing : float or (dx, dy)
    origin : (x, y) of ``z[0][0]``
    obstacles, max_slope_deg, robot_radius
        As for every terrain (see :func:`terrain_from_mesh`).
    valid : (rows, cols) bool array_like, optional
        ``False`` marks a grid node without data (a DEM's nodata cell).  Every face
        touching such a node is impassable; its height, which may be anything
        (NaN included), is replaced by the height of the nearest node with data so
        the mesh stays a valid surface.  At least one face must keep data on all
        three corners.

    Examples
    --------
    >>> t = terrain_from_heightmap([[0, 0], [0, 1]], 1.0)
    >>> t.n_vertices, t.n_faces, t.n_passable
    (4, 2, 2)
    >>> nodata = terrain_from_heightmap([[0, 0, 0], [0, 1, 0], [0, 0, float("nan")]], 1.0,
    ...                                 valid=[[1, 1, 1], [1, 1, 1], [1, 1, 0]])
    >>> nodata.n_faces, nodata.n_passable
    (8, 7)
    """
    mask = None
    if valid is not None:
        z, mask = _fill_nodata(z, valid)
    grid, dx, dy, org = check_grid(z, spacing, origin)
    rows, cols = grid.shape
    yy, xx = np.meshgrid(org[1] + dy * np.arange(rows), org[0] + dx * np.arange(cols),
                         indexing="ij")
    vertices = np.column_stack([xx.reshape(-1), yy.reshape(-1), grid.reshape(-1)])
    faces = grid_faces(rows, cols, grid, dx, dy)
    data: NDArray[np.bool_] | None = None
    if mask is not None:
        data = np.asarray(mask.reshape(-1)[faces].all(axis=1), dtype=bool)
    if data is not None and not data.any():
        raise InvalidInput("the height grid has no cell with data on all its corners",
                           {"field": "heightmap.z"})
    return _finish(vertices, faces, obstacles, max_slope_deg, robot_radius, base=data)


def _fill_nodata(z: ArrayLike, valid: ArrayLike) -> tuple[NDArray[np.float64],
                                                          NDArray[np.bool_]]:
    """Heights with every nodata node set to its nearest data node's height.

    Returns
    -------
    z : (rows, cols) float64
    valid : (rows, cols) bool
    """
    from scipy.ndimage import distance_transform_edt

    grid = np.array(z, dtype=np.float64)
    mask = np.asarray(valid, dtype=bool)
    if mask.shape != grid.shape:
        raise InvalidInput(f"the nodata mask has shape {list(mask.shape)}, the heights "
                           f"{list(grid.shape)}", {"field": "heightmap.valid"})
    if not mask.any():
        raise InvalidInput("the height grid has no cell with data", {"field": "heightmap.z"})
    if mask.all():
        return grid, mask
    nearest = distance_transform_edt(~mask, return_distances=False, return_indices=True)
    grid = grid[nearest[0], nearest[1]]
    return grid, mask


def terrain_from_points(points: ArrayLike, *, obstacles: Sequence[ArrayLike] = (),
                        max_slope_deg: float | None = None,
                        robot_radius: float = 0.0) -> TerrainMesh:
    """Mesh scattered ``[x, y, z]`` samples by Delaunay triangulation in xy."""
    pts = check_points(points)
    scale = float(np.ptp(pts[:, :2], axis=0).max())
    if not np.isfinite(scale * scale * scale):
        raise InvalidInput("the points' coordinates are too large to triangulate "
                           f"(they span {scale:.3g})", {"field": "points"})
    try:
        tri = Delaunay(pts[:, :2])
    except QhullError:
        raise InvalidInput("the points span no surface that can be triangulated "
                           "(degenerate: collinear, duplicate or too far apart)",
                           {"field": "points"}) from None
    faces = np.asarray(tri.simplices, dtype=np.int64)
    p0, p1, p2 = (pts[faces[:, i], :2] for i in range(3))
    cross = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - \
        (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    faces = faces[np.abs(cross) > 1e-12 * scale * scale]
    faces = np.where((cross[np.abs(cross) > 1e-12 * scale * scale] < 0)[:, None],
                     faces[:, [0, 2, 1]], faces)
    return _finish(pts, faces, obstacles, max_slope_deg, robot_radius)


def terrain_from_mesh(vertices: ArrayLike, faces: ArrayLike, *,
                      obstacles: Sequence[ArrayLike] = (),
                      max_slope_deg: float | None = None,
                      robot_radius: float = 0.0,
                      passable: ArrayLike | None = None) -> TerrainMesh:
    """Use an explicit triangle mesh (0-based vertex indices).

    ``passable`` (M,) bool, optional: faces passable before obstacles and slope (False:
    e.g. a DEM's nodata); default all.
    """
    verts, tris = check_mesh(vertices, faces)
    base = None
    if passable is not None:
        base = np.asarray(passable, dtype=bool).reshape(-1)
        if base.shape != (len(tris),):
            raise InvalidInput(f"passable has {base.size} entries for {len(tris)} faces",
                               {"field": "passable"})
        if not base.any():
            raise InvalidInput("no face is passable", {"field": "passable"})
    return _finish(verts, tris, obstacles, max_slope_deg, robot_radius, validated=True,
                   base=base)


def _finish(vertices: NDArray[np.float64], faces: NDArray[np.int64],
            obstacles: Sequence[ArrayLike], max_slope_deg: float | None,
            robot_radius: float, validated: bool = False,
            base: NDArray[np.bool_] | None = None) -> TerrainMesh:
    """Validate, cut the obstacles in and mark passability (``base``: faces passable
    before obstacles and slope, default all)."""
    if max_slope_deg is not None:
        slope = float(max_slope_deg)
        if not np.isfinite(slope) or not 0.0 < slope <= 90.0:
            raise InvalidInput("max_slope_deg must be in (0, 90]", {"field": "max_slope_deg"})
    if not np.isfinite(robot_radius) or robot_radius < 0:
        raise InvalidInput("robot_radius must be >= 0", {"field": "robot_radius"})
    if not validated:
        vertices, faces = check_mesh(vertices, faces)
    polys = check_polygons(obstacles)
    rings = tuple(np.asarray(p.exterior.coords[:-1], dtype=np.float64) for p in polys)
    passable = np.ones(len(faces), dtype=bool) if base is None else base.copy()
    in_obstacle = None
    owner = np.arange(len(faces))
    if polys:
        blocked = shapely.union_all(polys)
        if robot_radius > 0:
            blocked = blocked.buffer(robot_radius)
        vertices, faces, cut, owner = cut_obstacles(vertices, faces, blocked)
        passable = cut & passable[owner]  # a piece keeps its face's passability
        in_obstacle = ~cut
    no_data = None if base is None else ~base[owner]
    steep = None
    if max_slope_deg is not None:
        steep = face_slopes_deg(vertices, faces) > float(max_slope_deg) + 1e-9
        passable &= ~steep
    cause = map_causes(no_data, in_obstacle, steep, len(faces))
    return TerrainMesh(vertices=vertices, faces=faces, passable=passable, obstacles=rings,
                       max_slope_deg=None if max_slope_deg is None else float(max_slope_deg),
                       cause=cause)


def cut_obstacles(vertices: NDArray[np.float64], faces: NDArray[np.int64],
                   blocked: shapely.Geometry
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_],
                              NDArray[np.int64]]:
    """Split the faces that an obstacle rim crosses; mark the inside impassable.

    The rim-crossing faces are re-triangulated (constrained Delaunay of their
    pieces inside and outside the obstacle, z from the face's own plane), then
    vertices that coincide are merged so the mesh stays conforming.  Should the
    cut leave a crack (a numerical corner case), the crossing faces are made
    impassable instead, which is conservative.  Vectorised: shapely's array
    operations over the faces whose box meets an obstacle part's box.

    Returns
    -------
    vertices : (N', 3) float64
    faces : (M', 3) int64
    passable : (M',) bool, False inside ``blocked``
    owner : (M',) int64, the input face each output face lies in (and in whose plane)
    """
    tri_xy = vertices[faces][:, :, :2]
    passable = np.ones(len(faces), dtype=bool)
    same = np.arange(len(faces), dtype=np.int64)
    # only faces whose box meets the box of an obstacle part can meet the obstacle
    near = _near_boxes(tri_xy, shapely.bounds(shapely.get_parts(blocked)))
    rings = np.concatenate([tri_xy[near], tri_xy[near, :1]], axis=1)
    triangles = shapely.polygons(rings)
    shapely.prepare(blocked)
    inside = shapely.covered_by(triangles, blocked)
    touches = shapely.intersects(triangles, blocked)
    passable[near[inside]] = False
    # faces the rim crosses or touches: a face that only touches the obstacle at a
    # point of its edge still gets that point as a vertex, so the cut stays conforming
    crossing = touches & ~inside
    crossing_idx = near[crossing]
    if len(crossing_idx) == 0:
        return vertices, faces, passable, same

    # the pieces of each crossing face outside and inside the obstacle, triangulated
    tris = triangles[crossing]
    tri_area = shapely.area(tris)
    pieces_of = np.concatenate([shapely.difference(tris, blocked),
                                shapely.intersection(tris, blocked)])
    piece_face = np.tile(np.arange(len(tris)), 2)
    piece_flag = np.repeat([False, True], len(tris))
    polys, idx = _polygon_parts(pieces_of)
    big = shapely.area(polys) > 1e-14 * tri_area[piece_face[idx]]
    polys, idx = polys[big], idx[big]
    cdt, tidx = _polygon_parts(shapely.constrained_delaunay_triangles(polys))
    idx = idx[tidx]
    big = shapely.area(cdt) > 1e-14 * tri_area[piece_face[idx]]
    cdt, idx = cdt[big], idx[big]
    # the order of a loop over faces, outside pieces first
    order = np.lexsort((piece_flag[idx], piece_face[idx]))
    cdt, idx = cdt[order], idx[order]
    if len(cdt) == 0:
        return vertices, faces, passable, same
    corners_xy = shapely.get_coordinates(shapely.get_exterior_ring(cdt)).reshape(len(cdt), -1, 2)
    new_xy = corners_xy[:, :3]
    new_face_of = crossing_idx[piece_face[idx]]
    new_inside = piece_flag[idx]
    pieces = np.ascontiguousarray(new_xy, dtype=np.float64)  # (P, 3, 2)
    owner = np.asarray(new_face_of, dtype=np.int64)
    # z from the owning face's plane (barycentric in xy)
    corners = vertices[faces[owner]]  # (P, 3, 3)
    z = _plane_z(corners, pieces)
    cand = np.concatenate([pieces.reshape(-1, 2), z.reshape(-1, 1)], axis=1)
    keep = np.ones(len(faces), dtype=bool)
    keep[crossing_idx] = False
    all_vertices = np.concatenate([vertices, cand])
    merged = _merge_close(all_vertices, len(vertices))
    new_faces = merged[len(vertices):].reshape(-1, 3)
    good = (new_faces[:, 0] != new_faces[:, 1]) & (new_faces[:, 1] != new_faces[:, 2]) & \
        (new_faces[:, 0] != new_faces[:, 2])
    new_faces = new_faces[good]
    piece_inside = np.asarray(new_inside, dtype=bool)[good]
    # orient pieces like their owners (counter-clockwise in xy when the owner is)
    p = all_vertices[new_faces][:, :, :2]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - \
        (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    o = tri_xy[owner[good]]
    owner_cross = (o[:, 1, 0] - o[:, 0, 0]) * (o[:, 2, 1] - o[:, 0, 1]) - \
        (o[:, 1, 1] - o[:, 0, 1]) * (o[:, 2, 0] - o[:, 0, 0])
    flip = np.sign(cross) != np.sign(owner_cross)
    new_faces = np.where(flip[:, None], new_faces[:, [0, 2, 1]], new_faces)
    out_faces = np.concatenate([faces[keep], new_faces])
    out_pass = np.concatenate([passable[keep], ~piece_inside])
    out_owner = np.concatenate([same[keep], owner[good]])
    used, remap = np.unique(out_faces, return_inverse=True)
    out_vertices = all_vertices[used]
    out_faces = remap.reshape(-1, 3).astype(np.int64)
    try:
        _check_conforming(vertices, faces, out_vertices, out_faces)
    except InvalidMesh:
        passable[crossing_idx] = False
        return vertices, faces, passable, same
    return out_vertices, out_faces, out_pass, out_owner


def _check_conforming(old_vertices: NDArray[np.float64], old_faces: NDArray[np.int64],
                      new_vertices: NDArray[np.float64], new_faces: NDArray[np.int64]) -> None:
    """Raise when the cut opened a crack or a non-manifold edge.

    A conforming cut keeps the map's rim: its total length is unchanged (rim
    edges may only be split), so any crack shows as extra rim length.
    """
    def rim_length(v: NDArray[np.float64], f: NDArray[np.int64]) -> tuple[float, int]:
        n = np.int64(len(v))
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        keys = np.sort(e.min(axis=1) * n + e.max(axis=1))  # one int64 per edge
        starts = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
        counts = np.diff(np.append(starts, len(keys)))
        rim = keys[starts][counts == 1]
        length = float(np.linalg.norm(v[rim // n] - v[rim % n], axis=1).sum())
        return length, int(np.count_nonzero(counts > 2))

    old_len, _ = rim_length(old_vertices, old_faces)
    new_len, nonmanifold = rim_length(new_vertices, new_faces)
    if nonmanifold or abs(new_len - old_len) > 1e-7 * max(old_len, 1.0):
        raise InvalidMesh("obstacle cut is not conforming")


def _polygons_of(geom: shapely.Geometry) -> list[shapely.Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, shapely.Polygon):
        return [geom]
    if hasattr(geom, "geoms"):
        out: list[shapely.Polygon] = []
        for g in geom.geoms:
            out.extend(_polygons_of(g))
        return out
    return []


def _near_boxes(tri_xy: NDArray[np.float64], boxes: NDArray[np.float64]) -> NDArray[np.int64]:
    """Faces whose xy box meets one of ``boxes`` (``(P, 4)`` as ``xmin, ymin, xmax, ymax``).

    Faces are sorted by their lowest x once; each box then takes the range of faces
    that can reach it (a face is at most the widest face wide), so the work is a loop
    over the boxes, not the faces.

    Returns
    -------
    faces : (F,) int64, ascending
    """
    lo = tri_xy.min(axis=1)
    hi = tri_xy.max(axis=1)
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x = lo[order, 0]
    width = float((hi[:, 0] - lo[:, 0]).max()) if len(lo) else 0.0
    eps = 1e-9 * (float(np.ptp(lo, axis=0).max()) + width if len(lo) else 1.0)
    near = np.zeros(len(lo), dtype=bool)
    for x0, y0, x1, y1 in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        cand = order[np.searchsorted(lo_x, x0 - width - eps, "left"):
                     np.searchsorted(lo_x, x1 + eps, "right")]
        meets = (hi[cand, 0] >= x0 - eps) & (lo[cand, 1] <= y1 + eps) & \
            (hi[cand, 1] >= y0 - eps)
        near[cand[meets]] = True
    return np.flatnonzero(near)


def _polygon_parts(geoms: NDArray[Any]) -> tuple[NDArray[Any], NDArray[np.int64]]:
    """The polygons in ``geoms`` (multi-parts and collections opened, depth first, in
    order; empty parts, lines and points dropped), with the index of the geometry each
    came from."""
    idx = np.arange(len(geoms), dtype=np.int64)
    while len(geoms) and (shapely.get_type_id(geoms) >= 4).any():
        geoms, part_of = shapely.get_parts(geoms, return_index=True)
        idx = idx[part_of]
    keep = (shapely.get_type_id(geoms) == 3) & ~shapely.is_empty(geoms)
    return geoms[keep], idx[keep]


def _plane_z(corners: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """z of points ``xy`` (P, K, 2) on the planes of triangles ``corners`` (P, 3, 3)."""
    a = corners[:, 0, :2][:, None, :]
    e1 = (corners[:, 1, :2] - corners[:, 0, :2])[:, None, :]
    e2 = (corners[:, 2, :2] - corners[:, 0, :2])[:, None, :]
    d = xy - a
    den = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    u = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / den
    v = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / den
    z0 = corners[:, 0, 2][:, None]
    return z0 + u * (corners[:, 1, 2] - corners[:, 0, 2])[:, None] + \
        v * (corners[:, 2, 2] - corners[:, 0, 2])[:, None]


def _merge_close(points: NDArray[np.float64], n_fixed: int) -> NDArray[np.int64]:
    """Map every point to a representative among points closer than a tolerance.

    Points with index below ``n_fixed`` (the original vertices) are preferred
    as representatives.

    Returns
    -------
    rep : (P,) int64
    """
    scale = float(np.ptp(points[:, :2], axis=0).max()) or 1.0
    tol = 1e-9 * scale
    tree = cKDTree(points[:, :2])
    pairs = tree.query_pairs(tol, output_type="ndarray")
    rep = np.arange(len(points), dtype=np.int64)
    if len(pairs) == 0:
        return rep
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(points), len(points)))
    _, labels = connected_components(graph, directed=False)
    # representative: smallest index in each component (original vertices come first)
    order = np.argsort(labels, kind="stable")
    first = np.ones(len(order), dtype=bool)
    first[1:] = labels[order][1:] != labels[order][:-1]
    rep_of_label = np.empty(labels.max() + 1, dtype=np.int64)
    rep_of_label[labels[order][first]] = order[first]
    return rep_of_label[labels]
