"""``/v1/plan``: allocate targets to robots and sequence every route."""

from __future__ import annotations

import time

from fastapi import APIRouter

from schemas.plan import PlanRequest, PlanResponse
from service.api.bodies import check_plan_counts, offloaded_route
from service.api.deps import PoolDep, SettingsDep, SolversDep
from service.api.docs import errors
from service.usecases import plan as planning

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["plan"], route_class=offloaded_route(check_plan_counts))


@router.post("/plan", response_model=PlanResponse, responses=errors(401, 404, 413, 422, 503))
async def plan(body: PlanRequest, solvers: SolversDep, settings: SettingsDep,
               pool: PoolDep) -> PlanResponse:
    """Allocate targets to robots and order each route within `time_limit_ms`."""
    started = time.monotonic()
    planning.check_plan_size(body, settings)
    return await pool.compute(body.time_limit_ms / 1000.0 + settings.compute_timeout_s,
                              planning.compute_plan, solvers, body, started=started,
                              pool=pool, plan_workers=settings.plan_workers)
