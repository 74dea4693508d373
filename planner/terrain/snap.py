"""Snapping: move points in closed ground to the nearest passable surface point.

A point that falls on an impassable face (an obstacle, a slope above the limit, a
robot profile's closed band, missing data) is moved, when passable ground lies
within a given horizontal distance, to the exact nearest point of the passable
faces in the xy plane: point-to-triangle distances over the candidate faces a
k-d tree of face centres finds, vectorised over (point, face) pairs.  The moved
point's height is that of the passable face it lands on, so it lies on the surface.

The nearest point is searched in the xy plane because that is where requests put
their points (``[x, y]``, z dropped onto the surface).  :func:`place_points` is the
one step every query takes: classify the points, name why a closed one is closed,
and move those within the snap radius.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from planner.errors import InObstacle, OutsideMap
from planner.terrain.causes import CAUSE_NAMES, OBSTACLE
from planner.terrain.locate import FaceLocator

__all__ = [
    "Classify",
    "LazySnapper",
    "NearestPassable",
    "PassableSnapper",
    "Placed",
    "classify_points",
    "closed_ground",
    "nearest_on_triangles",
    "place_points",
]

# (point, face) pairs examined at once
_BLOCK = 1 << 20


@dataclass(frozen=True)
class NearestPassable:
    """Where :meth:`PassableSnapper.snap` moved each point.

    Attributes
    ----------
    xyz : (K, 3) float64
        The nearest passable surface point; nan rows where none lies within the radius.
    face : (K,) int64
        The passable face (index into the mesh's faces) it lies on; -1 where none.
    distance : (K,) float64
        Horizontal distance from the point to ``xyz``; ``np.inf`` where none.
    """

    xyz: NDArray[np.float64]
    face: NDArray[np.int64]
    distance: NDArray[np.float64]

    @property
    def found(self) -> NDArray[np.bool_]:
        """``(K,) bool``: a passable point lies within the radius."""
        return np.asarray(self.face >= 0)


def nearest_on_triangles(p: NDArray[np.float64], tri: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nearest point of each triangle to each point, in the plane.

    Parameters
    ----------
    p : (P, 2) float64
        One point per pair.
    tri : (P, 3, 2) float64
        One triangle per pair (either winding; degenerate triangles are their edges).

    Returns
    -------
    nearest : (P, 2) float64
    bary : (P, 3) float64
        Barycentric coordinates of ``nearest`` in the triangle (they sum to 1).

    Examples
    --------
    >>> tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]] * 3)
    >>> q, b = nearest_on_triangles(np.array([[0.2, 0.2], [2.0, 0.5], [-1.0, -1.0]]), tri)
    >>> q.round(6).tolist()
    [[0.2, 0.2], [1.0, 0.0], [0.0, 0.0]]
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    d = p - a
    safe = np.where(det != 0.0, det, 1.0)
    u = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / safe
    v = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / safe
    inside = (det != 0.0) & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
    best = np.where(inside[:, None], p, np.nan)
    best_d2 = np.where(inside, 0.0, np.inf)
    bary = np.where(inside[:, None], np.column_stack([1.0 - u - v, u, v]), np.nan)
    # otherwise the nearest point lies on one of the three edges
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        s, t = tri[:, i], tri[:, j]
        edge = t - s
        length2 = np.einsum("pk,pk->p", edge, edge)
        along = np.einsum("pk,pk->p", p - s, edge) / np.where(length2 > 0, length2, 1.0)
        along = np.clip(np.where(length2 > 0, along, 0.0), 0.0, 1.0)
        q = s + along[:, None] * edge
        d2 = np.einsum("pk,pk->p", p - q, p - q)
        better = d2 < best_d2
        best = np.where(better[:, None], q, best)
        best_d2 = np.where(better, d2, best_d2)
        w = np.zeros((len(p), 3))
        w[:, i] = 1.0 - along
        w[:, j] = along
        w[:, k] = 0.0
        bary = np.where(better[:, None], w, bary)
    return best, bary


class PassableSnapper:
    """Nearest passable surface points of one mesh, for points in closed ground.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    passable : (M,) bool

    Examples
    --------
    >>> from planner.terrain.mesh import terrain_from_heightmap
    >>> t = terrain_from_heightmap([[0, 0, 0], [0, 0, 0]], 1.0,
    ...                            obstacles=[[[1.0, -1.0], [3.0, -1.0], [3.0, 2.0], [1.0, 2.0]]])
    >>> s = PassableSnapper(t.vertices, t.faces, t.passable).snap([[1.75, 0.5]], 1.0)
    >>> s.xyz.round(6).tolist(), s.distance.round(6).tolist()
    ([[1.0, 0.5, 0.0]], [0.75])
    """

    def __init__(self, vertices: NDArray[np.float64], faces: NDArray[np.int64],
                 passable: NDArray[np.bool_]) -> None:
        self._vertices = np.asarray(vertices, dtype=np.float64)
        self._faces = np.asarray(faces, dtype=np.int64)
        self._open = np.flatnonzero(np.asarray(passable, dtype=bool)).astype(np.int64)
        tri = self._vertices[self._faces[self._open]][:, :, :2]  # (F, 3, 2)
        self._tri = np.ascontiguousarray(tri)
        centre = tri.mean(axis=1) if len(tri) else np.zeros((0, 2))
        # every point of a face lies within its reach of the face's centre
        reach = np.linalg.norm(tri - centre[:, None, :], axis=2).max(axis=1) \
            if len(tri) else np.zeros(0)
        self._reach = float(reach.max()) if len(reach) else 0.0
        self._tree = cKDTree(centre) if len(centre) else None

    def corners(self, face: NDArray[np.int64]) -> NDArray[np.float64]:
        """``(F, 3, 3)`` corners of ``face`` (indices into the mesh's faces)."""
        return self._vertices[self._faces[face]]

    def snap(self, xy: ArrayLike, radius: float) -> NearestPassable:
        """The nearest passable surface point to each point, within ``radius`` in xy.

        Parameters
        ----------
        xy : (K, 2) array_like
            Points (extra columns are ignored).
        radius : float
            Largest horizontal distance a point may move, ``>= 0``.

        Returns
        -------
        NearestPassable
            A point already on a passable face comes back where it is (distance 0).
        """
        pts = np.asarray(xy, dtype=np.float64)
        pts = pts.reshape(len(pts), -1)[:, :2]
        k = len(pts)
        out = np.full((k, 3), np.nan)
        face = np.full(k, -1, dtype=np.int64)
        dist = np.full(k, np.inf)
        if k == 0 or self._tree is None or not radius >= 0.0:
            return NearestPassable(out, face, dist)
        # the nearest face centre bounds the distance to the passable ground from above
        centre_d, _ = self._tree.query(pts)
        bound = np.minimum(float(radius), np.asarray(centre_d, dtype=np.float64))
        near = self._tree.query_ball_point(pts, bound + self._reach * (1.0 + 1e-12) + 1e-300)
        counts = np.fromiter((len(n) for n in near), dtype=np.int64, count=k)
        owner = np.repeat(np.arange(k), counts)
        cand = np.fromiter((f for n in near for f in n), dtype=np.int64, count=int(counts.sum()))
        best_d2 = np.full(k, np.inf)
        best_xy = np.full((k, 2), np.nan)
        best_bary = np.full((k, 3), np.nan)
        best_face = np.full(k, -1, dtype=np.int64)
        for start in range(0, len(cand), _BLOCK):
            o = owner[start:start + _BLOCK]
            c = cand[start:start + _BLOCK]
            q, bary = nearest_on_triangles(pts[o], self._tri[c])
            d2 = np.einsum("pk,pk->p", pts[o] - q, pts[o] - q)
            # the best pair of each point in this block (ties: the lowest face)
            order = np.lexsort((c, d2, o))
            first = np.ones(len(order), dtype=bool)
            first[1:] = o[order][1:] != o[order][:-1]
            sel = order[first]
            po = o[sel]
            better = d2[sel] < best_d2[po]
            po, sel = po[better], sel[better]
            best_d2[po] = d2[sel]
            best_xy[po] = q[sel]
            best_bary[po] = bary[sel]
            best_face[po] = c[sel]
        dist_all = np.sqrt(best_d2)
        ok = (best_face >= 0) & (dist_all <= float(radius))
        chosen = self._open[best_face[ok]]
        corners = self._vertices[self._faces[chosen]]  # (F, 3, 3)
        z = np.einsum("fk,fk->f", best_bary[ok], corners[:, :, 2])
        out[ok] = np.column_stack([best_xy[ok], z])
        face[ok] = chosen
        dist[ok] = dist_all[ok]
        return NearestPassable(out, face, dist)


Classify = Callable[[NDArray[np.float64]],
                    tuple[NDArray[np.int64], NDArray[np.float64], list[str]]]
"""What :func:`place_points` asks of a surface: for ``(K, 2)`` points, the face of the
whole mesh under each (-1 outside), the surface point (nan unless passable) and the
status ``"ok"``, ``"outside_map"`` or ``"in_obstacle"``."""


def classify_points(locator: FaceLocator, blocked: shapely.Geometry | None, tol: float,
                    xy: NDArray[np.float64]
                    ) -> tuple[NDArray[np.int64], NDArray[np.float64], list[str]]:
    """A surface's :data:`Classify`: faces (of the whole mesh), surface points and
    statuses of validated ``xy``.  A point inside an obstacle polygon (``blocked``) is
    ``"in_obstacle"`` unless within ``tol`` of its rim, like the map's own rim."""
    loc = locator.locate(xy)
    status = np.where(loc.face < 0, "outside_map",
                      np.where(loc.passable, "ok", "in_obstacle")).astype(object)
    if blocked is not None and len(xy):
        inside = shapely.contains_xy(blocked, xy[:, 0], xy[:, 1])
        near_rim = shapely.distance(blocked.boundary, shapely.points(xy)) <= tol
        status[(status == "ok") & inside & ~near_rim] = "in_obstacle"
    xyz = np.where((status == "ok")[:, None], loc.xyz, np.nan)
    return loc.face, xyz, [str(s) for s in status]


@dataclass(frozen=True)
class Placed:
    """Points placed on a surface: dropped on it, moved off closed ground when allowed.

    Attributes
    ----------
    xyz : (K, 3) float64
        The surface point used; nan where the status is not ``"ok"``.
    status : list of str
        ``"ok"``, ``"outside_map"`` or ``"in_obstacle"`` (after snapping).
    cause : list of str or None
        Why a point's ground is closed (``"obstacle"``, ``"slope"``, ``"profile"``,
        ``"nodata"``), for every point that fell in closed ground, moved or not.
    moved : (K,) bool
        The point was in closed ground and moved to passable ground.
    distance : (K,) float64
        How far it moved, in xy (0 for the others).
    """

    xyz: NDArray[np.float64]
    status: list[str]
    cause: list[str | None]
    moved: NDArray[np.bool_]
    distance: NDArray[np.float64]

    def check(self, what: str, xy: NDArray[np.float64]) -> None:
        """Raise for the first point not on passable ground.

        Raises
        ------
        OutsideMap, InObstacle
            With ``detail={"field": what, "index": i}`` (plus ``"cause"`` for
            :class:`InObstacle`).
        """
        for i, s in enumerate(self.status):
            if s == "outside_map":
                raise OutsideMap(f"{what}[{i}] {xy[i].tolist()} lies outside the map",
                                 {"field": what, "index": i})
            if s == "in_obstacle":
                cause = self.cause[i]
                raise InObstacle(f"{what}[{i}] {xy[i].tolist()} {closed_ground(cause)}",
                                 {"field": what, "index": i, "cause": cause})


def closed_ground(cause: str | None) -> str:
    """How an answer words a point on closed ground of this cause."""
    return {"slope": "lies on ground steeper than the map's slope limit",
            "profile": "lies on ground the robot profile closes (steeper than its "
                       "max_slope_deg or within its clearance of an obstacle)",
            "nodata": "lies where the terrain has no data",
            }.get(cause or "", "lies inside an obstacle or an impassable area")


def place_points(xy: NDArray[np.float64], classify: Classify, cause: NDArray[np.int8],
                 snapper: Callable[[], PassableSnapper], snap_radius: float = 0.0
                 ) -> Placed:
    """Drop ``xy`` on a surface; move the points in closed ground within ``snap_radius``.

    Parameters
    ----------
    xy : (K, 2) float64
        Validated query points.
    classify : Classify
        The surface's point classification.
    cause : (M,) int8
        The cause code of each face of the surface (:mod:`planner.terrain.causes`).
    snapper : callable
        Gives the surface's :class:`PassableSnapper` (asked only when a point moves).
    snap_radius : float
        Largest horizontal move, ``>= 0``; 0 moves nothing.

    Returns
    -------
    Placed

    Notes
    -----
    A point on a passable face that the obstacle test still puts inside a polygon
    (beyond the rim's tolerance) is an ``obstacle``.  A moved point lands on the rim
    of the passable ground; it is classified again there, and should rounding put it
    a hair outside, it is nudged into its face by ``1e-9`` of the face's size.
    """
    k = len(xy)
    face, xyz, status = classify(xy)
    causes: list[str | None] = [None] * k
    for i in np.flatnonzero(np.array([s == "in_obstacle" for s in status], dtype=bool)):
        f = int(face[i])
        code = int(cause[f]) if f >= 0 else OBSTACLE
        causes[int(i)] = CAUSE_NAMES[code] or CAUSE_NAMES[OBSTACLE]
    moved = np.zeros(k, dtype=bool)
    distance = np.zeros(k)
    closed = np.flatnonzero(np.array([c is not None for c in causes], dtype=bool))
    if snap_radius > 0.0 and len(closed):
        snap = snapper()
        found = snap.snap(xy[closed], snap_radius)
        idx = closed[found.found]
        if len(idx):
            to = found.xyz[found.found]
            to = _inside(snap, to, found.face[found.found], classify)
            _, again, st = classify(np.ascontiguousarray(to[:, :2]))
            for j, i in enumerate(idx.tolist()):
                if st[j] == "ok":
                    xyz[i] = again[j]
                    status[i] = "ok"
                    moved[i] = True
                    distance[i] = float(np.hypot(*(again[j, :2] - xy[i])))
    return Placed(xyz=xyz, status=status, cause=causes, moved=moved, distance=distance)


def _inside(snap: PassableSnapper, to: NDArray[np.float64], face: NDArray[np.int64],
            classify: Classify) -> NDArray[np.float64]:
    """``to`` (points on the rims of passable ``face``), nudged into their faces where
    classifying them again would not say ``"ok"``."""
    _, _, status = classify(np.ascontiguousarray(to[:, :2]))
    off = np.flatnonzero(np.array([s != "ok" for s in status], dtype=bool))
    if not len(off):
        return to
    out = to.copy()
    corners = snap.corners(face[off])  # (F, 3, 3)
    centre = corners.mean(axis=1)
    size = np.ptp(corners[:, :, :2], axis=1).max(axis=1)
    step = centre - to[off]
    step /= np.maximum(np.linalg.norm(step[:, :2], axis=1), 1e-300)[:, None]
    out[off] = to[off] + 1e-9 * size[:, None] * step
    return out


class LazySnapper:
    """A :class:`PassableSnapper` of one mesh, built on the first call (thread-safe).

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    passable : (M,) bool
    """

    def __init__(self, vertices: NDArray[np.float64], faces: NDArray[np.int64],
                 passable: NDArray[np.bool_]) -> None:
        self._mesh = (vertices, faces, passable)
        self._lock = threading.Lock()
        self._built: PassableSnapper | None = None

    def __call__(self) -> PassableSnapper:
        with self._lock:
            if self._built is None:
                self._built = PassableSnapper(*self._mesh)
            return self._built
