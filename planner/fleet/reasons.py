"""Why a target is unassigned, and the assembly of the answer from routes."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from planner.fleet.problem import (
    FleetPlan,
    Robot,
    RoutePlan,
    Target,
    _Problem,
    _route_distance,
    _route_duration,
)

__all__ = []


def _insertion_distances(prob: _Problem, routes: list[list[int]],
                         dropped: NDArray[np.int64]) -> NDArray[np.float64]:
    """(R, D): route distance after inserting each dropped target at its cheapest place."""
    best = np.full((prob.n_robots, dropped.size), np.inf)
    for r, route in enumerate(routes):
        if not route:
            best[r] = prob.start_dist[r, dropped] + prob.end_dist[dropped, r]
            continue
        stops = np.asarray(route)
        # Position p puts the target between prev[p] and the stop after it.
        into = np.vstack([prob.start_dist[r, dropped], prob.dist[np.ix_(stops, dropped)]])
        out_of = np.vstack([prob.dist[np.ix_(dropped, stops)].T, prob.end_dist[dropped, r]])
        old = np.concatenate([[prob.start_dist[r, stops[0]]], prob.dist[stops[:-1], stops[1:]],
                              [prob.end_dist[stops[-1], r]]])
        base = _route_distance(prob, r, route)
        best[r] = (base + into + out_of - old[:, None]).min(axis=0)
    return best


def _drop_reasons(prob: _Problem, routes: list[list[int]],
                  dropped: NDArray[np.int64]) -> list[str]:
    """Why each dropped target is in no route (the rule of :func:`plan_fleet`'s Notes)."""
    inserted = _insertion_distances(prob, routes, dropped)
    base = np.array([_route_distance(prob, r, route) for r, route in enumerate(routes)])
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


def _assemble(prob: _Problem, robots: Sequence[Robot], targets: Sequence[Target],
              routes: list[list[int]], t0: float, method: str) -> FleetPlan:
    plans = []
    served: set[int] = set()
    for r, route in enumerate(routes):
        distance = _route_distance(prob, r, route)
        plans.append(RoutePlan(robot=robots[r].id, targets=[targets[t].id for t in route],
                               target_indices=[int(t) for t in route], distance=distance,
                               duration=_route_duration(prob, r, route, distance)))
        served.update(route)
    dropped = np.array([t for t in range(prob.n_targets) if t not in served], dtype=np.int64)
    unassigned = [(targets[int(t)].id, reason)
                  for t, reason in zip(dropped, _drop_reasons(prob, routes, dropped), strict=True)]
    return FleetPlan(routes=plans, unassigned=unassigned,
                     total_distance=float(sum(p.distance for p in plans)),
                     makespan=max((p.duration for p in plans), default=0.0),
                     solve_ms=(time.perf_counter() - t0) * 1000.0, method=method)
