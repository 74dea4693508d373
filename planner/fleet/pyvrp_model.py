"""The PyVRP model: locations, profiles, vehicle types and one search.

PyVRP (Wouda, Lan and Kool, 2024) is a hybrid genetic / iterated local search for
rich vehicle routing problems with a C++ core.  It models what ``total_distance``
asks of the fleet: one vehicle type per robot (its own start depot, its own end
depot or a free dummy end for an open route, shift, capacity, ``max_distance``),
one routing profile per (terrain profile, speed, skill set) whose matrices bar the
clients that robot may not serve, clients with their service time, deliveries and
pickups, a mutually exclusive group of copies for a target with several time
windows, shipments (same vehicle, pickup first) and optional clients whose prize
outweighs every route when not everything fits.  It has no fixed route prefixes and
no min-max objective: those go to OR-Tools (:func:`supports`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.fleet.model import FleetProblem, Shipment
from planner.fleet.ortools_model import priority_weights

__all__ = ["PyvrpModel", "build_model", "search_model", "solve_pyvrp", "supports"]


_DIST_UNITS = 2**24  # resolution of the longest finite leg


_TIME_UNITS = 2**26  # resolution of the time horizon


_AMOUNT_UNITS = 2**30  # resolution of the largest capacity or total amount


_BARRED = 2**44  # cost of a leg a robot may not take; dominates every prize


_PRIZE_ROOM = 2**42  # every prize together stays below this


_STOP_UNITS = 2**20  # one stop of max_targets: a violation PyVRP's penalties cannot ignore


def supports(prob: FleetProblem, objective: str) -> bool:
    """Can this model express ``prob`` exactly?"""
    if objective != "total_distance" or any(prob.fixed):
        return False
    if prob.shipments:
        if any(mt is not None for mt in prob.max_targets):
            return False  # a stop count dimension would not count shipment stops
        ends = [t for s in prob.shipments for t in (s.pickup, s.delivery)]
        windows = np.isfinite(prob.windows[ends, :, 0]).sum(axis=1)
        if (windows > 1).any() or prob.delivery[ends].any() or prob.pickup[ends].any():
            return False  # shipment stops have one window and carry only the shipment
    return True


def _amounts(prob: FleetProblem) -> NDArray[np.float64]:
    """(T, D) the shipment amount at each shipment target (0 elsewhere)."""
    out = np.zeros_like(prob.change)
    for s in prob.shipments:
        amount = prob.change[s.pickup] - prob.pickup[s.pickup] + prob.delivery[s.pickup]
        out[s.pickup] = out[s.delivery] = amount
    return out


def _up(value: float) -> int:
    """``ceil(value)`` kept within ``[0, _BARRED]``."""
    return int(min(max(math.ceil(min(value, _BARRED)), 0), _BARRED))


def _down(value: float) -> int:
    """``floor(value)`` kept within ``[0, _BARRED]``."""
    return int(min(max(math.floor(min(value, _BARRED)), 0), _BARRED))


def _scale(units: float, longest: float) -> float:
    if longest <= 0 or not math.isfinite(longest):
        return 1.0
    return float(2.0 ** math.floor(math.log2(units / longest)))


@dataclass(frozen=True)
class PyvrpModel:
    """``prob`` as PyVRP data, and how PyVRP's clients and shipments map back to it."""

    data: Any  # pyvrp.ProblemData; None when there is nothing to serve
    client_target: list[int]  # target of each PyVRP client
    shipments: list[Shipment]  # the shipments PyVRP knows, in its order
    n_robots: int


class _Until:
    """PyVRP stopping criterion: stop once ``time.perf_counter()`` reaches ``deadline``.

    PyVRP's own ``MaxRuntime`` counts from the first iteration, after the model is
    built and the first local search has run; a deadline counts them too.
    """

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline

    def __call__(self, best_cost: int) -> bool:
        return time.perf_counter() >= self.deadline


def solve_pyvrp(prob: FleetProblem, *, deadline: float, seed: int = 0,
                 no_improvement: int | None = None,
                 initial: list[list[int]] | None = None,
                 max_iterations: int | None = None) -> list[list[int]] | None:
    """Routes from PyVRP for ``total_distance``; None when it finds no feasible plan.

    The search stops at ``deadline`` (``time.perf_counter()``, building the model
    included), after ``no_improvement`` iterations without a better solution or after
    ``max_iterations`` iterations, and starts from ``initial`` routes when given.  Legs
    are rounded up and bounds down, so a plan PyVRP accepts holds in floats (the caller
    still checks).
    """
    model = build_model(prob)
    if model is None:
        return None
    return search_model(model, deadline=deadline, seed=seed, no_improvement=no_improvement,
                   initial=initial, max_iterations=max_iterations)


def search_model(model: PyvrpModel, *, deadline: float, seed: int,
                 no_improvement: int | None = None, initial: list[list[int]] | None = None,
                 max_iterations: int | None = None) -> list[list[int]] | None:
    """One PyVRP search on a built model (see :func:`solve_pyvrp`)."""
    import pyvrp
    from pyvrp.stop import MaxIterations, MultipleCriteria, NoImprovement

    if model.data is None:
        return [[] for _ in range(model.n_robots)]
    criteria: list[Any] = [_Until(deadline)]
    if no_improvement is not None:
        criteria.append(NoImprovement(no_improvement))
    if max_iterations is not None:
        criteria.append(MaxIterations(max_iterations))
    stop: Any = criteria[0] if len(criteria) == 1 else MultipleCriteria(criteria)
    start_solution = None
    if initial is not None:
        start_solution = _initial(pyvrp, model.data, initial, model.client_target,
                                  model.shipments)
    with warnings.catch_warnings():  # a penalty at its bound: the result says if it is feasible
        warnings.simplefilter("ignore")
        result = pyvrp.solve(model.data, stop, seed=seed, collect_stats=False, display=False,
                             initial_solution=start_solution)
    best = result.best
    if not best.is_feasible():
        return None
    routes: list[list[int]] = [[] for _ in range(model.n_robots)]
    for route in best.routes():
        r = int(route.vehicle_type())
        for activity in route.schedule():
            if activity.is_client():
                routes[r].append(model.client_target[int(activity.idx)])
            elif activity.is_pickup():
                routes[r].append(model.shipments[int(activity.idx)].pickup)
            elif activity.is_delivery():
                routes[r].append(model.shipments[int(activity.idx)].delivery)
    return routes


def build_model(prob: FleetProblem) -> PyvrpModel | None:
    """PyVRP's data for ``prob`` (None when the priority weights do not fit its prizes)."""
    import pyvrp

    n_r = prob.n_robots
    capable = prob.reachable & np.array([mt != 0 for mt in prob.max_targets])[:, None]
    active = np.flatnonzero(capable.any(axis=0))
    shipment_targets = {t for s in prob.shipments for t in (s.pickup, s.delivery)}
    shipments = [s for s in prob.shipments if capable[:, s.pickup].any()
                 and capable[:, s.delivery].any()]
    singles = [int(t) for t in active if int(t) not in shipment_targets]
    if not singles and not shipments:
        return PyvrpModel(None, [], [], n_r)

    # Locations: robot starts, robot ends, one free dummy end, then the targets used.
    stops = singles + [t for s in shipments for t in (s.pickup, s.delivery)]
    stop_loc = {t: 2 * n_r + 1 + k for k, t in enumerate(stops)}
    n_loc = 2 * n_r + 1 + len(stops)
    dummy = 2 * n_r
    stop_arr = np.array(stops, dtype=np.int64)
    profiles = sorted(set(prob.profile.tolist()))
    sub = prob.dists[np.ix_(profiles, stop_arr, stop_arr)]
    finite = [a[np.isfinite(a)] for a in (sub, prob.start_dist[:, stop_arr],
                                          prob.end_dist[stop_arr][:, prob.has_end])]
    longest = max((float(a.max()) for a in finite if a.size), default=1.0)
    d_scale = _scale(_DIST_UNITS, longest)
    longest_time = longest / float(prob.speed.min()) + float(prob.service[stop_arr].max())
    latest = [prob.shift[np.isfinite(prob.shift)], prob.windows[stop_arr][
        np.isfinite(prob.windows[stop_arr])]]
    horizon = max((float(np.abs(v).max()) for v in latest if v.size), default=0.0) \
        + (len(stops) + n_r) * longest_time
    t_scale = _scale(_TIME_UNITS, horizon)

    def to_dist(values: NDArray[np.float64]) -> NDArray[np.int64]:
        with np.errstate(invalid="ignore", over="ignore"):
            out = np.where(np.isfinite(values), np.ceil(values * d_scale), _BARRED)
        return np.minimum(out, _BARRED).astype(np.int64)

    # One routing profile per (terrain profile, speed, served targets).
    kinds: dict[tuple[int, float, bytes], int] = {}
    vehicle_kind = []
    for r in range(n_r):
        key = (int(prob.profile[r]), float(prob.speed[r]), capable[r, stop_arr].tobytes())
        vehicle_kind.append(kinds.setdefault(key, len(kinds)))
    dist_mats: list[Any] = []
    time_mats: list[Any] = []
    for (p, speed, _), _k in sorted(kinds.items(), key=lambda kv: kv[1]):
        members = [r for r in range(n_r) if vehicle_kind[r] == _k]
        # arcs no route can take (between depots, into another robot's end, out of
        # another robot's start) cost 0 and nothing leaves the dummy end: no huge
        # values that would skew PyVRP's penalty and neighbourhood scales
        raw = np.zeros((n_loc, n_loc))
        raw[dummy, :] = 10.0 * longest
        raw[2 * n_r + 1:, 2 * n_r + 1:] = prob.dists[p][np.ix_(stop_arr, stop_arr)]
        for r in members:
            raw[r, 2 * n_r + 1:] = prob.start_dist[r, stop_arr]
            if prob.has_end[r]:
                raw[2 * n_r + 1:, n_r + r] = prob.end_dist[stop_arr, r]
        raw[2 * n_r + 1:, dummy] = 0.0
        barred = ~capable[members[0], stop_arr]
        raw[:, 2 * n_r + 1:][:, barred] = np.inf
        raw[2 * n_r + 1:][barred] = np.inf
        np.fill_diagonal(raw, 0.0)
        dist_mats.append(to_dist(raw))
        if not prob.timed:  # durations only matter against windows and shifts
            time_mats.append(np.zeros((n_loc, n_loc), dtype=np.int64))
            continue
        with np.errstate(invalid="ignore", over="ignore"):
            timed = np.where(np.isfinite(raw), np.ceil(raw / speed * t_scale), _BARRED)
        time_mats.append(np.minimum(timed, _BARRED).astype(np.int64))

    # Capacity dimensions: the used amount dimensions, plus a stop count for max_targets.
    dims = [d for d in range(prob.n_dims) if prob.delivery[stop_arr, d].any()
            or prob.change[stop_arr, d].any()]
    ship_amount = _amounts(prob)
    a_scales = []
    for d in dims:
        top = max(float(prob.capacity[:, d].max()), float(prob.delivery[stop_arr, d].sum()
                  + np.abs(prob.change[stop_arr, d]).sum()), 1e-300)
        a_scales.append(_scale(_AMOUNT_UNITS, top))
    count = any(mt is not None for mt in prob.max_targets)

    optional = bool(not prob.plain or any(mt is not None for mt in prob.max_targets)
                    or any(md is not None for md in prob.max_distance)
                    or not np.isfinite(prob.dists[profiles][:, stop_arr][:, :, stop_arr]).all()
                    or not np.isfinite(prob.start_dist[:, stop_arr]).all())
    prize_unit = 0
    weights: list[int] = [0] * prob.n_targets
    if optional:
        # inserting one more target costs at most its detour, two legs: a prize above
        # that is always worth collecting when some route has room for it
        unit = int(2 * (_DIST_UNITS + 1) + 1)
        for scheme in ("lexicographic", "rank", "count"):
            weights = priority_weights(prob.priority, stop_arr, scheme)
            if unit * (sum(weights) + 1) < _PRIZE_ROOM:
                prize_unit = unit
                break
        else:
            return None

    def load(t: int, which: str) -> list[int]:
        out = []
        for d, sc in zip(dims, a_scales, strict=True):
            v = prob.delivery[t, d] if which == "delivery" else prob.pickup[t, d]
            out.append(_up(v * sc))
        if count:
            out.append(_STOP_UNITS if which == "delivery" else 0)
        return out

    locations = [pyvrp.Location(0.0, 0.0) for _ in range(n_loc)]
    depots = [pyvrp.Depot(i) for i in range(2 * n_r + 1)]
    clients: list[Any] = []
    groups: list[list[int]] = []
    client_target: list[int] = []
    for t in singles:
        windows = prob.windows[t]
        windows = windows[np.isfinite(windows[:, 0]) | (windows[:, 0] == -np.inf)]
        spans = []
        for o, c in windows:
            lo = 0 if not math.isfinite(o) else _up(o * t_scale)
            hi = None if not math.isfinite(c) else _down(c * t_scale)
            if hi is None or hi >= lo:
                spans.append((lo, hi))
        if not spans:
            continue
        group = None
        if len(spans) > 1:
            group = len(groups)
            groups.append([])
        for lo, hi in spans:
            kwargs: dict[str, Any] = {"tw_early": lo}
            if hi is not None:
                kwargs["tw_late"] = hi
            if group is not None:
                groups[group].append(len(clients))
                kwargs["group"] = group
            clients.append(pyvrp.Client(
                stop_loc[t], delivery=load(t, "delivery"), pickup=load(t, "pickup"),
                service_duration=_up(prob.service[t] * t_scale),
                prize=prize_unit * weights[t], required=not optional and group is None,
                **kwargs))
            client_target.append(t)
    ship_objs = []
    for s in shipments:
        steps = {}
        for which, t in (("pickup", s.pickup), ("delivery", s.delivery)):
            w = prob.windows[t, 0]
            steps[which] = (0 if not math.isfinite(w[0]) else _up(w[0] * t_scale),
                            None if not math.isfinite(w[1]) else _down(w[1] * t_scale))
        amount = [_up(ship_amount[s.pickup, d] * sc)
                  for d, sc in zip(dims, a_scales, strict=True)] + ([0] if count else [])
        step_kw: dict[str, Any] = {}
        for which, (lo, hi) in steps.items():
            step_kw[f"{which}_tw_early"] = lo
            if hi is not None:
                step_kw[f"{which}_tw_late"] = hi
        ship_objs.append(pyvrp.Shipment(
            stop_loc[s.pickup], stop_loc[s.delivery],
            pickup_service_duration=_up(prob.service[s.pickup] * t_scale),
            delivery_service_duration=_up(prob.service[s.delivery] * t_scale),
            amount=amount, prize=prize_unit * (weights[s.pickup] + weights[s.delivery]),
            required=not optional, **step_kw))
    group_objs = [pyvrp.ClientGroup(members, required=not optional) for members in groups]

    vehicles = []
    for r in range(n_r):
        capacity = [_down(prob.capacity[r, d] * sc) for d, sc in zip(dims, a_scales,
                                                                           strict=True)]
        if count:
            mt = prob.max_targets[r]
            capacity.append(_STOP_UNITS * (len(stops) if mt is None else mt))
        kwargs = {"tw_early": _up(prob.shift[r, 0] * t_scale)}
        if math.isfinite(prob.shift[r, 1]):
            kwargs["tw_late"] = _down(prob.shift[r, 1] * t_scale)
        md = prob.max_distance[r]
        if md is not None:
            kwargs["max_distance"] = _down(md * d_scale)
        vehicles.append(pyvrp.VehicleType(
            1, capacity=capacity, start_depot=r,
            end_depot=n_r + r if prob.has_end[r] else dummy, profile=vehicle_kind[r],
            **kwargs))
    data = pyvrp.ProblemData(locations, clients, depots, vehicles, dist_mats, time_mats,
                             group_objs, ship_objs)
    return PyvrpModel(data, client_target, shipments, n_r)


def _initial(pyvrp: Any, data: Any, routes: list[list[int]], client_target: list[int],
             shipments: list[Any]) -> Any:
    """A PyVRP solution of ``routes`` (robot r -> its vehicle type), or None."""
    client_of: dict[int, int] = {}
    for c, t in enumerate(client_target):
        client_of.setdefault(t, c)
    pickup = {s.pickup: k for k, s in enumerate(shipments)}
    delivery = {s.delivery: k for k, s in enumerate(shipments)}
    out = []
    try:
        for r, route in enumerate(routes):
            acts = []
            for t in route:
                if t in client_of:
                    acts.append(pyvrp.Activity(pyvrp.ActivityType.CLIENT, client_of[t]))
                elif t in pickup:
                    acts.append(pyvrp.Activity(pyvrp.ActivityType.PICKUP, pickup[t]))
                elif t in delivery:
                    acts.append(pyvrp.Activity(pyvrp.ActivityType.DELIVERY, delivery[t]))
            if acts:
                out.append(pyvrp.Route(data, acts, r))
        return pyvrp.Solution(data, out)
    except (ValueError, TypeError, IndexError):
        return None
