"""Why a face is closed: one small integer per face.

Passability says whether a robot may enter a face; the cause says why not, so an
answer can tell "inside an obstacle" from "too steep" or "no data there".  Codes
(``(M,) int8``, written where the passability is computed):

====  ============  =====================================================
code  name          the face is closed because
====  ============  =====================================================
0     (open)        it is passable
1     ``obstacle``  it lies inside an obstacle polygon
2     ``slope``     it is steeper than the map's slope limit
3     ``profile``   a robot profile closes it (its slope limit or clearance)
4     ``nodata``    a corner has no data (a DEM's nodata cell)
====  ============  =====================================================

When several hold, the first in the order obstacle, nodata, slope wins: the one
the operator can act on most directly is named.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import NDArray

__all__ = [
    "CAUSE_NAMES",
    "NODATA",
    "OBSTACLE",
    "OPEN",
    "PROFILE",
    "SLOPE",
    "cause_name",
    "derive_causes",
    "map_causes",
    "profile_causes",
]

OPEN, OBSTACLE, SLOPE, PROFILE, NODATA = 0, 1, 2, 3, 4
CAUSE_NAMES: tuple[str | None, ...] = (None, "obstacle", "slope", "profile", "nodata")
"""The contract's name of each code (None: open)."""

def map_causes(no_data: NDArray[np.bool_] | None, in_obstacle: NDArray[np.bool_] | None,
               steep: NDArray[np.bool_] | None, n_faces: int) -> NDArray[np.int8]:
    """The causes of a map's faces from the masks that close them.

    Parameters
    ----------
    no_data, in_obstacle, steep : (M,) bool or None
        Faces without data, inside an obstacle, steeper than the limit (None: none).
    n_faces : int

    Returns
    -------
    cause : (M,) int8

    Examples
    --------
    >>> map_causes(np.array([0, 1, 0, 1], bool), None, np.array([0, 1, 1, 0], bool), 4)
    array([0, 4, 2, 4], dtype=int8)
    """
    cause = np.zeros(n_faces, dtype=np.int8)
    for mask, code in ((steep, SLOPE), (no_data, NODATA), (in_obstacle, OBSTACLE)):
        if mask is not None:
            cause[np.asarray(mask, dtype=bool)] = code
    return cause


def profile_causes(map_cause: NDArray[np.int8], passable: NDArray[np.bool_]
                   ) -> NDArray[np.int8]:
    """The causes on a robot profile's surface.

    Parameters
    ----------
    map_cause : (M,) int8
        The map's cause of each face of the profile's mesh (a face split by a grown
        obstacle takes its original face's).
    passable : (M,) bool
        The profile's passability.

    Returns
    -------
    cause : (M,) int8
        The map's cause where the map closes the face, ``PROFILE`` where only the
        profile does, 0 where the profile's surface is open.
    """
    cause = np.asarray(map_cause, dtype=np.int8).copy()
    cause[(cause == OPEN) & ~np.asarray(passable, dtype=bool)] = PROFILE
    cause[np.asarray(passable, dtype=bool)] = OPEN
    return cause


def derive_causes(vertices: NDArray[np.float64], faces: NDArray[np.int64],
                  passable: NDArray[np.bool_], obstacles: Sequence[NDArray[np.float64]],
                  steep: NDArray[np.bool_]) -> NDArray[np.int8]:
    """The causes of a map stored without them (before they were recorded).

    A closed face whose centre lies inside an obstacle is ``obstacle``, a closed one
    in ``steep`` (steeper than the map's limit) ``slope``, any other closed face
    ``nodata`` (the only other way a map closes a face).

    Returns
    -------
    cause : (M,) int8
    """
    closed = ~np.asarray(passable, dtype=bool)
    in_obstacle = np.zeros(len(faces), dtype=bool)
    idx = np.flatnonzero(closed)
    if len(obstacles) and len(idx):
        blocked = shapely.union_all([shapely.Polygon(r) for r in obstacles])
        centre = vertices[faces[idx]][:, :, :2].mean(axis=1)
        in_obstacle[idx] = shapely.contains_xy(blocked, centre[:, 0], centre[:, 1])
    steep = closed & np.asarray(steep, dtype=bool)
    no_data = closed & ~in_obstacle & ~steep
    return map_causes(no_data, in_obstacle, steep, len(faces))


def cause_name(code: int) -> str | None:
    """The contract's name of a cause code (None for an open face)."""
    return CAUSE_NAMES[int(code)]
