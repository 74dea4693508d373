"""Pydantic models of the Surfplan HTTP contract (``shared/design/API.md``).

This package imports neither :mod:`planner` nor :mod:`service`.
"""

from schemas.common import ErrorBody, LineString, Method, Point, RobotProfile
from schemas.maps import Bounds, Heightmap, MapCreate, MapList, MapMeta, Obstacle, TriangleMesh
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from schemas.plan import (
    Leg,
    PlanRequest,
    PlanResponse,
    PlanSummary,
    RobotIn,
    RoutePlan,
    TargetIn,
    Timings,
    Unassigned,
)

__all__ = [
    "Bounds",
    "ErrorBody",
    "Heightmap",
    "Leg",
    "LineString",
    "MapCreate",
    "MapList",
    "MapMeta",
    "MatrixRequest",
    "MatrixResponse",
    "Method",
    "Obstacle",
    "PlanRequest",
    "PlanResponse",
    "PlanSummary",
    "Point",
    "RobotIn",
    "RobotProfile",
    "RoutePlan",
    "RouteRequest",
    "RouteResponse",
    "TargetIn",
    "Timings",
    "TriangleMesh",
    "Unassigned",
]
