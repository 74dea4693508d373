"""Fleet planning: allocate targets to robots and sequence every route.

:func:`plan_fleet` (:mod:`planner.fleet.plan`) is the one entry point.  The package is
a ladder: the model at the bottom (``model``: the inputs, the answer and the validated
:class:`~planner.fleet.model.FleetProblem`), route arithmetic (``timing``), the
validation gate (``validation``), the engine models (``ortools_model``,
``pyvrp_model``), the baseline and the oracle (``greedy``, ``oracle``), the reasons of
unassigned targets (``reasons``), the default searches (``search``), and ``plan`` on
top.  The planner knows nothing about meshes or HTTP: it turns distance arrays into
routes.
"""

from planner.fleet.model import (
    OBJECTIVES,
    REASONS,
    FleetPlan,
    FleetProblem,
    Robot,
    RoutePlan,
    Shipment,
    Stop,
    Target,
)
from planner.fleet.plan import METHODS, plan_fleet
from planner.fleet.timing import timeline
from planner.fleet.validation import validate_problem

__all__ = [
    "METHODS",
    "OBJECTIVES",
    "REASONS",
    "FleetPlan",
    "FleetProblem",
    "Robot",
    "RoutePlan",
    "Shipment",
    "Stop",
    "Target",
    "plan_fleet",
    "timeline",
    "validate_problem",
]
