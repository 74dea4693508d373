"""The progress hook the computations report to: which phase they are in, how far through.

The synchronous endpoints pass :data:`NO_PROGRESS` (every call does nothing); a job
(:mod:`service.jobs.registry`) passes an object that records the reports so ``GET /v1/jobs/{id}``
can answer them.  Reports come from worker threads, several at once during a matrix.
"""

from __future__ import annotations

from typing import Literal

__all__ = ["NO_PROGRESS", "PHASES", "Phase", "Progress"]

Phase = Literal["meshing", "preparing", "matrix", "solving", "geometry"]
PHASES: tuple[Phase, ...] = ("meshing", "preparing", "matrix", "solving", "geometry")


class Progress:
    """A computation's report hook; this base class ignores every report.

    A computation calls :meth:`phase` when it enters a phase and :meth:`advance` as the
    phase goes on.  A subclass may raise from either call to stop the computation (a
    cancelled job does).
    """

    def phase(self, name: Phase, *, expected_s: float | None = None) -> None:
        """Enter phase ``name``; ``expected_s`` is how long it should take, when known
        (the fleet solve runs for its time limit)."""

    def advance(self, fraction: float) -> None:
        """``fraction`` in [0, 1] of the current phase is done."""


NO_PROGRESS = Progress()
"""The hook of the synchronous endpoints: nobody follows their progress."""
