"""How a plan spends its ``time_limit_ms``, and what limit a plan that ran out needs.

Shares of the time limit: the matrices' exact searches stop after :data:`EXACT_SHARE`
of it, the fleet solver leaves :data:`LEG_RESERVE` of it to the exact legs, which may
run :data:`LEG_SLACK` past the limit (the contract allows 10 %).

A plan that cannot finish answers 503 ``Timeout`` with ``detail.needed_ms``: the limit
under which the work it measured fits these shares, with :data:`ESTIMATE_MARGIN` more
(a busy machine does the same work slower).  Where nothing was measured (the matrix
searches ran out before they finished, or no leg finished), the figure is a floor
(twice the time the phase had) and ``detail.estimate`` says ``lower_bound``.
"""

from __future__ import annotations

import math

__all__ = ["ESTIMATE_MARGIN", "EXACT_SHARE", "LEG_RESERVE", "LEG_SLACK", "MIN_SOLVE",
           "legs_needed_ms", "needed_ms"]

EXACT_SHARE = 0.3
LEG_RESERVE = 0.15
LEG_SLACK = 0.05
MIN_SOLVE = 0.2  # the least share of the time limit a fleet solve should have
ESTIMATE_MARGIN = 1.25  # needed_ms asks this much more than the measured work needs


def needed_ms(matrix_ms: float, limit_ms: float | None = None) -> int:
    """The ``time_limit_ms`` a plan whose preparation and matrix took ``matrix_ms``
    under ``limit_ms`` needs: they fit in what the legs' reserve and a minimal solve
    leave of it.

    A longer limit gives the matrix's exact searches a longer share too
    (:data:`EXACT_SHARE` of it), so the matrix may take up to that much more: with
    ``limit_ms`` the estimate counts that growth.
    """
    free = 1.0 - LEG_RESERVE - MIN_SOLVE
    if limit_ms is None:
        need = matrix_ms / free
    else:
        need = max(matrix_ms - EXACT_SHARE * limit_ms, 0.0) / (free - EXACT_SHARE)
        need = max(need, limit_ms)
    return _round_up(need * ESTIMATE_MARGIN)


def legs_needed_ms(legs_ms: float, limit_ms: float) -> int:
    """The ``time_limit_ms`` under which legs that take ``legs_ms`` in all are made
    exact: they run in the reserve the fleet solve leaves them and the slack past the
    limit (:data:`LEG_RESERVE` + :data:`LEG_SLACK` of it)."""
    window = LEG_RESERVE + LEG_SLACK
    return _round_up(max(legs_ms / window, limit_ms) * ESTIMATE_MARGIN)


def _round_up(ms: float) -> int:
    return int(math.ceil(ms / 100.0) * 100)
