"""``/route`` and ``/matrix``: request schemas → planner arrays → answer schemas.

Runs in a worker thread.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.errors import InObstacle, InvalidInput, OutsideMap
from planner.geodesic import SurfaceSolver
from planner.geodesic.elevation import path_elevation
from planner.terrain import Profile, face_slopes_deg
from planner.terrain.snap import closed_ground
from schemas.common import LineString, RobotProfile
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from schemas.terrain import PointInfo, PointSnap
from service.compute.progress import NO_PROGRESS, Progress
from service.compute.solvers import SolverCache
from service.core.errors import TooBig
from service.usecases.geo import (
    matrix_answer,
    matrix_in_frame,
    reprojection,
    request_view,
    route_answer,
    route_in_frame,
)

__all__ = [
    "check_matrix_size", "compute_matrix", "compute_route", "locate", "point_error",
    "point_info", "profile_of", "xy", "xyz_list",
]


def xy(points: Sequence[Sequence[float]]) -> NDArray[np.float64]:
    """``(K, 2)`` xy of request points (``[x, y]`` or ``[x, y, z]``; z is ignored)."""
    return np.array([p[:2] for p in points], dtype=np.float64).reshape(-1, 2)


def xyz_list(points: NDArray[np.float64]) -> list[list[float]]:
    """``(K, 3)`` surface points as JSON lists."""
    rows: list[list[float]] = np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist()
    return rows


def profile_of(spec: RobotProfile | None) -> Profile | None:
    """The planner's profile of a request's ``profile`` (None: the map as stored)."""
    if spec is None:
        return None
    return Profile(max_slope_deg=spec.max_slope_deg, clearance=spec.clearance)


def locate(solver: SurfaceSolver, points: NDArray[np.float64], field: str, *,
           snap_radius: float = 0.0) -> NDArray[np.float64]:
    """Drop ``points`` onto the surface, moving those in closed ground within
    ``snap_radius`` of passable ground; errors name the request ``field``, the index
    and why the ground is closed."""
    try:
        return np.asarray(solver.locate(points, snap_radius=snap_radius), dtype=np.float64)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        index = detail.get("index")
        single = len(points) == 1 or not isinstance(index, int)
        where = field if single else f"{field}[{index}]"
        point = points[0 if single else index]
        raise point_error(exc, where, point, {**detail, "field": field}) from None


def point_error(exc: OutsideMap | InObstacle, where: str, point: NDArray[np.float64],
                detail: dict[str, object]) -> OutsideMap | InObstacle:
    """The same error kind, with a message naming the request field and, for closed
    ground, its ``detail["cause"]`` (a point passable on the map but not for the robot
    profile also says ``"profile": true``)."""
    coords = [float(v) for v in point[:2]]
    if isinstance(exc, OutsideMap):
        return OutsideMap(f"{where} {coords} lies outside the map", detail)
    cause = detail.get("cause")
    if cause == "profile":
        return InObstacle(f"{where} {coords} is passable on the map but not for the profile: "
                          f"steeper than its max_slope_deg or within its clearance of an "
                          f"obstacle", {**detail, "profile": True})
    named = cause if isinstance(cause, str) else None
    return InObstacle(f"{where} {coords} {closed_ground(named)}", detail)


def compute_route(solvers: SolverCache, map_id: str, request: RouteRequest) -> RouteResponse:
    """Shortest surface path of one pair (on the request profile's surface, if any), in
    the request's CRS."""
    view = request_view(solvers.store.get(map_id), request.crs)
    request = route_in_frame(request, view)
    solver = solvers.get(map_id, profile_of(request.profile))
    a = locate(solver, xy([request.from_]), "from", snap_radius=request.snap_radius)
    b = locate(solver, xy([request.to]), "to", snap_radius=request.snap_radius)
    path = solver.route(a[0], b[0], method=request.method)
    coords = xyz_list(path.points)
    terrain = path_elevation(path.points)
    return route_answer(RouteResponse(
        distance=float(path.distance), method=request.method, from_=coords[0], to=coords[-1],
        geometry=LineString(coordinates=coords), climb=terrain.climb, descent=terrain.descent,
        max_slope_deg=terrain.max_slope_deg), view)


def check_matrix_size(request: MatrixRequest, max_cells: int) -> None:
    """Refuse a matrix above ``max_cells`` before any work is queued."""
    rows = len(request.sources)
    cols = len(request.destinations) if request.destinations is not None else rows
    if rows * cols > max_cells:
        raise TooBig(f"the matrix has {rows}x{cols} = {rows * cols} cells; the limit is "
                     f"{max_cells}", {"limit": "max_matrix_cells", "max": max_cells,
                                      "got": rows * cols})


def compute_matrix(solvers: SolverCache, map_id: str, request: MatrixRequest, *,
                   deadline: float | None = None,
                   progress: Progress = NO_PROGRESS) -> MatrixResponse:
    """Surface distances between every source and destination (on the request profile's
    surface, if any).

    ``deadline`` is a ``time.monotonic()`` value after which the matrix stops with
    :class:`planner.errors.SolveTimeout` (503 ``Timeout``).  ``progress`` hears of the
    phases ``preparing`` (the map's solver) and ``matrix`` (pair by pair).
    """
    progress.phase("preparing")
    view = request_view(solvers.store.get(map_id), request.crs)
    request = matrix_in_frame(request, view)
    profile = profile_of(request.profile)
    solver = solvers.get(map_id, profile)
    progress.phase("matrix")
    snap = request.snap_radius
    sources = locate(solver, xy(request.sources), "sources", snap_radius=snap)
    if request.destinations is None:
        destinations = sources
        dist = solvers.matrix(map_id, solver, sources, method=request.method,
                              deadline=deadline, effort=request.effort,
                              progress=progress.advance, profile=profile)
    else:
        destinations = locate(solver, xy(request.destinations), "destinations",
                              snap_radius=snap)
        dist = solvers.matrix(map_id, solver, sources, destinations, method=request.method,
                              deadline=deadline, effort=request.effort,
                              progress=progress.advance, profile=profile)
    rows = [[float(d) if math.isfinite(d) else None for d in row]
            for row in np.asarray(dist, dtype=np.float64).tolist()]
    return matrix_answer(MatrixResponse(distances=rows, sources=xyz_list(sources),
                                        destinations=xyz_list(destinations),
                                        method=request.method), view)


def point_info(solvers: SolverCache, map_id: str, x: float, y: float,
               snap_radius: float = 0.0) -> PointInfo:
    """The ground under ``(x, y)`` on the map as stored: its surface point and slope,
    whether it is passable and why not, and where it moves within ``snap_radius``."""
    for name, value in (("x", x), ("y", y), ("snap_radius", snap_radius)):
        if not math.isfinite(value):
            raise InvalidInput(f"{name} must be a finite number", {"field": name})
    if snap_radius < 0:
        raise InvalidInput("snap_radius must be >= 0", {"field": "snap_radius"})
    solver = solvers.get(map_id)
    terrain = solver.terrain
    point = np.array([[x, y]], dtype=np.float64)
    under = solver.under(point)
    placed = solver.place(point, snap_radius=snap_radius)
    face = int(under.face[0])
    if face < 0:
        return PointInfo(x=x, y=y, status="outside_map", point=None, slope_deg=None, cause=None,
                         max_slope_deg=terrain.max_slope_deg)
    slope = float(face_slopes_deg(terrain.vertices, terrain.faces[face:face + 1])[0])
    snapped = None
    if placed.moved[0]:
        snapped = PointSnap(to=xyz_list(placed.xyz[:1])[0], distance=float(placed.distance[0]))
    meta = solvers.store.get(map_id)
    lonlat = None
    if meta.crs is not None:
        # a geo-referenced map: where the point lies on Earth, [lon, lat] (EPSG:4326)
        lon_lat = reprojection(meta.crs.frame, "EPSG:4326").forward(point)[0]
        if np.isfinite(lon_lat).all():
            lonlat = [float(lon_lat[0]), float(lon_lat[1])]
    return PointInfo(x=x, y=y, status="ok" if placed.cause[0] is None else "in_obstacle",
                     point=xyz_list(under.xyz[:1])[0], slope_deg=slope, cause=placed.cause[0],  # type: ignore[arg-type]
                     snapped=snapped, max_slope_deg=terrain.max_slope_deg, lonlat=lonlat)
