"""The window-density model: how many windows an exact search makes per unit of area.

A matrix picks, for each point, between one propagation over a disc (a row) and A*
searches over ellipses (pairs, or goal rows towards several targets in turn); the
choice (:func:`planner.geodesic.bounds.one_to_many_rows`) weighs the area each would
cover by these densities.  They start from a guess per mesh vertex and follow what
the searches of this solver actually made.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROW_PENALTY", "WINDOWS_PER_VERTEX", "WindowDensity"]


WINDOWS_PER_VERTEX = 30.0  # first guess of a search's window density, before any search


# first guess of how many more windows per area a propagation in distance order meets
# than an A* search (rows chosen at 4x made the benchmark's 16k matrix 2x slower)
ROW_PENALTY = 10.0


_KEEP = 0.8  # weight of the running estimate ...
_NEW = 0.2  # ... and of one new search's density


@dataclass
class WindowDensity:
    """Windows per unit area of each kind of search, learnt as the searches run.

    Attributes
    ----------
    pair : float
        A* over an ellipse (one pair).
    row : float
        A propagation over a disc; 0 until one is seen.
    goal : float
        A* towards several targets in turn, per unit of their ellipses' summed area;
        0 until one is seen.
    """

    pair: float
    row: float = 0.0
    goal: float = 0.0

    @classmethod
    def guess(cls, n_vertices: int, box_area: float) -> WindowDensity:
        """The first guess for a mesh of ``n_vertices`` over ``box_area`` (plan view)."""
        return cls(WINDOWS_PER_VERTEX * n_vertices / max(box_area, 1e-300))

    def learn(self, kind: str, windows: int, area: float) -> None:
        """Fold one search's windows per unit of area into the running estimate of its
        kind (``"pair"``, ``"row"`` or ``"goal"``)."""
        if area > 0.0 and windows > 0:
            seen = windows / area
            old = getattr(self, kind)
            setattr(self, kind, seen if old == 0.0 else _KEEP * old + _NEW * seen)

    def goal_rate(self) -> float:
        """Windows per unit of summed ellipse area of A* towards targets in turn."""
        return self.goal or self.pair

    def row_rate(self) -> float:
        """Windows per unit area of a propagation: measured, or a multiple of the pairs'."""
        return self.row or ROW_PENALTY * self.pair
