"""``/route`` and ``/matrix``: request schemas → planner arrays → answer schemas.

Runs in a worker thread.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.errors import InObstacle, OutsideMap
from planner.geodesic import SurfaceSolver
from schemas.common import LineString
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from service.errors import TooBig
from service.solvers import SolverCache

__all__ = [
    "check_matrix_size", "compute_matrix", "compute_route", "locate", "point_error", "xy",
    "xyz_list",
]


def xy(points: Sequence[Sequence[float]]) -> NDArray[np.float64]:
    """``(K, 2)`` xy of request points (``[x, y]`` or ``[x, y, z]``; z is ignored)."""
    return np.array([p[:2] for p in points], dtype=np.float64).reshape(-1, 2)


def xyz_list(points: NDArray[np.float64]) -> list[list[float]]:
    """``(K, 3)`` surface points as JSON lists."""
    rows: list[list[float]] = np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist()
    return rows


def locate(solver: SurfaceSolver, points: NDArray[np.float64], field: str
           ) -> NDArray[np.float64]:
    """Snap ``points`` onto the surface; errors name the request ``field`` and index."""
    try:
        return np.asarray(solver.locate(points), dtype=np.float64)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        index = detail.get("index")
        single = len(points) == 1 or not isinstance(index, int)
        where = field if single else f"{field}[{index}]"
        raise point_error(exc, where, points[0 if single else index],
                          {**detail, "field": field}) from None


def point_error(exc: OutsideMap | InObstacle, where: str, point: NDArray[np.float64],
                detail: dict[str, object]) -> OutsideMap | InObstacle:
    """The same error kind, with a message naming the request field."""
    coords = [float(v) for v in point[:2]]
    if isinstance(exc, OutsideMap):
        return OutsideMap(f"{where} {coords} lies outside the map", detail)
    return InObstacle(f"{where} {coords} lies inside an obstacle or an impassable area", detail)


def compute_route(solvers: SolverCache, map_id: str, request: RouteRequest) -> RouteResponse:
    """Shortest surface path of one pair."""
    solver = solvers.get(map_id)
    a = locate(solver, xy([request.from_]), "from")
    b = locate(solver, xy([request.to]), "to")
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
                   deadline: float | None = None) -> MatrixResponse:
    """Surface distances between every source and destination.

    ``deadline`` is a ``time.monotonic()`` value after which the matrix stops with
    :class:`planner.errors.SolveTimeout` (503 ``Timeout``).
    """
    solver = solvers.get(map_id)
    sources = locate(solver, xy(request.sources), "sources")
    if request.destinations is None:
        destinations = sources
        dist = solvers.matrix(map_id, solver, sources, method=request.method,
                              deadline=deadline, effort=request.effort)
    else:
        destinations = locate(solver, xy(request.destinations), "destinations")
        dist = solvers.matrix(map_id, solver, sources, destinations, method=request.method,
                              deadline=deadline, effort=request.effort)
    rows = [[float(d) if math.isfinite(d) else None for d in row]
            for row in np.asarray(dist, dtype=np.float64).tolist()]
    return MatrixResponse(distances=rows, sources=xyz_list(sources),
                          destinations=xyz_list(destinations), method=request.method)
