"""Robot profiles: the part of a map's passable surface one robot type may use.

A :class:`Profile` restricts a map for a robot type: faces steeper than its
``max_slope_deg`` and the ground within ``clearance`` of an obstacle are closed to
it.  :func:`profile_surface` turns a map's :class:`~planner.terrain.TerrainMesh`
into the mesh of that profile, so every solver of :mod:`planner.geodesic` works on
it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from planner.errors import InvalidInput
from planner.terrain.mesh import TerrainMesh, cut_obstacles, face_slopes_deg

__all__ = ["Profile", "profile_surface"]

# Arcs of the grown obstacles: segments per quarter circle.
_QUAD_SEGS = 16
# Slope comparisons allow this much (degrees), as the map's own slope limit does.
_SLOPE_TOL = 1e-9


@dataclass(frozen=True)
class Profile:
    """What one robot type may drive over.

    Hashable, so it keys caches of prepared surfaces; the constructor is the
    validation gate of profile values.

    Parameters
    ----------
    max_slope_deg : float or None
        Faces steeper than this (degrees from the horizontal, in ``(0, 90]``) are
        impassable; ``None`` adds no slope limit.
    clearance : float
        Distance (map units, ``>= 0``) the robot keeps from every obstacle.

    Raises
    ------
    InvalidInput
        For a NaN, infinite or out-of-range value, naming the field.

    Examples
    --------
    >>> Profile(max_slope_deg=12, clearance=1.5)
    Profile(max_slope_deg=12.0, clearance=1.5)
    >>> Profile().unrestricted, Profile(max_slope_deg=90).unrestricted
    (True, True)
    """

    max_slope_deg: float | None = None
    clearance: float = 0.0

    def __post_init__(self) -> None:
        slope = self.max_slope_deg
        if slope is not None:
            slope = _number(slope, "max_slope_deg")
            if not 0.0 < slope <= 90.0:
                raise InvalidInput(f"max_slope_deg must be in (0, 90], got {slope}",
                                   {"field": "max_slope_deg"})
        clearance = _number(self.clearance, "clearance")
        if clearance < 0.0:
            raise InvalidInput(f"clearance must be >= 0, got {clearance}",
                               {"field": "clearance"})
        object.__setattr__(self, "max_slope_deg", slope)
        object.__setattr__(self, "clearance", clearance)

    @property
    def unrestricted(self) -> bool:
        """True when the profile closes nothing on any map (its surface is the map's)."""
        return (self.max_slope_deg is None or self.max_slope_deg >= 90.0) and \
            self.clearance == 0.0


def profile_surface(terrain: TerrainMesh, *, max_slope_deg: float | None = None,
                    clearance: float = 0.0) -> TerrainMesh:
    """The terrain as one robot profile sees it.

    The profile's passable surface is the map's own passable surface, minus the
    faces steeper than ``max_slope_deg``, minus the obstacles grown by
    ``clearance``.  The grown obstacles are cut into the mesh like the map's own
    (faces their rim crosses are split along it, the pieces keep their face's
    plane), so paths may run along the grown rim; nothing else of the mesh moves.

    Parameters
    ----------
    terrain : TerrainMesh
        The map, as built by ``terrain_from_*``.
    max_slope_deg : float or None
        Slope limit in degrees, ``(0, 90]``; ``None`` keeps the map's own.
    clearance : float
        Distance to keep from every obstacle, ``>= 0``, in map units.

    Returns
    -------
    TerrainMesh
        ``terrain`` itself when the profile changes nothing (splits no face and
        closes none); otherwise a
        new mesh whose ``passable`` is a subset of the map's (pieces of a split
        face inherit its passability), whose ``obstacles`` are the map's own rings
        (so a point of the grown band is reported as in an obstacle because its
        face is impassable), and whose ``max_slope_deg`` is the lower of the two
        limits.

    Raises
    ------
    InvalidInput
        For a bad ``max_slope_deg`` or ``clearance`` (see :class:`Profile`).

    Notes
    -----
    Clearance is kept from the obstacle polygons only.  The map's rim is not an
    obstacle: a robot may drive up to it as it may on the map itself (what lies
    beyond the map is unknown, not blocked).  Faces the map closes for other
    reasons (its own slope limit, missing data) and the faces this profile finds
    too steep are not grown either: the slope limit already says how close to a
    steep face the robot may go.

    The grown polygon is shapely's round buffer, whose arcs are chords of a
    circle.  Chords cut inside the true offset curve, so the buffer distance is
    raised until the grown rim is nowhere closer than ``clearance`` to an
    obstacle (measured exactly, polygon to polygon): every point the robot may
    reach keeps at least ``clearance`` from every obstacle, and gives away at
    most about 0.3 % of it at the arcs.  The cut merges points closer than 1e-9 of
    the map's extent, so a clearance below about 1e-8 of it is kept only to that
    tolerance.

    Examples
    --------
    >>> from planner.terrain import terrain_from_heightmap
    >>> ramp = terrain_from_heightmap([[0, 0, 1], [0, 0, 1]], 1.0)  # a flat, a 45 deg cell
    >>> ramp.n_passable, profile_surface(ramp, max_slope_deg=30).n_passable
    (4, 2)
    >>> profile_surface(ramp, max_slope_deg=60) is ramp
    True
    """
    profile = Profile(max_slope_deg=max_slope_deg, clearance=clearance)
    vertices, faces, passable = terrain.vertices, terrain.faces, terrain.passable
    if profile.clearance > 0.0 and terrain.obstacles:
        blocked = shapely.union_all([shapely.Polygon(r) for r in terrain.obstacles])
        grown = _grown(blocked, profile.clearance)
        vertices, faces, outside, owner = cut_obstacles(vertices, faces, grown)
        passable = passable[owner] & outside
    limit = terrain.max_slope_deg
    if profile.max_slope_deg is not None and profile.max_slope_deg < 90.0:
        passable = passable & (face_slopes_deg(vertices, faces) <=
                               profile.max_slope_deg + _SLOPE_TOL)
        limit = profile.max_slope_deg if limit is None else min(limit, profile.max_slope_deg)
    if faces is terrain.faces and np.array_equal(passable, terrain.passable):
        return terrain
    return TerrainMesh(vertices=vertices, faces=faces, passable=passable,
                       obstacles=terrain.obstacles, max_slope_deg=limit)


def _grown(blocked: shapely.Geometry, clearance: float) -> shapely.Geometry:
    """``blocked`` grown so that its rim keeps at least ``clearance`` from it.

    GEOS spaces an arc's vertices at most 1.5 quantum apart (a quantum is a quarter
    circle over ``_QUAD_SEGS``), so the chords keep ``cos(0.75 quantum)`` of the
    buffer distance; the exact rim distance is then checked and the buffer raised
    should the input simplification of GEOS have taken more.
    """
    distance = clearance / math.cos(0.75 * (math.pi / 2.0) / _QUAD_SEGS)
    for _ in range(8):
        grown = shapely.buffer(blocked, distance, quad_segs=_QUAD_SEGS)
        kept = float(shapely.distance(shapely.boundary(grown), blocked))
        if kept >= clearance:
            return grown
        distance *= clearance / max(kept, 0.5 * clearance) * (1.0 + 1e-9)
    raise AssertionError(f"could not grow the obstacles by {clearance}")  # pragma: no cover


def _number(value: object, name: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be a number, got {value!r}", {"field": name}) from None
    if isinstance(value, bool) or not math.isfinite(number):
        raise InvalidInput(f"{name} must be a finite number, got {value!r}", {"field": name})
    return number
