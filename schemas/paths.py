"""Models of ``/v1/maps/{map_id}/route`` and ``/v1/maps/{map_id}/matrix``."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.common import (
    LineString,
    Method,
    Point,
    RequestCRS,
    RobotProfile,
    StrictModel,
    SurfacePoint,
)
from schemas.terrain import Climb, Descent, MaxSlope, SnapRadius

Effort = Literal["exact", "fast"]

__all__ = ["MatrixRequest", "MatrixResponse", "RouteRequest", "RouteResponse"]

_METHOD_DOC = (
    "`extended` (default): the surface-optimal path, exact geodesic on the mesh; "
    "`dijkstra`: the traditional baseline over mesh edges with 3-D edge lengths."
)
_PROFILE_DOC = (
    "Route for a robot type: only over faces no steeper than `max_slope_deg` and no "
    "nearer than `clearance` to an obstacle. A point passable for the map but not for "
    "the profile fails with `InObstacle`. Omitted: the map as stored."
)


class RouteRequest(StrictModel):
    """Two points to join by the shortest passable path on the surface."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"from": [0, 0], "to": [3, 3], "method": "extended"},
        {"from": [0, 0], "to": [3, 3], "profile": {"max_slope_deg": 50, "clearance": 0.3}},
    ]})

    from_: Point = Field(validation_alias="from", serialization_alias="from", examples=[[0.0, 0.0]])
    to: Point = Field(examples=[[3.0, 3.0]])
    method: Method = Field(default="extended", description=_METHOD_DOC)
    profile: RobotProfile | None = Field(default=None, description=_PROFILE_DOC)
    snap_radius: SnapRadius = 0.0
    crs: RequestCRS = None


class RouteResponse(BaseModel):
    """The shortest passable path between the two snapped points."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True)

    distance: float = Field(description="Surface length of `geometry`.", examples=[24.0897])
    method: Method
    from_: SurfacePoint = Field(
        validation_alias="from",
        serialization_alias="from",
        description="`from` snapped onto the surface.",
    )
    to: SurfacePoint = Field(description="`to` snapped onto the surface.")
    geometry: LineString
    climb: Climb = None
    descent: Descent = None
    max_slope_deg: MaxSlope = None


class MatrixRequest(StrictModel):
    """Sources and destinations of a distance matrix (at most the configured cell count)."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"sources": [[0, 0], [3, 0]], "destinations": [[0, 3], [3, 3]]},
    ]})

    sources: list[Point] = Field(min_length=1, examples=[[[0, 0], [3, 0]]])
    destinations: list[Point] | None = Field(
        default=None, min_length=1, description="Defaults to `sources`.", examples=[[[0, 3]]]
    )
    method: Method = Field(default="extended", description=_METHOD_DOC)
    effort: Effort = Field(
        default="exact",
        description="`exact` (default): the exact surface geodesic of every pair (a window "
        "search); `fast`: refines only the two Steiner-graph seed paths of each pair, true "
        "surface path lengths that are never shorter than the geodesic and usually equal to "
        "it (used by `/v1/plan` to rank targets; on the benchmark terrains it costs about as "
        "much as `exact`).",
    )
    profile: RobotProfile | None = Field(default=None, description=_PROFILE_DOC)
    snap_radius: SnapRadius = 0.0
    crs: RequestCRS = None


class MatrixResponse(BaseModel):
    """Surface distances, `null` where no passable path exists."""

    distances: list[list[float | None]] = Field(
        description="`distances[i][j]` from source i to destination j.",
        examples=[[[8.956], [4.398]]],
    )
    sources: list[SurfacePoint] = Field(description="Sources snapped onto the surface.")
    destinations: list[SurfacePoint] = Field(description="Destinations snapped onto the surface.")
    method: Method
