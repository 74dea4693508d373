"""``/v1/maps/{map_id}/route``, ``/v1/maps/{map_id}/matrix`` and the ground under one
point, ``/v1/maps/{map_id}/point``."""

from __future__ import annotations

import time

from fastapi import APIRouter

from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from schemas.terrain import PointInfo
from service.api.bodies import check_matrix_counts, offloaded_route
from service.api.deps import PoolDep, SettingsDep, SolversDep
from service.api.docs import errors
from service.usecases import paths

__all__ = ["router"]

router = APIRouter(prefix="/v1/maps/{map_id}", tags=["paths"],
                   route_class=offloaded_route(check_matrix_counts))


@router.post("/route", response_model=RouteResponse, responses=errors(401, 404, 413, 422, 503))
async def route(map_id: str, body: RouteRequest, solvers: SolversDep, settings: SettingsDep,
                pool: PoolDep) -> RouteResponse:
    """Shortest passable path on the surface between two points."""
    return await pool.compute(settings.compute_timeout_s, paths.compute_route, solvers, map_id,
                          body)


@router.post("/matrix", response_model=MatrixResponse,
             responses=errors(401, 404, 413, 422, 503))
async def matrix(map_id: str, body: MatrixRequest, solvers: SolversDep, settings: SettingsDep,
                 pool: PoolDep) -> MatrixResponse:
    """Surface distances from every source to every destination (null: unreachable)."""
    paths.check_matrix_size(body, settings.max_matrix_cells)
    deadline = time.monotonic() + settings.compute_timeout_s
    return await pool.compute(settings.compute_timeout_s, paths.compute_matrix, solvers,
                              map_id, body, deadline=deadline)


@router.get("/point", response_model=PointInfo, responses=errors(401, 404, 422, 503))
async def read_point(map_id: str, x: float, y: float, solvers: SolversDep, settings: SettingsDep,
                     pool: PoolDep, snap_radius: float = 0.0) -> PointInfo:
    """The ground under one point: height, slope, passable or why not, where it snaps to."""
    return await pool.compute(settings.compute_timeout_s, paths.point_info, solvers, map_id,
                              x, y, snap_radius)
