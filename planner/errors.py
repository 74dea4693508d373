"""Domain errors raised by :mod:`planner`.

Every error the planner raises on bad input or an impossible query derives from
:class:`PlannerError`.  Each class carries the contract's error ``code`` so the
service can translate all of them in one exception handler; ``detail`` holds
machine-readable context (which point, which face, which robot).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "Cancelled",
    "InObstacle",
    "InvalidInput",
    "InvalidMesh",
    "InvalidProblem",
    "OutsideMap",
    "PlannerError",
    "SolveTimeout",
    "Unreachable",
]


class PlannerError(Exception):
    """Base class of every planner error.

    Parameters
    ----------
    message : str
        A sentence saying what is wrong and where.
    detail : Any, optional
        JSON-serialisable context, for example ``{"index": 3}``.
    """

    code = "InvalidInput"

    def __init__(self, message: str, detail: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.detail = detail

    def __reduce__(self) -> tuple[Any, ...]:
        # keep ``detail`` when the error crosses a process boundary
        return (self.__class__, (self.message, self.detail))


class InvalidInput(PlannerError):
    """Malformed or degenerate input (shapes, NaN/inf, duplicates)."""

    code = "InvalidInput"


class InvalidMesh(InvalidInput):
    """A terrain that cannot be meshed or is not a clean manifold triangle mesh."""


class InvalidProblem(InvalidInput):
    """A routing problem that is malformed (no robots, duplicate ids, bad values)."""


class OutsideMap(PlannerError):
    """A query point lies outside the map's surface."""

    code = "OutsideMap"


class InObstacle(PlannerError):
    """A query point lies inside an obstacle or on an impassable face."""

    code = "InObstacle"


class Unreachable(PlannerError):
    """No passable path joins two points."""

    code = "Unreachable"


class SolveTimeout(PlannerError):
    """A computation did not finish within its time bound."""

    code = "Timeout"


class Cancelled(PlannerError):
    """A computation was cancelled by its caller before it finished.

    Its contract code is ``Timeout`` (a cancelled request did not finish in its bound);
    a job tells it from a timeout by its class.
    """

    code = "Timeout"
