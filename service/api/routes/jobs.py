"""``/v1/jobs``: long work (plans, matrices, map uploads) with progress and cancel."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request, Response, status

from schemas.jobs import JobView
from service.api.bodies import check_job_counts, offloaded_route
from service.api.deps import JobsDep, SettingsDep
from service.api.docs import errors
from service.jobs.registry import parse_job

__all__ = ["router"]

router = APIRouter(prefix="/v1/jobs", tags=["jobs"],
                   route_class=offloaded_route(check_job_counts))

# Parsed in a worker thread (a map job carries a whole terrain), so declared here.
_JOB_CREATE_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/JobCreate"}}},
    }
}


@router.post("", response_model=JobView, status_code=status.HTTP_202_ACCEPTED,
             openapi_extra=_JOB_CREATE_BODY, responses=errors(401, 413, 422, 503))
async def create_job(request: Request, response: Response, registry: JobsDep,
                     settings: SettingsDep) -> JobView:
    """Start a plan, a matrix or a map upload in the background; follow it at `Location`."""
    body = await request.body()
    # validated beside the event loop but not on the pool: a job is accepted (or refused)
    # at once even while every worker is busy
    spec = await asyncio.to_thread(parse_job, body, settings)
    job = await registry.submit(spec, body)
    response.headers["Location"] = f"/v1/jobs/{job.job_id}"
    return job


@router.get("/{job_id}", response_model=JobView, responses=errors(401, "404-job", 503))
async def get_job(job_id: str, registry: JobsDep) -> JobView:
    """Status, progress and phase of a job; its result or error once finished."""
    return await registry.get(job_id)


@router.delete("/{job_id}", response_model=JobView,
               responses=errors(401, "404-job", 503))
async def cancel_job(job_id: str, registry: JobsDep) -> JobView:
    """Cancel a job: its work stops (a finished job is left as it is)."""
    return await registry.cancel(job_id)
