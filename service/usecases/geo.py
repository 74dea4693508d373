"""Where maps lie on Earth: coordinate reference systems with pyproj.

A geo-referenced map has a *source* CRS (the one its file or upload was given in) and
a *frame*: the metric CRS its stored coordinates are in.  A projected CRS in metres
whose scale at the map's centre is within :data:`MAX_SCALE_ERROR` of 1 (UTM, a
national grid on its own ground) is kept as the frame; anything else that pyproj can
convert (a geographic CRS such as EPSG:4326, a projected CRS in feet, Web Mercator) is
reprojected to the UTM zone of the map's centre, or to the frame the upload names, so
distances are ground metres.

Requests name a ``crs`` for their points; :class:`PointCRS` carries points into the
frame and answers back out of it.  Every transform is pyproj's with ``always_xy``:
EPSG:4326 is ``[lon, lat]`` as in GeoJSON (RFC 7946).  Heights are never transformed
(z stays metres on the surface).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS, Proj, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.database import get_units_map, query_utm_crs_info
from pyproj.exceptions import CRSError, ProjError

from planner.errors import InvalidInput
from schemas.maps import MapMeta
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from schemas.plan import PlanRequest, PlanResponse

__all__ = [
    "MAX_SCALE_ERROR",
    "GeoFrame",
    "PointCRS",
    "choose_frame",
    "crs_name",
    "grid_node_xy",
    "height_factor",
    "matrix_answer",
    "matrix_in_frame",
    "parse_crs",
    "plan_answer",
    "plan_in_frame",
    "reprojection",
    "request_view",
    "route_answer",
    "route_in_frame",
    "same_crs",
]

MAX_SCALE_ERROR = 0.01  # a projected frame kept as is may distort lengths by at most 1 %
_CHUNK = 1 << 20  # points transformed at once (bounds the temporaries)


@dataclass(frozen=True)
class GeoFrame:
    """A map's geo-reference: ``source`` (the CRS it came in) and ``frame`` (the metric
    CRS of its stored coordinates), each an ``AUTHORITY:CODE`` name or WKT."""

    source: str
    frame: str


def parse_crs(text: str, field: str = "crs") -> CRS:
    """The CRS named by ``text`` (``EPSG:4326``, a WKT, a PROJ string); 422 naming it."""
    try:
        return CRS.from_user_input(text)
    except (CRSError, TypeError, ValueError):
        raise InvalidInput(f"unknown CRS {text!r} in {field}",
                           {"field": field, "crs": text}) from None


def crs_name(crs: CRS) -> str:
    """``AUTHORITY:CODE`` of ``crs`` when it has one, else its WKT."""
    authority = crs.to_authority(min_confidence=90)
    return f"{authority[0]}:{authority[1]}" if authority else crs.to_wkt()


def same_crs(a: CRS, b: CRS) -> bool:
    """Whether two CRSs are the same, ignoring the axis order (pyproj's ``equals``)."""
    return bool(a.equals(b, ignore_axis_order=True))


def _horizontal(crs: CRS) -> CRS:
    """The horizontal part of a compound CRS (the CRS itself otherwise)."""
    if crs.is_compound:
        for sub in crs.sub_crs_list:
            if sub.is_projected or sub.is_geographic:
                return sub
    return crs


def _metric(crs: CRS) -> bool:
    axes = [a for a in crs.axis_info if a.direction.lower() in ("east", "north")]
    return crs.is_projected and len(axes) == 2 and \
        all(a.unit_name in ("metre", "meter") for a in axes)


def height_factor(crs: CRS | None, band_unit: str | None = None) -> float:
    """Metres per height unit: the vertical axis of a compound CRS, else the raster band's
    unit name (``"ft"``, ``"US survey foot"``, ...), else 1.

    Raises InvalidInput for a unit that is not a length.
    """
    if crs is not None and crs.is_compound:
        for sub in crs.sub_crs_list:
            if sub.is_vertical and sub.axis_info:
                return float(sub.axis_info[0].unit_conversion_factor)
    if not band_unit or not band_unit.strip():
        return 1.0
    units = _length_units()
    key = band_unit.strip().lower()
    if key in units:
        return units[key]
    raise InvalidInput(f"the height unit {band_unit!r} is not a length unit pyproj knows",
                       {"field": "file", "unit": band_unit})


@lru_cache(maxsize=1)
def _length_units() -> dict[str, float]:
    """Length unit names (and their usual abbreviations) to metres, from PROJ's database."""
    units = {name.lower(): float(unit.conv_factor)
             for name, unit in get_units_map(category="linear").items()}
    by_name = {**units}
    for short, name in (("m", "metre"), ("meter", "metre"), ("meters", "metre"),
                        ("metres", "metre"), ("ft", "foot"), ("feet", "foot"),
                        ("us-ft", "us survey foot"), ("ftus", "us survey foot"),
                        ("us_survey_foot", "us survey foot")):
        if name in units:
            by_name[short] = units[name]
    return by_name


def choose_frame(source: CRS, centre: tuple[float, float], frame: str | None = None, *,
                 field: str = "crs") -> CRS:
    """The metric frame of a map given in ``source`` with ``centre`` (in ``source``).

    ``frame`` (a CRS name) overrides the choice; it must be a projected CRS in metres.
    Raises InvalidInput when ``source`` cannot be converted to ground metres.
    """
    horizontal = _horizontal(source)
    if not (horizontal.is_projected or horizontal.is_geographic):
        kind = "geocentric" if horizontal.is_geocentric else (
            "vertical" if horizontal.is_vertical else "engineering or unknown")
        raise InvalidInput(f"the CRS {crs_name(source)!r} ({kind}) cannot be converted to a "
                           "metric map frame", {"field": field, "crs": crs_name(source)})
    lonlat = _to_lonlat(horizontal, centre, field)
    if frame is not None:
        chosen = parse_crs(frame, "frame")
        if not _metric(_horizontal(chosen)):
            raise InvalidInput(f"the frame {frame!r} must be a projected CRS in metres",
                               {"field": "frame", "crs": frame})
        chosen = _horizontal(chosen)
    elif _metric(horizontal) and _scale_error(horizontal, lonlat) <= MAX_SCALE_ERROR:
        chosen = horizontal
    else:
        chosen = _utm_of(lonlat, field)
    # the whole way must be convertible, not only the names
    xy = reprojection(crs_name(horizontal), crs_name(chosen)).forward(
        np.array([centre], dtype=np.float64))
    if not np.isfinite(xy).all():
        raise InvalidInput(f"the map's centre {list(centre)} cannot be converted from "
                           f"{crs_name(source)!r} to {crs_name(chosen)!r}",
                           {"field": field, "crs": crs_name(source)})
    return chosen


def _to_lonlat(crs: CRS, xy: tuple[float, float], field: str) -> tuple[float, float]:
    try:
        to_geo = Transformer.from_crs(crs, crs.geodetic_crs or "EPSG:4326", always_xy=True)
        lon, lat = to_geo.transform(float(xy[0]), float(xy[1]), errcheck=True)
    except (CRSError, ProjError) as exc:
        raise InvalidInput(f"the CRS {crs_name(crs)!r} cannot be converted to longitude and "
                           f"latitude at {list(xy)}: {exc}",
                           {"field": field, "crs": crs_name(crs)}) from None
    if not (math.isfinite(lon) and math.isfinite(lat) and -90 <= lat <= 90):
        raise InvalidInput(f"the point {list(xy)} has no longitude and latitude in "
                           f"{crs_name(crs)!r}", {"field": field, "crs": crs_name(crs)})
    return float(lon), float(lat)


def _scale_error(crs: CRS, lonlat: tuple[float, float]) -> float:
    """How far the projection's point scale at ``lonlat`` is from 1."""
    try:
        factors = Proj(crs).get_factors(lonlat[0], lonlat[1])
    except (CRSError, ProjError, RuntimeError):
        return math.inf
    scales = (factors.meridional_scale, factors.parallel_scale)
    if not all(math.isfinite(s) for s in scales):
        return math.inf
    return max(abs(s - 1.0) for s in scales)


def _utm_of(lonlat: tuple[float, float], field: str) -> CRS:
    lon, lat = lonlat
    found = query_utm_crs_info(datum_name="WGS 84",
                               area_of_interest=AreaOfInterest(lon, lat, lon, lat))
    if not found:
        raise InvalidInput(f"no UTM zone covers longitude {lon:.6f}, latitude {lat:.6f} "
                           "(name a frame)", {"field": field})
    return CRS.from_authority(found[0].auth_name, found[0].code)


@dataclass(frozen=True)
class Reprojection:
    """``always_xy`` transforms between two CRSs, vectorised, in chunks."""

    there: Transformer  # a -> b
    back: Transformer  # b -> a

    def forward(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(K, 2)`` of ``(K, >=2)`` points in ``a``, in ``b`` (inf where impossible)."""
        return _apply(self.there, xy)

    def backward(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(K, 2)`` of ``(K, >=2)`` points in ``b``, in ``a``."""
        return _apply(self.back, xy)


def _apply(transformer: Transformer, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    pts = np.asarray(xy, dtype=np.float64).reshape(len(xy), -1)
    out = np.empty((len(pts), 2), dtype=np.float64)
    for lo in range(0, len(pts), _CHUNK):
        x, y = transformer.transform(pts[lo:lo + _CHUNK, 0], pts[lo:lo + _CHUNK, 1])
        out[lo:lo + _CHUNK, 0] = x
        out[lo:lo + _CHUNK, 1] = y
    out[~np.isfinite(out).all(axis=1)] = np.inf
    return out


@lru_cache(maxsize=64)
def reprojection(a: str, b: str) -> Reprojection:
    """The (cached, thread-safe) transforms between CRS names ``a`` and ``b``."""
    ca, cb = CRS.from_user_input(a), CRS.from_user_input(b)
    return Reprojection(Transformer.from_crs(ca, cb, always_xy=True),
                        Transformer.from_crs(cb, ca, always_xy=True))


def grid_node_xy(nodes: NDArray[np.int64], cols: int, origin: tuple[float, float],
                 spacing: tuple[float, float], source: str, frame: str
                 ) -> NDArray[np.float64]:
    """Frame coordinates of grid nodes ``row * cols + col`` at
    ``origin + (col*dx, row*dy)`` in ``source``.

    Returns
    -------
    xy : (K, 2) float64
    """
    out = np.empty((len(nodes), 2), dtype=np.float64)
    project = reprojection(source, frame)
    for lo in range(0, len(nodes), _CHUNK):
        part = nodes[lo:lo + _CHUNK]
        src = np.column_stack([origin[0] + (part % cols) * spacing[0],
                               origin[1] + (part // cols) * spacing[1]])
        out[lo:lo + _CHUNK] = project.forward(src)
    if not np.isfinite(out).all():
        raise InvalidInput(f"part of the grid cannot be converted from {source!r} to "
                           f"{frame!r}", {"field": "crs", "crs": source})
    return out


@dataclass(frozen=True)
class PointCRS:
    """Request points in a CRS into a map's frame, and answer points back.

    ``outside`` is a frame point off the map: a point the CRS cannot convert (a
    latitude beyond 90) goes there, so it is answered as any point outside the map.
    """

    crs: str
    frame: str
    outside: tuple[float, float]

    @classmethod
    def of(cls, geo: GeoFrame | None, crs: str | None, bounds_min: list[float],
           bounds_max: list[float], field: str = "crs") -> PointCRS | None:
        """The transform a request asks for (None: its points are in the frame)."""
        if crs is None:
            return None
        wanted = parse_crs(crs, field)
        if geo is None:
            raise InvalidInput(f"the map has no CRS, so {field} {crs!r} cannot be used: give "
                               "its points in the map's own coordinates",
                               {"field": field, "crs": crs})
        frame = parse_crs(geo.frame, "frame")
        if same_crs(wanted, frame):
            return None
        horizontal = _horizontal(wanted)
        if not (horizontal.is_projected or horizontal.is_geographic):
            raise InvalidInput(f"the CRS {crs!r} cannot hold map points",
                               {"field": field, "crs": crs})
        span = max(bounds_max[0] - bounds_min[0], bounds_max[1] - bounds_min[1], 1.0)
        outside = (bounds_min[0] - 10.0 * span - 1.0, bounds_min[1] - 10.0 * span - 1.0)
        return cls(crs_name(horizontal), geo.frame, outside)

    def to_frame(self, points: list[Any]) -> list[list[float]]:
        """``[x, y]`` in the frame of each request point (z dropped: it is ignored)."""
        if not points:
            return []
        xy = reprojection(self.crs, self.frame).forward(
            np.array([p[:2] for p in points], dtype=np.float64).reshape(-1, 2))
        xy[~np.isfinite(xy).all(axis=1)] = self.outside
        rows: list[list[float]] = xy.tolist()
        return rows

    def from_frame(self, points: list[Any]) -> list[list[float]]:
        """``[x, y, z]`` in the request's CRS of each frame point ``[x, y, z]``."""
        if not points:
            return []
        xyz = np.array(points, dtype=np.float64).reshape(-1, 3)
        xyz[:, :2] = reprojection(self.crs, self.frame).backward(xyz[:, :2])
        rows: list[list[float]] = xyz.tolist()
        return rows


# -- requests and answers in a request's CRS -------------------------------------------

def request_view(meta: MapMeta, crs: str | None) -> PointCRS | None:
    """The transform of a request's ``crs`` on the map ``meta`` describes (None: none)."""
    geo = None if meta.crs is None else GeoFrame(meta.crs.source, meta.crs.frame)
    return PointCRS.of(geo, crs, meta.bounds.min, meta.bounds.max)


def route_in_frame(request: RouteRequest, view: PointCRS | None) -> RouteRequest:
    """``request`` with ``from`` and ``to`` in the map's frame."""
    if view is None:
        return request
    a, b = view.to_frame([request.from_, request.to])
    return request.model_copy(update={"from_": a, "to": b})


def route_answer(answer: RouteResponse, view: PointCRS | None) -> RouteResponse:
    """``answer`` with its points and geometry in the request's CRS."""
    if view is None:
        return answer
    ends = view.from_frame([answer.from_, answer.to])
    line = answer.geometry.model_copy(
        update={"coordinates": view.from_frame(answer.geometry.coordinates)})
    return answer.model_copy(update={"from_": ends[0], "to": ends[1], "geometry": line})


def matrix_in_frame(request: MatrixRequest, view: PointCRS | None) -> MatrixRequest:
    """``request`` with its sources and destinations in the map's frame."""
    if view is None:
        return request
    n = len(request.sources)
    points = view.to_frame([*request.sources, *(request.destinations or [])])
    return request.model_copy(update={
        "sources": points[:n],
        "destinations": None if request.destinations is None else points[n:]})


def matrix_answer(answer: MatrixResponse, view: PointCRS | None) -> MatrixResponse:
    """``answer`` with its snapped points in the request's CRS."""
    if view is None:
        return answer
    n = len(answer.sources)
    points = view.from_frame([*answer.sources, *answer.destinations])
    return answer.model_copy(update={"sources": points[:n], "destinations": points[n:]})


def plan_in_frame(request: PlanRequest, view: PointCRS | None) -> PlanRequest:
    """``request`` with every robot's start and end, target location and shipment stop in
    the map's frame."""
    if view is None:
        return request
    robots = [r.model_copy(update={
        "start": view.to_frame([r.start])[0],
        "end": None if r.end is None else view.to_frame([r.end])[0]}) for r in request.robots]
    locations = view.to_frame([t.location for t in request.targets])
    targets = [t.model_copy(update={"location": p})
               for t, p in zip(request.targets, locations, strict=True)]
    shipments = []
    for s in request.shipments:
        pickup, delivery = view.to_frame([s.pickup.location, s.delivery.location])
        shipments.append(s.model_copy(update={
            "pickup": s.pickup.model_copy(update={"location": pickup}),
            "delivery": s.delivery.model_copy(update={"location": delivery})}))
    return request.model_copy(update={"robots": robots, "targets": targets,
                                      "shipments": shipments})


def plan_answer(answer: PlanResponse, view: PointCRS | None) -> PlanResponse:
    """``answer`` with every leg's geometry (and every snapped point) in the request's
    CRS."""
    if view is None:
        return answer
    routes = []
    for r in answer.routes:
        legs = [leg if leg.geometry is None else leg.model_copy(update={
            "geometry": leg.geometry.model_copy(
                update={"coordinates": view.from_frame(leg.geometry.coordinates)})})
            for leg in r.legs]
        routes.append(r.model_copy(update={"legs": legs}))
    summary = answer.summary
    snapped = getattr(summary, "snapped", None)
    if snapped:
        moved = []
        for s in snapped:
            to = view.from_frame([s.to])[0]
            start = view.from_frame([[*s.from_[:2], 0.0]])[0][:2]
            moved.append(s.model_copy(update={"from_": start, "to": to}))
        summary = summary.model_copy(update={"snapped": moved})
    return answer.model_copy(update={"routes": routes, "summary": summary})
