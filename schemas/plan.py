"""Models of ``/v1/plan``: allocate targets to robots and sequence them."""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.common import Id, LineString, Method, Point, StrictModel

__all__ = [
    "Leg",
    "PlanRequest",
    "PlanResponse",
    "PlanSummary",
    "RobotIn",
    "RoutePlan",
    "TargetIn",
    "Timings",
    "Unassigned",
    "UnassignedReason",
]

NonNegFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
UnassignedReason = Literal[
    "unreachable",
    "outside_map",
    "in_obstacle",
    "skills",
    "max_targets",
    "max_distance",
    "time_limit",
]


class RobotIn(StrictModel):
    """A robot: where it starts, where it must end, and what bounds its route."""

    id: Id
    start: Point
    end: Point | None = Field(default=None, description="Where the route must end (optional).")
    return_to_start: bool = Field(default=False, description="End the route back at `start`.")
    max_targets: Annotated[int, Field(strict=True, ge=0)] | None = Field(
        default=None, description="At most this many targets."
    )
    max_distance: NonNegFloat | None = Field(default=None, description="Route length bound.")
    speed: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)] = Field(
        default=1.0, description="Distance unit per second; duration = distance / speed + service."
    )
    skills: list[str] = Field(
        default_factory=list, examples=[["lift"]], description="Skills the robot has."
    )

    @model_validator(mode="after")
    def _one_end(self) -> Self:
        if self.end is not None and self.return_to_start:
            raise ValueError("give either end or return_to_start, not both")
        return self


class TargetIn(StrictModel):
    """A place to visit."""

    id: Id = Field(examples=["t1"])
    location: Point = Field(examples=[[6, 7]])
    service_time: NonNegFloat = Field(default=0.0, description="Seconds spent at the target.")
    priority: Annotated[int, Field(strict=True)] = Field(
        default=0, description="Higher priorities are dropped last when not everything fits."
    )
    skills: list[str] = Field(
        default_factory=list, description="Skills a robot needs to take this target."
    )


class PlanRequest(StrictModel):
    """A fleet planning problem on one stored map."""

    map_id: str = Field(examples=["m_1f3a9c0d2b4e"])
    robots: list[RobotIn] = Field(min_length=1)
    targets: list[TargetIn] = Field(default_factory=list)
    objective: Literal["total_distance", "makespan"] = Field(
        default="total_distance",
        description="`total_distance`: sum of route lengths; `makespan`: longest duration.",
    )
    method: Method = "extended"
    time_limit_ms: Annotated[int, Field(strict=True, gt=0)] = Field(
        default=2000,
        description="Bounds the request's solving time (distance matrix + solver); "
        "above the configured maximum the request is rejected with `TooBig`.",
    )
    geometry: bool = Field(default=True, description="Include each leg's surface polyline.")

    @model_validator(mode="after")
    def _unique_ids(self) -> Self:
        for kind, ids in (
            ("robot", [r.id for r in self.robots]),
            ("target", [t.id for t in self.targets]),
        ):
            seen: set[str] = set()
            for i in ids:
                if i in seen:
                    raise ValueError(f"duplicate {kind} id {i!r}")
                seen.add(i)
        return self


class Leg(BaseModel):
    """One hop of a route: robot start → target → … → end."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True)

    from_: str = Field(
        validation_alias="from",
        serialization_alias="from",
        description="Robot id (start), target id.",
        examples=["r1"],
    )
    to: str = Field(
        description="Target id, or `<robot>:end` for the final leg to the end.", examples=["t1"]
    )
    distance: float = Field(examples=[8.952])
    geometry: LineString | None = Field(default=None, description="Null when `geometry` is false.")


class RoutePlan(BaseModel):
    """One robot's route (empty `targets` when idle)."""

    robot: str
    targets: list[str]
    distance: float
    duration: float
    legs: list[Leg]


class Unassigned(BaseModel):
    """A target no robot takes, and why."""

    target: str
    reason: UnassignedReason


class Timings(BaseModel):
    """Wall time of each phase, in milliseconds."""

    matrix: float
    solve: float
    geometry: float


class PlanSummary(BaseModel):
    """Totals of the plan."""

    total_distance: float
    makespan: float
    assigned: int
    unassigned: int
    timings_ms: Timings


class PlanResponse(BaseModel):
    """Every robot's route and every target not taken."""

    map_id: str
    objective: Literal["total_distance", "makespan"]
    method: Method
    routes: list[RoutePlan]
    unassigned: list[Unassigned]
    summary: PlanSummary
