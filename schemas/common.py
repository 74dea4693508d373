"""Building blocks shared by every request and answer of the contract.

A point in a request is ``[x, y]`` or ``[x, y, z]`` (z is ignored: the point is
dropped vertically onto the surface); every point in an answer is ``[x, y, z]`` on
the surface.  Numbers are strict: finite JSON numbers only (no strings, booleans,
``NaN``, ``Infinity`` or literals such as ``1e999`` that overflow to infinity).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

__all__ = [
    "DATE_TIME",
    "Count",
    "ErrorBody",
    "ErrorCode",
    "FiniteFloat",
    "Flag",
    "Id",
    "Index",
    "Integer",
    "LineString",
    "Method",
    "NonNegInt",
    "Point",
    "Point2",
    "Point3",
    "PositiveInt",
    "RequestCRS",
    "RobotProfile",
    "StrictModel",
    "SurfacePoint",
]

FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite JSON number (integers are accepted and converted)."""


def _integral(value: object) -> object:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


# Integers stay within JSON's interoperable range (RFC 8259: +-2**53), so every one fits
# the arrays it becomes.  (Bounds go inside each alias: pydantic drops them from the JSON
# schema when they are added on top of a type with a validator.)
_SAFE = 2**53
Integer = Annotated[int, Field(strict=True, ge=-_SAFE, le=_SAFE), BeforeValidator(_integral)]
"""A JSON integer: as in JSON Schema, a number with no fraction (``3`` or ``3.0``) and no
string or boolean, within +-2**53."""
NonNegInt = Annotated[int, Field(strict=True, ge=0, le=_SAFE), BeforeValidator(_integral)]
"""An :data:`Integer` >= 0."""
PositiveInt = Annotated[int, Field(strict=True, gt=0, le=_SAFE), BeforeValidator(_integral)]
"""An :data:`Integer` > 0."""
Index = Annotated[int, Field(strict=True, ge=0, lt=2**31), BeforeValidator(_integral)]
"""A 0-based index into an array (below 2**31)."""
Count = Index
"""A count of things (below 2**31)."""
Flag = Annotated[bool, Field(strict=True)]
"""A JSON boolean (``true`` or ``false``; no ``0``, ``1`` or strings)."""

DATE_TIME: dict[str, Any] = {"format": "date-time"}
"""``json_schema_extra`` of a UTC time written as RFC 3339 (``2026-12-13T18:00:00Z``)."""

ErrorCode = Literal[
    "InvalidInput",
    "MapNotFound",
    "JobNotFound",
    "TooBig",
    "OutsideMap",
    "InObstacle",
    "Unreachable",
    "Timeout",
    "ClusterUnavailable",
    "Interrupted",
    "Unauthorized",
    "NotFound",
    "MethodNotAllowed",
    "NotReady",
    "StoreUnavailable",
    "InternalError",
]
"""Every error code of the contract (``shared/design/API.md``, "Errors")."""
RequestCRS = Annotated[
    str | None,
    Field(
        default=None,
        min_length=1,
        max_length=20_000,
        description="The CRS of every point in the request and the answer (e.g. `EPSG:4326`: "
        "`[lon, lat]` in, RFC 7946 `[lon, lat, z]` out); distances stay surface metres. "
        "Default: the map's frame. Only for a map with a CRS.",
        examples=["EPSG:4326"],
    ),
]
"""The optional ``crs`` of route, matrix and plan requests (v1.2)."""

Point = Annotated[
    list[FiniteFloat],
    Field(
        min_length=2,
        max_length=3,
        description="`[x, y]` or `[x, y, z]` in the map frame; z is ignored.",
        examples=[[0.0, 1.0]],
    ),
]
Point2 = Annotated[
    list[FiniteFloat],
    Field(
        min_length=2, max_length=2, description="`[x, y]` in the map frame.", examples=[[2.0, 3.0]]
    ),
]
Point3 = Annotated[
    list[FiniteFloat],
    Field(
        min_length=3,
        max_length=3,
        description="`[x, y, z]` in the map frame.",
        examples=[[0.0, 1.0, 0.12]],
    ),
]
SurfacePoint = Annotated[
    list[float],
    Field(
        min_length=3,
        max_length=3,
        description="`[x, y, z]` on the surface.",
        examples=[[0.0, 1.0, 0.12]],
    ),
]
Id = Annotated[
    str,
    Field(min_length=1, max_length=200, description="A client-chosen identifier.", examples=["r1"]),
]
Method = Literal["extended", "dijkstra"]
"""``extended``: surface-optimal geodesic; ``dijkstra``: mesh-edge baseline."""


class StrictModel(BaseModel):
    """Base of request models: unknown fields are rejected (typos do not pass silently)."""

    model_config = ConfigDict(extra="forbid", validate_by_name=True, validate_by_alias=True)


class RobotProfile(StrictModel):
    """What one robot type may drive over: the map's passable surface, minus the faces
    steeper than `max_slope_deg`, minus the obstacles grown by `clearance`."""

    max_slope_deg: FiniteFloat | None = Field(
        default=None,
        gt=0.0,
        le=90.0,
        description="Faces steeper than this (degrees from the horizontal) are impassable "
        "for the robot; null adds no limit to the map's own.",
        examples=[12.0],
    )
    clearance: FiniteFloat = Field(
        default=0.0,
        ge=0.0,
        description="Distance (map units) the robot keeps from every obstacle polygon; the "
        "map's rim and its other impassable faces are not grown.",
        examples=[1.5],
    )


class LineString(BaseModel):
    """A GeoJSON-style polyline on the surface, in the map's local metric frame."""

    type: Literal["LineString"] = Field(default="LineString", description="Always `LineString`.")
    coordinates: list[SurfacePoint] = Field(
        description="Surface points; consecutive points share a face and the polyline's "
        "length equals the answer's `distance`.",
        examples=[[[0, 1, 0.12], [0.4, 1.3, 0.2], [16, 17, 0.89]]],
    )


class ErrorBody(BaseModel):
    """The body of every error answer."""

    code: ErrorCode = Field(
        description="Machine-readable error code: `InvalidInput` (422), `OutsideMap`, "
        "`InObstacle`, `Unreachable` (422), `MapNotFound`, `JobNotFound`, `NotFound` (404), "
        "`Unauthorized` (401), `MethodNotAllowed` (405), `TooBig` (413), `Timeout`, "
        "`ClusterUnavailable`, `NotReady`, `StoreUnavailable` (503), `InternalError` (500); "
        "`Interrupted` only in a failed job's `error`.",
        examples=["OutsideMap"],
    )
    message: str = Field(
        description="A sentence for humans.", examples=["point 0 lies outside the map"]
    )
    detail: Any = Field(
        default=None,
        description="Machine-readable context (which point, which robot, which limit), or null.",
        examples=[{"index": 0}],
    )
