"""The terrain along a surface path: climb, descent and the steepest grade.

A path's geometry is a polyline on the surface whose consecutive points share a face,
so each segment is straight in one plane and its height changes linearly along it:
summing the segments' rises and falls is exact, and each segment's grade (its rise
over its horizontal run) is the grade the robot drives at along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["Elevation", "path_elevation"]


@dataclass(frozen=True)
class Elevation:
    """Height gained and lost along a path.

    Attributes
    ----------
    climb : float
        Sum of the segments' rises (map units, >= 0).
    descent : float
        Sum of the segments' falls (map units, >= 0).
    max_slope_deg : float
        Steepest grade along the path, in degrees from the horizontal, uphill or
        downhill (0 for a path of one point).
    """

    climb: float
    descent: float
    max_slope_deg: float


def path_elevation(points: ArrayLike) -> Elevation:
    """Climb, descent and steepest grade of a surface polyline.

    Parameters
    ----------
    points : (K, 3) array_like
        The path's geometry, consecutive points in one common face.

    Returns
    -------
    Elevation

    Notes
    -----
    A segment of no horizontal run (a vertical step, which a surface path has only
    where it stands still) has no grade and is left out of ``max_slope_deg``.

    Examples
    --------
    >>> e = path_elevation([[0, 0, 0], [3, 4, 5], [6, 8, 2]])
    >>> e.climb, e.descent, round(e.max_slope_deg, 6)
    (5.0, 3.0, 45.0)
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2:
        return Elevation(0.0, 0.0, 0.0)
    step = np.diff(pts, axis=0)
    dz = step[:, 2]
    run = np.hypot(step[:, 0], step[:, 1])
    moving = run > 0.0
    grade = np.degrees(np.arctan2(np.abs(dz[moving]), run[moving]))
    return Elevation(climb=float(dz[dz > 0].sum()), descent=float(-dz[dz < 0].sum()),
                     max_slope_deg=float(grade.max()) if grade.size else 0.0)

