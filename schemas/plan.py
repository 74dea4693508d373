"""Models of ``/v1/plan``: allocate targets to robots and sequence them."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.common import (
    Count,
    FiniteFloat,
    Flag,
    Id,
    Integer,
    LineString,
    Method,
    Point,
    PositiveInt,
    RequestCRS,
    RobotProfile,
    StrictModel,
)
from schemas.maps import QUICK_START_MAP_ID
from schemas.terrain import Cause, Climb, Descent, MaxSlope, SnappedPoint, SnapRadius

__all__ = [
    "PLAN_EXAMPLE",
    "Leg",
    "PlanProfile",
    "PlanRequest",
    "PlanResponse",
    "PlanSummary",
    "RobotIn",
    "RoutePlan",
    "ShipmentIn",
    "ShipmentStop",
    "TargetIn",
    "Timings",
    "Unassigned",
    "UnassignedReason",
]

NonNegFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
# closing before opening and negative amounts are the planner's to refuse (InvalidInput)
Window = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
Amounts = list[FiniteFloat]
UnassignedReason = Literal[
    "unreachable",
    "outside_map",
    "in_obstacle",
    "skills",
    "max_targets",
    "capacity",
    "time_window",
    "shift",
    "max_distance",
    "time_limit",
]


PLAN_EXAMPLE: dict[str, Any] = {
    "map_id": QUICK_START_MAP_ID,
    "robots": [{"id": "r1", "start": [0, 0]}, {"id": "r2", "start": [3, 0],
                                                "return_to_start": True}],
    "targets": [{"id": "t1", "location": [0, 3]}, {"id": "t2", "location": [3, 3],
                                                    "priority": 2}],
    "objective": "makespan",
    "time_limit_ms": 2000,
}
"""A plan on the README's quick-start map (:data:`schemas.maps.QUICK_START_MAP`)."""


class RobotIn(StrictModel):
    """A robot: where it starts, where it must end, and what bounds its route."""

    id: Id
    start: Point
    end: Point | None = Field(default=None, description="Where the route must end (optional).")
    return_to_start: Flag = Field(default=False, description="End the route back at `start`.")
    max_targets: Count | None = Field(
        default=None, description="At most this many targets."
    )
    max_distance: NonNegFloat | None = Field(default=None, description="Route length bound.")
    speed: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)] = Field(
        default=1.0, description="Distance unit per second; duration = distance / speed + service."
    )
    skills: list[str] = Field(
        default_factory=list, examples=[["lift"]], description="Skills the robot has."
    )
    profile: Id | None = Field(
        default=None, description="Id of one of the request's `profiles`; null: the map as "
        "stored."
    )
    shift: Window | None = Field(
        default=None, description="`[earliest_start, latest_end]`, seconds from the plan's start."
    )
    capacity: Amounts = Field(
        default_factory=list, description="Capacity per dimension (missing dimensions are 0)."
    )
    fixed: list[str] = Field(
        default_factory=list, description="Target ids (or `<shipment>:pickup` / "
        "`<shipment>:delivery`) the robot is committed to, visited first and in this order."
    )

    @model_validator(mode="after")
    def _one_end(self) -> Self:
        if self.end is not None and self.return_to_start:
            raise ValueError("give either end or return_to_start, not both")
        return self


class TargetIn(StrictModel):
    """A place to visit."""

    id: Id = Field(examples=["t1"])
    location: Point = Field(examples=[[0, 3]])
    service_time: NonNegFloat = Field(default=0.0, description="Seconds spent at the target.")
    priority: Integer = Field(
        default=0, description="Higher priorities are dropped last when not everything fits."
    )
    skills: list[str] = Field(
        default_factory=list, description="Skills a robot needs to take this target."
    )
    time_windows: list[Window] = Field(
        default_factory=list, description="`[[open, close], ...]`: service starts inside one."
    )
    delivery: Amounts = Field(
        default_factory=list, description="Loaded at the start, dropped here (per dimension)."
    )
    pickup: Amounts = Field(default_factory=list, description="Loaded here (per dimension).")


class ShipmentStop(StrictModel):
    """Where a shipment is picked up or delivered."""

    location: Point
    service_time: NonNegFloat = 0.0
    time_windows: list[Window] = Field(default_factory=list)


class ShipmentIn(StrictModel):
    """A load one robot carries from its pickup to its delivery."""

    id: Id
    pickup: ShipmentStop
    delivery: ShipmentStop
    amount: Amounts = Field(default_factory=list, description="Amount per dimension.")
    priority: Integer = 0
    skills: list[str] = Field(default_factory=list)


class PlanProfile(RobotProfile):
    """A robot type of the plan: its passable surface (see `RobotProfile`), by id."""

    id: Id


class PlanRequest(StrictModel):
    """A fleet planning problem on one stored map."""

    model_config = ConfigDict(json_schema_extra={"examples": [PLAN_EXAMPLE]})

    map_id: str = Field(examples=[QUICK_START_MAP_ID])
    robots: list[RobotIn] = Field(min_length=1)
    targets: list[TargetIn] = Field(default_factory=list)
    objective: Literal["total_distance", "makespan"] = Field(
        default="total_distance",
        description="`total_distance`: sum of route lengths; `makespan`: longest duration.",
    )
    method: Method = "extended"
    time_limit_ms: PositiveInt = Field(
        default=2000,
        description="Bounds the request's solving time (distance matrix + solver); "
        "above the configured maximum the request is rejected with `TooBig`.",
    )
    geometry: Flag = Field(default=True, description="Include each leg's surface polyline.")
    profiles: list[PlanProfile] = Field(
        default_factory=list, description="Robot types, each a passable surface of the map."
    )
    shipments: list[ShipmentIn] = Field(default_factory=list)
    snap_radius: SnapRadius = 0.0
    crs: RequestCRS = None

    @model_validator(mode="after")
    def _unique_ids(self) -> Self:
        stops = [t.id for t in self.targets]
        stops += [f"{s.id}:{end}" for s in self.shipments for end in ("pickup", "delivery")]
        for kind, ids in (
            ("robot", [r.id for r in self.robots]),
            ("target", stops),
            # one namespace: a leg's ends name robots and targets alike
            ("robot, target or shipment", [r.id for r in self.robots]
             + [t.id for t in self.targets] + [s.id for s in self.shipments]),
            ("profile", [p.id for p in self.profiles]),
        ):
            seen: set[str] = set()
            for i in ids:
                if i in seen:
                    raise ValueError(f"duplicate {kind} id {i!r}")
                seen.add(i)
        known = {p.id for p in self.profiles}
        for r in self.robots:
            if r.profile is not None and r.profile not in known:
                raise ValueError(f"robot {r.id!r}: profile {r.profile!r} is not one of the "
                                 "request's profiles")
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
    arrival: float = Field(description="Service start at `to` (arrival at the end for the end "
                           "leg), seconds from the plan's start.")
    waiting: float = Field(description="Seconds waited at `to` before its service.")
    load: list[float] = Field(description="Load after the service at `to`, per dimension.")
    climb: Climb = None
    descent: Descent = None
    max_slope_deg: MaxSlope = None


class RoutePlan(BaseModel):
    """One robot's route (empty `targets` when idle)."""

    robot: str
    targets: list[str]
    distance: float
    duration: float = Field(description="`end_time - start_time`: distance / speed, service "
                            "and waiting.")
    legs: list[Leg]
    start_time: float = Field(description="Departure, seconds from the plan's start.")
    end_time: float = Field(description="Arrival at the end point, or the last service end.")
    profile: str | None = Field(description="The robot's profile id (null: the map as stored).")
    climb: Climb = None
    descent: Descent = None
    max_slope_deg: MaxSlope = None


class Unassigned(BaseModel):
    """A target no robot takes, and why."""

    target: str = Field(description="Target id, or shipment id.")
    reason: UnassignedReason
    cause: Cause | None = Field(default=None, exclude_if=lambda v: v is None,
                                description="With `in_obstacle`: why the ground is closed.")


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
    snapped: list[SnappedPoint] | None = Field(
        default=None, exclude_if=lambda v: v is None,
        description="Every point moved off closed ground (with `snap_radius` > 0).")


class PlanResponse(BaseModel):
    """Every robot's route and every target not taken."""

    map_id: str
    objective: Literal["total_distance", "makespan"]
    method: Method
    routes: list[RoutePlan]
    unassigned: list[Unassigned]
    summary: PlanSummary
