"""The ground under points and along routes: snapping, causes, climb and descent.

Shared by the route, matrix and plan models, and the model of
``GET /v1/maps/{map_id}/point``.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.common import SurfacePoint

__all__ = [
    "Cause",
    "Climb",
    "Descent",
    "MaxSlope",
    "PointInfo",
    "PointSnap",
    "SnapRadius",
    "SnappedPoint",
]

Cause = Literal["obstacle", "slope", "profile", "nodata"]
"""Why ground is closed: inside an obstacle polygon, steeper than the map's slope limit,
closed by the robot profile (its slope limit or clearance), or without data."""

SnapRadius = Annotated[
    float,
    Field(
        strict=True,
        ge=0,
        allow_inf_nan=False,
        description="Metres (xy) a point in an obstacle or impassable area may move to the "
        "nearest passable surface point; 0 (default) moves nothing. Beyond the radius the "
        "point fails as without it (`InObstacle`, or the `in_obstacle` reason).",
        examples=[0.0],
    ),
]
Climb = Annotated[
    float | None,
    Field(description="Metres climbed, summed along the exact path (with or without "
          "`geometry`).", examples=[12.5]),
]
Descent = Annotated[
    float | None,
    Field(description="Metres descended, summed along the exact path (with or without "
          "`geometry`).", examples=[8.0]),
]
MaxSlope = Annotated[
    float | None,
    Field(description="Steepest grade driven along the exact path, degrees from the "
          "horizontal, uphill or downhill (with or without `geometry`).", examples=[9.6]),
]


class SnappedPoint(BaseModel):
    """A point of a plan that lay in closed ground and was moved to passable ground."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True)

    id: str = Field(description="Robot id (its start), `<robot>:end`, target id, or "
                    "`<shipment>:pickup` / `<shipment>:delivery`.", examples=["r1"])
    from_: list[float] = Field(validation_alias="from", serialization_alias="from",
                               description="`[x, y]` as requested.", examples=[[8.4, 9.7]])
    to: SurfacePoint = Field(description="The nearest passable surface point used.")
    distance: float = Field(description="Metres moved, in xy.", examples=[0.4])


class PointSnap(BaseModel):
    """Where a point in closed ground moves with the asked `snap_radius`."""

    to: SurfacePoint
    distance: float = Field(description="Metres moved, in xy.")


class PointInfo(BaseModel):
    """The ground under one point of a map."""

    x: float
    y: float
    status: Literal["ok", "outside_map", "in_obstacle"]
    point: SurfacePoint | None = Field(description="The surface point under `(x, y)` "
                                       "(on closed ground too); null outside the map.")
    slope_deg: float | None = Field(description="Slope of the face under the point, degrees.")
    cause: Cause | None = Field(description="Why the ground is closed (null when passable).")
    snapped: PointSnap | None = Field(
        default=None, description="The nearest passable point within `snap_radius` "
        "(null when the point is passable, or none lies within it).")
    max_slope_deg: float | None = Field(
        default=None, description="The map's slope limit (null: none).")
    lonlat: list[float] | None = Field(
        default=None, description="`[lon, lat]` of the point on a geo-referenced map (null "
        "in a local frame).")
