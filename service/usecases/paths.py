"""``/route`` and ``/matrix``: request schemas → planner arrays → answer schemas.

Runs in a worker thread.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from planner.errors import InObstacle, OutsideMap
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile
from schemas.common import LineString, RobotProfile
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from service.compute.progress import NO_PROGRESS, Progress
from service.compute.solvers import SolverCache
from service.core.errors import TooBig

__all__ = [
    "check_matrix_size", "compute_matrix", "compute_route", "locate", "point_error",
    "profile_of", "xy", "xyz_list",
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
           map_solver: Callable[[], SurfaceSolver] | None = None) -> NDArray[np.float64]:
    """Snap ``points`` onto the surface; errors name the request ``field`` and index.

    ``map_solver`` gives the map's own solver when ``solver`` is a robot profile's: a
    point passable on the map but closed by the profile is then said to be so.
    """
    try:
        return np.asarray(solver.locate(points), dtype=np.float64)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        index = detail.get("index")
        single = len(points) == 1 or not isinstance(index, int)
        where = field if single else f"{field}[{index}]"
        point = points[0 if single else index]
        closed = isinstance(exc, InObstacle) and map_solver is not None and \
            map_solver().classify(point[None, :2])[1][0] == "ok"
        raise point_error(exc, where, point, {**detail, "field": field},
                          profile_closed=closed) from None


def point_error(exc: OutsideMap | InObstacle, where: str, point: NDArray[np.float64],
                detail: dict[str, object], *, profile_closed: bool = False
                ) -> OutsideMap | InObstacle:
    """The same error kind, with a message naming the request field.

    ``profile_closed``: the point is passable on the map but not for the robot profile
    (``detail`` then says ``"profile": true``).
    """
    coords = [float(v) for v in point[:2]]
    if isinstance(exc, OutsideMap):
        return OutsideMap(f"{where} {coords} lies outside the map", detail)
    if profile_closed:
        return InObstacle(f"{where} {coords} is passable on the map but not for the profile: "
                          f"steeper than its max_slope_deg or within its clearance of an "
                          f"obstacle", {**detail, "profile": True})
    return InObstacle(f"{where} {coords} lies inside an obstacle or an impassable area", detail)


def compute_route(solvers: SolverCache, map_id: str, request: RouteRequest) -> RouteResponse:
    """Shortest surface path of one pair (on the request profile's surface, if any)."""
    profile = profile_of(request.profile)
    solver = solvers.get(map_id, profile)
    own = None if profile is None else (lambda: solvers.get(map_id))
    a = locate(solver, xy([request.from_]), "from", map_solver=own)
    b = locate(solver, xy([request.to]), "to", map_solver=own)
    path = solver.route(a[0], b[0], method=request.method)
    coords = xyz_list(path.points)
    return RouteResponse(distance=float(path.distance), method=request.method,
                         from_=coords[0], to=coords[-1],
                         geometry=LineString(coordinates=coords))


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
    profile = profile_of(request.profile)
    solver = solvers.get(map_id, profile)
    own = None if profile is None else (lambda: solvers.get(map_id))
    progress.phase("matrix")
    sources = locate(solver, xy(request.sources), "sources", map_solver=own)
    if request.destinations is None:
        destinations = sources
        dist = solvers.matrix(map_id, solver, sources, method=request.method,
                              deadline=deadline, effort=request.effort,
                              progress=progress.advance, profile=profile)
    else:
        destinations = locate(solver, xy(request.destinations), "destinations",
                              map_solver=own)
        dist = solvers.matrix(map_id, solver, sources, destinations, method=request.method,
                              deadline=deadline, effort=request.effort,
                              progress=progress.advance, profile=profile)
    rows = [[float(d) if math.isfinite(d) else None for d in row]
            for row in np.asarray(dist, dtype=np.float64).tolist()]
    return MatrixResponse(distances=rows, sources=xyz_list(sources),
                          destinations=xyz_list(destinations), method=request.method)
