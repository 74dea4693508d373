"""The OR-Tools routing model: integer scaling, dimensions and one search."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from planner.errors import InvalidProblem
from planner.fleet.problem import _TIME_MARGIN_S, _Problem

__all__ = []


# Integer scaling for OR-Tools: every objective value the solver can meet (all
# targets dropped, every leg at its longest) stays below _BUDGET, far from the
# int64 limit 2**63, so sums, drop penalties and metaheuristic penalties never
# saturate.
_BUDGET = 2**58


_MAX_UNITS = 2**30  # resolution of the longest arc (total_distance)


_MAX_TIME_UNITS = 2**26  # resolution of the longest timed arc (makespan)


_MAX_SECONDARY_UNITS = 2**14  # resolution of the tie-breaking distance (makespan)


_MIN_UNITS = {"lexicographic": 2**16, "rank": 2**10, "count": 2**10}  # else compress weights


_MAX_MATRIX_ENTRIES = 25_000_000  # time matrices kept in OR-Tools (8 bytes each)


def _single_trip(prob: _Problem) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(R, T) distance of the one-target route and whether it respects the bounds."""
    trip = prob.start_dist + prob.end_dist.T
    ok = prob.reachable & np.isfinite(trip)
    for r in range(prob.n_robots):
        mt, md = prob.max_targets[r], prob.max_distance[r]
        if mt == 0:
            ok[r] = False
        if md is not None:
            ok[r] &= trip[r] <= md
    return trip, ok


def _priority_weights(priority: NDArray[np.int64], active: NDArray[np.int64],
                      scheme: str = "lexicographic") -> list[int]:
    """Weight of serving each target (0 outside ``active``).

    ``lexicographic``: one target outweighs all lower priority targets
    together; ``rank``: 1 + the rank of its priority level; ``count``: 1.
    """
    weights = [0] * priority.size
    levels, counts = np.unique(priority[active], return_counts=True)
    level_weight: dict[int, int] = {}
    lower = 0
    for k, (level, count) in enumerate(zip(levels.tolist(), counts.tolist(), strict=True)):
        if scheme == "lexicographic":
            level_weight[level] = lower + 1
            lower += (lower + 1) * count
        else:
            level_weight[level] = k + 1 if scheme == "rank" else 1
    for t in active.tolist():
        weights[t] = level_weight[int(priority[t])]
    return weights


@dataclass(frozen=True)
class _Scaling:
    dist_scale: float  # float distance -> integer units
    time_scale: float  # float time -> integer units (makespan only)
    span_coef: int  # global span cost coefficient (makespan only)
    penalty_unit: int  # cost of dropping a target of weight 1
    dist_units: int  # units of the longest finite leg


def _power_of_two_scale(units: float, longest: float) -> float:
    """Largest power of two ``s`` with ``longest * s <= units`` (exact for round inputs)."""
    if longest <= 0:
        return 1.0
    return float(2.0 ** math.floor(math.log2(units / longest)))


def _scaling(objective: str, n_arcs: int, total_weight: int, longest: float,
             longest_time: float, min_units: int) -> _Scaling | None:
    """Integer units that keep every objective value below ``_BUDGET``; None if too coarse.

    ``total_distance``: the longest leg gets up to ``_MAX_UNITS`` units and a
    dropped target of weight 1 costs more than all legs together.
    ``makespan``: the longest timed leg gets up to ``_MAX_TIME_UNITS``, the
    secondary distance up to ``_MAX_SECONDARY_UNITS``; one time unit of span
    costs more than all distance units together, and a drop more than both.
    """
    room = _BUDGET // (total_weight + 1)
    if objective == "total_distance":
        units = min(_MAX_UNITS, (room - 1) // n_arcs)
        if units < min_units:
            return None
        scale = _power_of_two_scale(units, longest)
        dist_units = math.ceil(longest * scale)
        return _Scaling(scale, 0.0, 0, n_arcs * dist_units + 1, dist_units)
    # (n_arcs * Md + 1) * (n_arcs * Mt + 1) <= room, with Md the secondary units.
    per_product = room // (4 * n_arcs * n_arcs)
    secondary = min(_MAX_SECONDARY_UNITS, math.isqrt(max(per_product, 0)))
    time_units = min(_MAX_TIME_UNITS, per_product // max(secondary, 1))
    if secondary < 1 or time_units < min_units:
        return None
    scale = _power_of_two_scale(secondary, longest)
    dist_units = math.ceil(longest * scale)
    t_scale = _power_of_two_scale(time_units, longest_time)
    span_coef = n_arcs * dist_units + 1
    span_max = n_arcs * (math.ceil(longest_time * t_scale) + 1)
    return _Scaling(scale, t_scale, span_coef, span_coef * span_max + span_coef, dist_units)


def _solve_ortools(prob: _Problem, objective: str, *, deadline: float, first_solution: str,
                   metaheuristic: str, solution_limit: int | None,
                   warm_start: list[list[int]] | None = None,
                   duration_cap: float | None = None) -> list[list[int]] | None:
    """Routes from the OR-Tools routing library; None when it finds no solution.

    ``duration_cap`` (``total_distance`` only) bounds every route's duration; the
    targets become optional, so a cap too tight drops some rather than failing.
    """
    n_r = prob.n_robots
    trip, alone = _single_trip(prob)
    capable = prob.reachable & np.array([mt != 0 for mt in prob.max_targets])[:, None]
    active = np.flatnonzero(capable.any(axis=0))
    routes: list[list[int]] = [[] for _ in range(n_r)]
    n = int(active.size)
    if n <= 1:  # at most one target: its route is the single trip, no search needed
        if n == 1 and alone[:, active[0]].any():
            t = int(active[0])
            duration = trip[:, t] / prob.speed + prob.service[t]
            cost = duration if objective == "makespan" else trip[:, t]
            order = np.lexsort((trip[:, t], np.where(alone[:, t], cost, np.inf)))
            routes[int(order[0])].append(t)
        return routes

    sub = prob.dist[np.ix_(active, active)]
    start = prob.start_dist[:, active]
    end = prob.end_dist[active, :]
    finite = [a[np.isfinite(a)] for a in (sub, start, end)]
    longest = max(float(a.max()) for a in finite if a.size)
    longest_time = float(longest / prob.speed.min() + prob.service[active].max())
    n_arcs = n + n_r
    for scheme in ("lexicographic", "rank", "count"):
        weights = _priority_weights(prob.priority, active, scheme)
        scaling = _scaling(objective, n_arcs, sum(weights), longest, longest_time,
                           _MIN_UNITS[scheme])
        if scaling is not None:
            break
    else:
        raise InvalidProblem(f"{n} targets and {n_r} robots are too many to plan",
                             {"field": "targets"})

    # Nodes: targets 0..n-1, starts n..n+R-1, ends n+R..n+2R-1.
    n_nodes = n + 2 * n_r
    legs = np.zeros((n_nodes, n_nodes))
    legs[:n, :n] = sub
    legs[n:n + n_r, :n] = start
    legs[:n, n + n_r:] = end
    manager = pywrapcp.RoutingIndexManager(n_nodes, n_r, list(range(n, n + n_r)),
                                           list(range(n + n_r, n_nodes)))
    model = pywrapcp.RoutingModel(manager)
    index_of = [manager.NodeToIndex(i) for i in range(n + n_r)]
    index_of += [model.End(r) for r in range(n_r)]

    inf_legs = ~np.isfinite(legs)
    with np.errstate(invalid="ignore"):
        dist_int = np.where(inf_legs, scaling.dist_units, np.ceil(legs * scaling.dist_scale))
    dist_cb = model.RegisterTransitMatrix(dist_int.astype(np.int64).tolist())
    model.SetArcCostEvaluatorOfAllVehicles(dist_cb)
    for i in np.flatnonzero(inf_legs.any(axis=1)):  # no leg of infinite length
        model.NextVar(index_of[i]).RemoveValues([index_of[j]
                                                 for j in np.flatnonzero(inf_legs[i])])

    if any(mt is not None for mt in prob.max_targets):
        count_cb = model.RegisterUnaryTransitVector([1] * n + [0] * (2 * n_r))
        caps = [n if mt is None else min(mt, n) for mt in prob.max_targets]
        model.AddDimensionWithVehicleCapacity(count_cb, 0, caps, True, "count")
    if any(md is not None for md in prob.max_distance):
        big = n_arcs * scaling.dist_units + 1
        caps = [big if md is None else math.floor(min(big, md * scaling.dist_scale))
                for md in prob.max_distance]
        model.AddDimensionWithVehicleCapacity(dist_cb, 0, caps, True, "distance")
    if objective == "makespan":
        _add_time_dimension(model, manager, prob, legs, inf_legs, active, scaling.time_scale,
                            longest_time).SetGlobalSpanCostCoefficient(scaling.span_coef)
    elif duration_cap is not None:
        _add_time_dimension(model, manager, prob, legs, inf_legs, active,
                            _power_of_two_scale(_MAX_TIME_UNITS, longest_time), longest_time,
                            cap=duration_cap)

    # Without bounds and infinite legs every target fits somewhere: keep them all
    # mandatory (no disjunction), which keeps the huge drop penalties out of the
    # objective the local search compares.
    optional = (inf_legs.any() or any(mt is not None for mt in prob.max_targets)
                or any(md is not None for md in prob.max_distance) or duration_cap is not None)
    for k, t in enumerate(active.tolist()):
        if optional:
            model.AddDisjunction([index_of[k]], scaling.penalty_unit * weights[t])
        barred = np.flatnonzero(~capable[:, t])
        if barred.size:  # skills, reachability, max_targets == 0 (-1, unperformed, stays)
            model.VehicleVar(index_of[k]).RemoveValues(barred.tolist())

    remaining = max(deadline - time.perf_counter() - _TIME_MARGIN_S, 0.001)
    params = _search_parameters(first_solution, metaheuristic, remaining, solution_limit)
    solution = None
    if warm_start is not None:
        local = {int(t): k for k, t in enumerate(active)}
        model.CloseModelWithParameters(params)
        initial = model.ReadAssignmentFromRoutes(
            [[index_of[local[t]] for t in route if t in local] for route in warm_start], True)
        if initial is not None:
            solution = model.SolveFromAssignmentWithParameters(initial, params)
    if solution is None:
        solution = model.SolveWithParameters(params)
    if solution is None:
        return None
    for r in range(n_r):
        index = solution.Value(model.NextVar(model.Start(r)))
        while not model.IsEnd(index):
            routes[r].append(int(active[manager.IndexToNode(index)]))
            index = solution.Value(model.NextVar(index))
    return routes


def _add_time_dimension(model: Any, manager: Any, prob: _Problem, legs: NDArray[np.float64],
                        inf_legs: NDArray[np.bool_], active: NDArray[np.int64],
                        time_scale: float, longest_time: float,
                        cap: float | None = None) -> Any:
    """The "time" dimension: leg / robot speed plus the service at the leg's start.

    Every route may last as long as one made of its longest timed legs, or ``cap``
    when that is shorter.
    """
    n, n_nodes = int(active.size), legs.shape[0]
    capacity = (n + prob.n_robots) * (math.ceil(longest_time * time_scale) + 1)
    if cap is not None:
        capacity = min(math.floor(cap * time_scale), capacity)
    service = np.zeros(n_nodes)
    service[:n] = prob.service[active]
    finite_legs = np.where(inf_legs, 0.0, legs)
    speeds = sorted(set(prob.speed.tolist()))
    callbacks: dict[float, int] = {}
    for s in speeds:
        if len(speeds) * n_nodes**2 <= _MAX_MATRIX_ENTRIES:
            timed = np.rint((finite_legs / s + service[:, None]) * time_scale)
            callbacks[s] = model.RegisterTransitMatrix(timed.astype(np.int64).tolist())
        else:  # many speeds on a big problem: one matrix each would not fit in memory
            callbacks[s] = model.RegisterTransitCallback(
                _timed_leg(manager, finite_legs, service, s, time_scale))
    model.AddDimensionWithVehicleTransits([callbacks[float(s)] for s in prob.speed], 0,
                                          capacity, True, "time")
    return model.GetDimensionOrDie("time")


def _timed_leg(manager: Any, legs: NDArray[np.float64], service: NDArray[np.float64],
               speed: float, time_scale: float) -> Any:
    """Transit callback: integer time of the leg between two routing indices."""
    def timed(i: int, j: int) -> int:
        a, b = manager.IndexToNode(i), manager.IndexToNode(j)
        return round((legs[a, b] / speed + service[a]) * time_scale)
    return timed


def _search_parameters(first_solution: str, metaheuristic: str, seconds: float,
                       solution_limit: int | None) -> Any:
    """OR-Tools search parameters for one solve."""
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = _enum(routing_enums_pb2.FirstSolutionStrategy.Value,
                                           first_solution, "first_solution")
    params.local_search_metaheuristic = _enum(routing_enums_pb2.LocalSearchMetaheuristic.Value,
                                              metaheuristic, "metaheuristic")
    params.time_limit.FromMilliseconds(max(1, int(seconds * 1000)))
    if solution_limit is not None:
        params.solution_limit = solution_limit
    return params


def _enum(enum: Any, name: str, what: str) -> int:
    """The value of OR-Tools enum member ``name``, or InvalidProblem."""
    try:
        value = int(enum.Value(name))
    except (ValueError, TypeError) as exc:
        raise InvalidProblem(f"{what} {name!r} is not an OR-Tools strategy name",
                             {"field": what}) from exc
    if name == "UNSET":
        raise InvalidProblem(f"{what} must be set", {"field": what})
    return value
