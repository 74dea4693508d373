"""Why a target is unassigned, and the assembly of the answer from routes."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.fleet.model import RULES, FleetPlan, FleetProblem, Robot, RoutePlan, Stop, Target
from planner.fleet.timing import route_distance, schedule, violations

__all__ = ["assemble_plan"]


def _insertion_distances(prob: FleetProblem, routes: list[list[int]],
                         dropped: NDArray[np.int64]) -> NDArray[np.float64]:
    """(R, D): route distance after inserting each dropped target at its cheapest place."""
    best = np.full((prob.n_robots, dropped.size), np.inf)
    for r, route in enumerate(routes):
        if not route:
            best[r] = prob.start_dist[r, dropped] + prob.end_dist[dropped, r]
            continue
        stops = np.asarray(route)
        # Position p puts the target between prev[p] and the stop after it.
        into = np.vstack([prob.start_dist[r, dropped], prob.dist_of(r)[np.ix_(stops, dropped)]])
        dist = prob.dist_of(r)
        out_of = np.vstack([dist[np.ix_(dropped, stops)].T, prob.end_dist[dropped, r]])
        old = np.concatenate([[prob.start_dist[r, stops[0]]], dist[stops[:-1], stops[1:]],
                              [prob.end_dist[stops[-1], r]]])
        base = route_distance(prob, r, route)
        best[r] = (base + into + out_of - old[:, None]).min(axis=0)
    return best


def _drop_reasons(prob: FleetProblem, routes: list[list[int]],
                  dropped: NDArray[np.int64]) -> list[str]:
    """Why each dropped target is in no route (the rule of :func:`plan_fleet`'s Notes)."""
    inserted = _insertion_distances(prob, routes, dropped)
    base = np.array([route_distance(prob, r, route) for r, route in enumerate(routes)])
    full = np.array([mt is not None and len(route) >= mt
                     for mt, route in zip(prob.max_targets, routes, strict=True)])
    max_d = np.array([np.inf if md is None else md for md in prob.max_distance])
    fits = (~full)[:, None] & np.isfinite(inserted) & (inserted <= max_d[:, None])
    reasons = []
    for k, t in enumerate(dropped.tolist()):
        candidates = prob.reachable[:, t]
        delta = np.where(candidates & np.isfinite(inserted[:, k]), inserted[:, k] - base, np.inf)
        if not prob.skilled[:, t].any():
            reasons.append("skills")
        elif not candidates.any() or not np.isfinite(delta).any():
            reasons.append("unreachable")
        elif (fits[:, k] & candidates).any():
            reasons.append("time_limit")
        else:
            reasons.append("max_targets" if full[int(np.argmin(delta))] else "max_distance")
    return reasons


def _constrained_reason(prob: FleetProblem, routes: list[list[int]], stops: list[int]) -> str:
    """Why the dropped ``stops`` (one target, or a shipment's pickup and delivery) are in
    no route, on a problem with windows, shifts, loads, shipments or fixed prefixes."""
    if not all(prob.skilled[:, s].any() for s in stops):
        return "skills"
    candidates = np.flatnonzero(np.logical_and.reduce([prob.reachable[:, s] for s in stops]))
    if not candidates.size:
        return "unreachable"
    best: tuple[float, int] | None = None
    found: dict[int, list[tuple[float, tuple[str, ...]]]] = {}
    for r in candidates.tolist():
        route = routes[r]
        base = route_distance(prob, r, route)
        tried = []
        for new in _insertions(route, stops, len(prob.fixed[r])):
            broken = violations(prob, r, new)
            if not broken:
                return "time_limit"
            if "unreachable" in broken:
                continue
            delta = route_distance(prob, r, new) - base
            tried.append((delta, broken))
            if best is None or (delta, r) < best:
                best = (delta, r)
        found[r] = tried
    if best is None:
        return "unreachable"
    tried = found[best[1]]
    for rule in RULES[1:]:
        if all(rule in broken for _, broken in tried):
            return rule
    cheapest = min(tried, key=lambda item: item[0])[1]
    return next((rule for rule in RULES if rule in cheapest), cheapest[0])


def _insertions(route: list[int], stops: list[int], keep: int) -> list[list[int]]:
    """``route`` with ``stops`` inserted (in their order) after its first ``keep`` targets."""
    n = len(route)
    if len(stops) == 1:
        return [[*route[:p], stops[0], *route[p:]] for p in range(keep, n + 1)]
    a, b = stops
    return [[*route[:p], a, *route[p:q], b, *route[q:]]
            for p in range(keep, n + 1) for q in range(p, n + 1)]


def _reasons(prob: FleetProblem, routes: list[list[int]], dropped: NDArray[np.int64]) -> list[str]:
    """Reason of each dropped target; both targets of a shipment get the shipment's."""
    if prob.plain:
        return _drop_reasons(prob, routes, dropped)
    out: dict[int, str] = {}
    for t in dropped.tolist():
        if t in out:
            continue
        other = int(prob.partner[t])
        stops = [t] if other < 0 else sorted((t, other), key=lambda s: not prob.is_pickup[s])
        reason = _constrained_reason(prob, routes, stops)
        for s in stops:
            out[s] = reason
    return [out[t] for t in dropped.tolist()]


def assemble_plan(prob: FleetProblem, robots: Sequence[Robot], targets: Sequence[Target],
              routes: list[list[int]], t0: float, method: str) -> FleetPlan:
    plans = []
    served: set[int] = set()
    for r, route in enumerate(routes):
        distance = route_distance(prob, r, route)
        sched = schedule(prob, r, route)
        stops = [Stop(arrival=float(sched.arrival[k]), waiting=float(sched.waiting[k]),
                      load=tuple(float(x) for x in sched.load[k])) for k in range(len(route))]
        plans.append(RoutePlan(robot=robots[r].id, targets=[targets[t].id for t in route],
                               target_indices=[int(t) for t in route], distance=distance,
                               duration=sched.end_time - sched.start_time if prob.timed
                               else float(distance / prob.speed[r]
                                          + prob.service[list(route)].sum()),
                               start_time=sched.start_time, end_time=sched.end_time,
                               stops=stops))
        served.update(route)
    dropped = np.array([t for t in range(prob.n_targets) if t not in served], dtype=np.int64)
    unassigned = [(targets[int(t)].id, reason)
                  for t, reason in zip(dropped, _reasons(prob, routes, dropped), strict=True)]
    return FleetPlan(routes=plans, unassigned=unassigned,
                     total_distance=float(sum(p.distance for p in plans)),
                     makespan=max((p.duration for p in plans), default=0.0),
                     solve_ms=(time.perf_counter() - t0) * 1000.0, method=method)
