"""Models of ``/v1/jobs``: long work submitted, followed and cancelled."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from schemas.common import ErrorBody, StrictModel

__all__ = ["JobCreate", "JobKind", "JobPhase", "JobStatus", "JobView"]

JobKind = Literal["plan", "matrix", "map"]
JobStatus = Literal["queued", "running", "done", "failed", "cancelled"]
JobPhase = Literal["meshing", "preparing", "matrix", "solving", "geometry"]


class JobCreate(StrictModel):
    """A computation to run in the background: the body its synchronous endpoint takes."""

    kind: JobKind = Field(
        description="`plan`: the body of `POST /v1/plan`; `matrix`: the body of "
        "`POST /v1/maps/{map_id}/matrix` (plus `map_id`); `map`: the body of `POST /v1/maps`.",
        examples=["plan"],
    )
    request: dict[str, Any] = Field(
        description="The body the synchronous endpoint takes, validated the same way.",
        examples=[{"map_id": "m_1f3a9c0d2b4e", "robots": [{"id": "r1", "start": [0, 1]}],
                   "targets": [{"id": "t1", "location": [6, 7]}]}],
    )
    map_id: str | None = Field(
        default=None,
        description="The map of a `matrix` job (may instead be given inside `request`).",
        examples=["m_1f3a9c0d2b4e"],
    )


class JobView(BaseModel):
    """Where a job stands; `result` or `error` once it has finished."""

    job_id: str = Field(description="`j_` + 16 hex digits.", examples=["j_3f9a0c1d2b4e5f60"])
    kind: JobKind
    status: JobStatus = Field(
        description="`queued` (waiting for a worker), `running`, `done`, `failed` or "
        "`cancelled`.", examples=["running"],
    )
    progress: float = Field(
        ge=0.0, le=1.0, description="Share of the work done, in [0, 1]; it never decreases.",
        examples=[0.42],
    )
    phase: JobPhase | None = Field(
        default=None,
        description="What the job is doing (null before it starts): `meshing` (a map), "
        "`preparing` (the map's solver), `matrix`, `solving` (the fleet solver), "
        "`geometry` (the legs' surface paths).", examples=["matrix"],
    )
    created_at: str = Field(description="UTC time of submission (ISO 8601).")
    finished_at: str | None = Field(default=None, description="UTC time it finished.")
    result: dict[str, Any] | None = Field(
        default=None,
        description="When `done`: exactly what the synchronous endpoint answers for the same "
        "body (`PlanResponse`, `MatrixResponse` or `MapMeta`).",
    )
    error: ErrorBody | None = Field(
        default=None, description="When `failed`: the error envelope the synchronous endpoint "
        "would answer (its HTTP status in `error_status`).",
    )
    error_status: int | None = Field(
        default=None, description="When `failed`: the HTTP status of `error`.", examples=[422],
    )
