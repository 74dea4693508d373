"""Operational endpoints: liveness, readiness, metrics (never behind the API key)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field

from schemas.common import ErrorBody
from service.api.deps import KernelsDep, MetricsDep, StoreDep
from service.api.errors import error_response

__all__ = ["Health", "Readiness", "router"]

router = APIRouter(tags=["operations"])


class Health(BaseModel):
    """Liveness answer."""

    status: Literal["ok"] = "ok"


class Readiness(BaseModel):
    """Readiness answer."""

    status: Literal["ready"] = "ready"
    maps: int = Field(description="Maps in the store.")


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """200 while the process lives."""
    return Health()


@router.get("/readyz", response_model=Readiness,
            responses={503: {"model": ErrorBody, "description": "`NotReady`: the path kernels "
                             "are still being prepared (compiled on the first start after an "
                             "install), or the map store is not usable."}})
async def readyz(store: StoreDep, kernels: KernelsDep) -> Readiness | Response:
    """200 only when the path kernels are ready and the map store can be read and written."""
    if not kernels.ready:
        return error_response("NotReady", kernels.status(), {"reason": "kernels"})
    problem = store.ready()
    if problem is not None:
        return error_response("NotReady", problem)
    return Readiness(maps=store.count())


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST: {}},
                             "description": "Prometheus text format."}})
async def metrics(m: MetricsDep) -> Response:
    """Prometheus metrics of this process."""
    return Response(m.render(), media_type=CONTENT_TYPE_LATEST)
