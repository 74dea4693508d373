"""The OR-Tools routing model: integer scaling, dimensions and one search."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from planner.errors import InvalidProblem
from planner.fleet.model import TIME_MARGIN_S, FleetProblem
from planner.fleet.timing import schedule

__all__ = ["FAILURES_PER_SOLUTION", "WARM_START_S", "enum_value", "priority_weights",
           "solve_ortools"]


# Integer scaling for OR-Tools: every objective value the solver can meet (all
# targets dropped, every leg at its longest) stays below _BUDGET, far from the
# int64 limit 2**63, so sums, drop penalties and metaheuristic penalties never
# saturate.
_BUDGET = 2**58


_MAX_UNITS = 2**30  # resolution of the longest arc (total_distance)


FAILURES_PER_SOLUTION = 40
"""With a ``solution_limit``, a search also ends after this many failed branches per
solution of the limit (searches that find their solutions fail 3-10 times a solution)."""


WARM_START_S = 0.5
"""Seconds a warm start may take to become a full solution before it is dropped."""


_MAX_TIME_UNITS = 2**26  # resolution of the longest timed arc (makespan)


_MAX_HORIZON_UNITS = 2**31  # resolution of the time horizon (time windows and shifts)


_MAX_SECONDARY_UNITS = 2**14  # resolution of the tie-breaking distance (makespan)


_MIN_UNITS = {"lexicographic": 2**16, "rank": 2**10, "count": 2**10}  # else compress weights


_MAX_MATRIX_ENTRIES = 25_000_000  # time matrices kept in OR-Tools (8 bytes each)


def _single_trip(prob: FleetProblem) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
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


def priority_weights(priority: NDArray[np.int64], active: NDArray[np.int64],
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


def solve_ortools(prob: FleetProblem, objective: str, *, deadline: float, first_solution: str,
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
    owner = prob.fixed_owner
    capable[:, owner >= 0] = False
    capable[owner[owner >= 0], np.flatnonzero(owner >= 0)] = True
    active = np.flatnonzero(capable.any(axis=0))
    routes: list[list[int]] = [list(prefix) for prefix in prob.fixed]
    n = int(active.size)
    if n == 0 or (n == 1 and prob.plain):  # its route is the single trip, no search needed
        if n == 1 and alone[:, active[0]].any():
            t = int(active[0])
            duration = trip[:, t] / prob.speed + prob.service[t]
            cost = duration if objective == "makespan" else trip[:, t]
            order = np.lexsort((trip[:, t], np.where(alone[:, t], cost, np.inf)))
            routes[int(order[0])].append(t)
        return routes

    # Nodes: one per target and time window (copies in one disjunction), then starts, ends.
    nodes, node_window = _window_copies(prob, active)
    n = int(nodes.size)
    profiles = sorted(set(prob.profile.tolist()))
    sub = prob.dists[np.ix_(profiles, nodes, nodes)]  # (P', n, n)
    start = prob.start_dist[:, nodes]
    end = prob.end_dist[nodes, :]
    finite = [a[np.isfinite(a)] for a in (sub, start, end)]
    longest = max((float(a.max()) for a in finite if a.size), default=1.0)
    longest_time = float(longest / prob.speed.min() + prob.service[active].max())
    n_arcs = n + n_r
    horizon = _horizon(prob, active, longest_time)
    for scheme in ("lexicographic", "rank", "count"):
        weights = priority_weights(prob.priority, active, scheme)
        scaling = _scaling(objective, n_arcs, sum(weights), longest,
                           max(longest_time, horizon / n_arcs), _MIN_UNITS[scheme])
        if scaling is not None:
            break
    else:
        raise InvalidProblem(f"{n} targets and {n_r} robots are too many to plan",
                             {"field": "targets"})

    # Nodes: targets 0..n-1, starts n..n+R-1, ends n+R..n+2R-1; one leg table per profile.
    n_nodes = n + 2 * n_r
    legs = np.zeros((len(profiles), n_nodes, n_nodes))
    legs[:, :n, :n] = sub
    legs[:, n:n + n_r, :n] = start
    legs[:, :n, n + n_r:] = end
    row_of = {p: k for k, p in enumerate(profiles)}
    vehicle_row = [row_of[int(p)] for p in prob.profile]
    manager = pywrapcp.RoutingIndexManager(n_nodes, n_r, list(range(n, n + n_r)),
                                           list(range(n + n_r, n_nodes)))
    model = pywrapcp.RoutingModel(manager)
    index_of = [manager.NodeToIndex(i) for i in range(n + n_r)]
    index_of += [model.End(r) for r in range(n_r)]

    inf_legs = ~np.isfinite(legs)
    with np.errstate(invalid="ignore"):
        dist_int = np.where(inf_legs, scaling.dist_units, np.ceil(legs * scaling.dist_scale))
    dist_cbs = [model.RegisterTransitMatrix(m.astype(np.int64).tolist()) for m in dist_int]
    for r in range(n_r):
        model.SetArcCostEvaluatorOfVehicle(dist_cbs[vehicle_row[r]], r)
    vehicle_dist = [dist_cbs[vehicle_row[r]] for r in range(n_r)]
    everywhere: NDArray[np.bool_] = np.asarray(inf_legs.all(axis=0))
    for i in np.flatnonzero(everywhere.any(axis=1)):  # no leg of infinite length
        model.NextVar(index_of[i]).RemoveValues([index_of[j]
                                                 for j in np.flatnonzero(everywhere[i])])
    if (inf_legs != everywhere[None]).any():  # infinite on some profiles only
        gaps = [model.RegisterTransitMatrix(m.astype(np.int64).tolist()) for m in inf_legs]
        model.AddDimensionWithVehicleTransitAndCapacity(
            [gaps[vehicle_row[r]] for r in range(n_r)], 0, [0] * n_r, True, "finite")

    if any(mt is not None for mt in prob.max_targets):
        count_cb = model.RegisterUnaryTransitVector([1] * n + [0] * (2 * n_r))
        caps = [n if mt is None else min(mt, n) for mt in prob.max_targets]
        model.AddDimensionWithVehicleCapacity(count_cb, 0, caps, True, "count")
    if any(md is not None for md in prob.max_distance):
        big = n_arcs * scaling.dist_units + 1
        caps = [big if md is None else math.floor(min(big, md * scaling.dist_scale))
                for md in prob.max_distance]
        model.AddDimensionWithVehicleTransitAndCapacity(vehicle_dist, 0, caps, True, "distance")
    time_dim = None
    if objective == "makespan":
        time_dim = _add_time_dimension(model, manager, prob, legs, inf_legs, vehicle_row,
                                       nodes, node_window, scaling.time_scale, longest_time,
                                       horizon)
        time_dim.SetGlobalSpanCostCoefficient(scaling.span_coef)
    elif duration_cap is not None or prob.timed:
        time_dim = _add_time_dimension(model, manager, prob, legs, inf_legs, vehicle_row,
                                       nodes, node_window,
                                       _power_of_two_scale(_MAX_HORIZON_UNITS,
                                                                   horizon) if prob.timed
                                       else _power_of_two_scale(_MAX_TIME_UNITS, longest_time),
                                       longest_time, horizon, cap=duration_cap)
    if prob.loaded:
        _add_loads(model, prob, nodes, n_r)

    # Without bounds and infinite legs every target fits somewhere: keep them all
    # mandatory (no disjunction), which keeps the huge drop penalties out of the
    # objective the local search compares.
    optional = (inf_legs.any() or any(mt is not None for mt in prob.max_targets)
                or any(md is not None for md in prob.max_distance) or duration_cap is not None
                or not prob.plain)
    copies: dict[int, list[int]] = {}
    for k, t in enumerate(nodes.tolist()):
        copies.setdefault(t, []).append(index_of[k])
        barred = np.flatnonzero(~capable[:, t])
        if barred.size:  # skills, reachability, max_targets == 0 (-1, unperformed, stays)
            model.VehicleVar(index_of[k]).RemoveValues(barred.tolist())
    disjunction: dict[int, int] = {}
    in_shipment = {t for sh in prob.shipments for t in (sh.pickup, sh.delivery)}
    for t, indices in copies.items():
        if optional and owner[t] < 0:
            disjunction[t] = model.AddDisjunction(indices, scaling.penalty_unit * weights[t])
        elif len(indices) > 1 or t in in_shipment:
            disjunction[t] = model.AddDisjunction(indices)  # exactly one of them
    for sh in prob.shipments:
        if sh.pickup in disjunction and sh.delivery in disjunction:
            model.AddPickupAndDeliverySets(disjunction[sh.pickup], disjunction[sh.delivery])
    for r, prefix in enumerate(prob.fixed):
        chain = [[model.Start(r)], *(copies[t] for t in prefix)]
        for before, after in itertools.pairwise(chain):
            for i in before:
                model.NextVar(i).SetValues(after if i == model.Start(r) else [*after, i])

    def left() -> float:
        return max(deadline - time.perf_counter() - TIME_MARGIN_S, 0.001)

    params = _search_parameters(first_solution, metaheuristic, left(), solution_limit)
    solution = None
    if solution_limit is not None or warm_start is not None:
        model.CloseModelWithParameters(params)
    if solution_limit is not None:
        # a count that ends the search where solutions stop coming (a small, tightly
        # constrained problem), which would otherwise run on to the time limit
        model.AddSearchMonitor(model.solver().FailuresLimit(
            solution_limit * FAILURES_PER_SOLUTION))
    if warm_start is not None:
        initial = model.solver().Assignment()
        if not model.RoutesToAssignment(
                _warm_nodes(prob, warm_start, copies, nodes, node_window, index_of), True,
                False, initial):
            initial = None
        if initial is not None:
            # completing the start's times first, on its own: on a tightly timed problem
            # that can stall in propagation until the time limit (seen with shifts),
            # and a start that does not complete quickly is dropped for a cold search
            restore = _search_parameters(first_solution, metaheuristic,
                                         min(left(), WARM_START_S), 1)
            start = model.SolveFromAssignmentWithParameters(initial, restore)
            params = _search_parameters(first_solution, metaheuristic, left(), solution_limit)
            if start is not None:
                solution = model.SolveFromAssignmentWithParameters(start, params)
    if solution is None:
        solution = model.SolveWithParameters(params)
    if solution is None:
        return None
    routes = [[] for _ in range(n_r)]
    for r in range(n_r):
        index = solution.Value(model.NextVar(model.Start(r)))
        while not model.IsEnd(index):
            routes[r].append(int(nodes[manager.IndexToNode(index)]))
            index = solution.Value(model.NextVar(index))
    return routes


def _window_copies(prob: FleetProblem, active: NDArray[np.int64]
                   ) -> tuple[NDArray[np.int64], list[tuple[float, float] | None]]:
    """The target of each routing node and the one window it stands for (None: any time).

    A target with several windows becomes one node per window, the copies in one
    disjunction: OR-Tools then sees contiguous cumul domains only.
    """
    nodes: list[int] = []
    node_window: list[tuple[float, float] | None] = []
    for t in active.tolist():
        windows = prob.windows[t]
        windows = windows[np.isfinite(windows).all(axis=1)]
        if not windows.size:
            nodes.append(t)
            node_window.append(None)
        for o, c in windows.tolist():
            nodes.append(t)
            node_window.append((o, c))
    return np.asarray(nodes, dtype=np.int64), node_window


def _warm_nodes(prob: FleetProblem, routes: list[list[int]], copies: dict[int, list[int]],
                nodes: NDArray[np.int64], node_window: list[tuple[float, float] | None],
                index_of: list[int]) -> list[list[int]]:
    """Routing indices of ``routes``: for each stop the copy whose window holds its
    service start in the float schedule."""
    window_at = {index_of[k]: w for k, w in enumerate(node_window)}
    out = []
    for r, route in enumerate(routes):
        kept = [t for t in route if t in copies]
        arrival = schedule(prob, r, kept).arrival
        row = []
        for t, at in zip(kept, arrival.tolist(), strict=True):
            pick = copies[t][0]
            for i in copies[t]:
                w = window_at[i]
                if w is None or w[0] - 1e-9 <= at <= w[1] + 1e-9:
                    pick = i
                    break
            row.append(pick)
        out.append(row)
    return out


def _horizon(prob: FleetProblem, active: NDArray[np.int64], longest_time: float) -> float:
    """An upper bound of every time a route of ``active`` targets can reach."""
    values = [prob.shift[np.isfinite(prob.shift)], prob.windows[active][
        np.isfinite(prob.windows[active])]]
    latest = max((float(np.abs(v).max()) for v in values if v.size), default=0.0)
    return latest + (active.size + prob.n_robots) * longest_time


def _add_loads(model: Any, prob: FleetProblem, active: NDArray[np.int64], n_r: int) -> None:
    """One load dimension per capacity dimension that some target uses.

    The load leaves the start with everything the route delivers: its start cumul
    is free and tied to the route's total delivery (a second dimension that only
    adds deliveries).  Amounts are scaled by a power of two and rounded.
    """
    solver = model.solver()
    for d in range(prob.n_dims):
        change = prob.change[active, d]
        delivery = prob.delivery[active, d]
        if not (change.any() or delivery.any()):
            continue
        top = max(float(np.abs(change).sum() + delivery.sum()), float(prob.capacity[:, d].max()),
                  1e-300)
        scale = _power_of_two_scale(2**40, top)
        pad = [0] * (2 * n_r)
        load_cb = model.RegisterUnaryTransitVector(
            [round(x * scale) for x in change.tolist()] + pad)
        caps = [math.floor(c * scale) for c in prob.capacity[:, d].tolist()]
        model.AddDimensionWithVehicleCapacity(load_cb, 0, caps, False, f"load{d}")
        load = model.GetDimensionOrDie(f"load{d}")
        if not delivery.any():
            for r in range(n_r):
                load.CumulVar(model.Start(r)).SetValue(0)
            continue
        sent = [round(x * scale) for x in delivery.tolist()]
        deliver_cb = model.RegisterUnaryTransitVector(sent + pad)
        model.AddDimension(deliver_cb, 0, sum(sent) + 1, True, f"delivered{d}")
        delivered = model.GetDimensionOrDie(f"delivered{d}")
        for r in range(n_r):
            solver.Add(load.CumulVar(model.Start(r)) == delivered.CumulVar(model.End(r)))


def _add_time_dimension(model: Any, manager: Any, prob: FleetProblem, legs: NDArray[np.float64],
                        inf_legs: NDArray[np.bool_], vehicle_row: list[int],
                        nodes: NDArray[np.int64], node_window: list[tuple[float, float] | None],
                        time_scale: float, longest_time: float, horizon: float,
                        cap: float | None = None) -> Any:
    """The "time" dimension: leg / robot speed plus the service at the leg's start.

    Untimed problems: every route starts at 0 and may last as long as one made of
    its longest timed legs, or ``cap`` when that is shorter.  Timed problems: the
    cumul is the service start, waiting is slack, routes start inside their shift
    and end before its end, service starts inside a window; transit times are
    rounded up and windows inwards, so a schedule the solver accepts holds in floats.
    """
    n, n_nodes = int(nodes.size), legs.shape[1]
    timed = prob.timed
    if timed:  # a window gap is a hole in the cumul's domain: OR-Tools keeps a bitset of
        # the domain, at most 2**32 values wide
        time_scale = min(time_scale, _power_of_two_scale(_MAX_HORIZON_UNITS, horizon))
    capacity = (n + prob.n_robots) * (math.ceil(longest_time * time_scale) + 1)
    if timed:
        capacity = math.ceil(horizon * time_scale) + 1
    elif cap is not None:
        capacity = min(math.floor(cap * time_scale), capacity)
    service = np.zeros(n_nodes)
    service[:n] = prob.service[nodes]
    finite_legs = np.where(inf_legs, 0.0, legs)
    kinds = sorted({(vehicle_row[r], float(prob.speed[r])) for r in range(prob.n_robots)})
    callbacks: dict[tuple[int, float], int] = {}
    for row, s in kinds:
        if len(kinds) * n_nodes**2 <= _MAX_MATRIX_ENTRIES:
            raw = (finite_legs[row] / s + service[:, None]) * time_scale
            timed_m = np.ceil(raw) if timed else np.rint(raw)
            callbacks[row, s] = model.RegisterTransitMatrix(timed_m.astype(np.int64).tolist())
        else:  # many speeds on a big problem: one matrix each would not fit in memory
            callbacks[row, s] = model.RegisterTransitCallback(
                _timed_leg(manager, finite_legs[row], service, s, time_scale, timed))
    model.AddDimensionWithVehicleTransits(
        [callbacks[vehicle_row[r], float(prob.speed[r])] for r in range(prob.n_robots)],
        capacity if timed else 0, capacity, not timed, "time")
    dim = model.GetDimensionOrDie("time")
    if not timed:
        return dim
    for r in range(prob.n_robots):
        lo, hi = prob.shift[r]
        dim.CumulVar(model.Start(r)).SetMin(math.ceil(lo * time_scale))
        if math.isfinite(hi):
            dim.CumulVar(model.End(r)).SetMax(math.floor(hi * time_scale))
        if cap is not None:
            model.GetMutableDimension("time").SetSpanUpperBoundForVehicle(
                max(0, math.floor(min(cap * time_scale, capacity))), r)
    for k, window in enumerate(node_window):
        if window is None:
            continue
        index = manager.NodeToIndex(k)
        lo, hi = math.ceil(window[0] * time_scale), math.floor(window[1] * time_scale)
        if hi < lo:  # thinner than one time unit: left out
            model.ActiveVar(index).SetValue(0)
            continue
        dim.CumulVar(index).SetRange(lo, hi)
    return dim


def _timed_leg(manager: Any, legs: NDArray[np.float64], service: NDArray[np.float64],
               speed: float, time_scale: float, up: bool = False) -> Any:
    """Transit callback: integer time of the leg between two routing indices."""
    def timed(i: int, j: int) -> int:
        a, b = manager.IndexToNode(i), manager.IndexToNode(j)
        raw = (legs[a, b] / speed + service[a]) * time_scale
        return math.ceil(raw) if up else round(raw)
    return timed


def _search_parameters(first_solution: str, metaheuristic: str, seconds: float,
                       solution_limit: int | None) -> Any:
    """OR-Tools search parameters for one solve."""
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = enum_value(routing_enums_pb2.FirstSolutionStrategy.Value,
                                           first_solution, "first_solution")
    params.local_search_metaheuristic = enum_value(routing_enums_pb2.LocalSearchMetaheuristic.Value,
                                              metaheuristic, "metaheuristic")
    params.time_limit.FromMilliseconds(max(1, int(seconds * 1000)))
    if solution_limit is not None:
        params.solution_limit = solution_limit
    return params


def enum_value(enum: Any, name: str, what: str) -> int:
    """The value of OR-Tools enum member ``name``, or InvalidProblem."""
    try:
        value = int(enum.Value(name))
    except (ValueError, TypeError) as exc:
        raise InvalidProblem(f"{what} {name!r} is not an OR-Tools strategy name",
                             {"field": what}) from exc
    if name == "UNSET":
        raise InvalidProblem(f"{what} must be set", {"field": what})
    return value
