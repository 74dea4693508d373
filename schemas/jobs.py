"""Models of ``/v1/jobs``: long work submitted, followed and cancelled."""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.common import DATE_TIME, ErrorBody, StrictModel
from schemas.maps import QUICK_START_MAP, QUICK_START_MAP_ID, MapCreate, MapMeta
from schemas.paths import MatrixRequest, MatrixResponse
from schemas.plan import PLAN_EXAMPLE, PlanRequest, PlanResponse

__all__ = [
    "JobCreate",
    "JobKind",
    "JobPhase",
    "JobStatus",
    "JobView",
    "MapJobCreate",
    "MatrixJobCreate",
    "MatrixJobRequest",
    "PlanJobCreate",
]

JobKind = Literal["plan", "matrix", "map"]
JobStatus = Literal["queued", "running", "done", "failed", "cancelled"]
JobPhase = Literal["meshing", "preparing", "matrix", "solving", "geometry"]


class PlanJobCreate(StrictModel):
    """A fleet plan as a job: `request` is the body of `POST /v1/plan`."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "plan", "request": PLAN_EXAMPLE}]})

    kind: Literal["plan"] = Field(description="A fleet plan.")
    request: PlanRequest


class MatrixJobRequest(MatrixRequest):
    """The body of `POST /v1/maps/{map_id}/matrix`, plus the map's id."""

    map_id: str | None = Field(
        default=None, description="The map (or give `map_id` beside `request`).",
        examples=[QUICK_START_MAP_ID],
    )


class MatrixJobCreate(StrictModel):
    """A distance matrix as a job: `request` is the body of `POST /v1/maps/{map_id}/matrix`;
    the map's id goes beside it or inside it (once, or twice the same)."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "matrix", "map_id": QUICK_START_MAP_ID,
         "request": {"sources": [[0, 0], [3, 0]], "destinations": [[0, 3], [3, 3]]}}]})

    kind: Literal["matrix"] = Field(description="A distance matrix.")
    request: MatrixJobRequest
    map_id: str | None = Field(
        default=None, description="The map (or give `map_id` inside `request`).",
        examples=[QUICK_START_MAP_ID],
    )

    @model_validator(mode="after")
    def _one_map(self) -> Self:
        inner = self.request.map_id
        if inner is not None and self.map_id is not None and inner != self.map_id:
            raise ValueError(f"map_id is given twice with different values: {self.map_id!r} "
                             f"beside the request, {inner!r} inside it")
        if inner is None and self.map_id is None:
            raise ValueError("a matrix job needs map_id, beside the request or inside it")
        return self

    @property
    def target_map(self) -> str:
        """The map the matrix is computed on."""
        map_id = self.map_id if self.map_id is not None else self.request.map_id
        assert map_id is not None  # checked by the validator
        return map_id


class MapJobCreate(StrictModel):
    """A map upload as a job: `request` is the body of `POST /v1/maps`."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "map", "request": QUICK_START_MAP}]})

    kind: Literal["map"] = Field(description="A map upload (meshing a terrain).")
    request: MapCreate


JobCreate = Annotated[PlanJobCreate | MatrixJobCreate | MapJobCreate, Field(discriminator="kind")]
"""The body of `POST /v1/jobs`: a computation to run in the background, told apart by
`kind`, with the body its synchronous endpoint takes."""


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
    created_at: str = Field(description="UTC time of submission (RFC 3339).",
                            json_schema_extra=DATE_TIME)
    finished_at: str | None = Field(default=None, description="UTC time it finished.",
                                    json_schema_extra=DATE_TIME)
    result: PlanResponse | MatrixResponse | MapMeta | None = Field(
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
