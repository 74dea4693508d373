"""The nearest-target greedy baseline (also the warm start of some searches)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.fleet.model import FleetProblem
from planner.fleet.timing import TOLERANCE, route_distance, route_duration, violations

__all__ = ["solve_greedy"]


def _first_service(prob: FleetProblem, come: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(R, T) service start after arriving at ``come`` (R, T), and whether a window is open."""
    closes = prob.windows[None, :, :, 1]  # (1, T, K)
    opens = prob.windows[None, :, :, 0]
    ok = closes * (1 + TOLERANCE) + TOLERANCE >= come[:, :, None]
    first = np.argmax(ok, axis=2)
    found: NDArray[np.bool_] = np.asarray(ok.any(axis=2))
    open_at = np.take_along_axis(np.broadcast_to(opens, ok.shape), first[:, :, None],
                                 axis=2)[:, :, 0]
    begin = np.where(found, np.maximum(come, np.where(found, open_at, 0.0)), come)
    return np.asarray(begin, dtype=np.float64), found


def solve_greedy(prob: FleetProblem, objective: str) -> list[list[int]]:
    """Nearest-target baseline: repeatedly append the closest feasible target.

    Routes start with their fixed prefixes.  Among the (robot, target) pairs
    whose append keeps the route within every rule, the highest priority
    targets go first; then, for ``total_distance``, the smallest added
    distance, for ``makespan`` the smallest resulting route duration.  A
    shipment's pickup is appended together with its delivery right after it.
    Ties go to the lowest robot, then target index.
    """
    n_r, n_t = prob.n_robots, prob.n_targets
    routes: list[list[int]] = [list(prefix) for prefix in prob.fixed]
    if n_t == 0:
        return routes
    n_d = prob.n_dims
    position = np.full(n_r, -1)
    length = np.zeros(n_r)  # route distance without the end leg
    now = prob.shift[:, 0].copy()  # time after the last service
    departed = prob.shift[:, 0].copy()  # departure (shift start + first waiting)
    delivered = np.zeros((n_r, n_d))  # deliveries on board from the start
    change = np.zeros((n_r, n_d))  # load change so far
    peak = np.zeros((n_r, n_d))  # highest load change so far (>= 0)
    open_t = np.ones(n_t, dtype=bool)
    for r, prefix in enumerate(prob.fixed):
        for t in prefix:
            _advance(prob, r, t, position, length, now, departed, delivered, change, peak)
            open_t[t] = False
    room = np.array([n_t if mt is None else mt for mt in prob.max_targets]) \
        - np.array([len(p) for p in prob.fixed])
    end_leg = np.where(prob.has_end[None, :], prob.end_dist, 0.0).T  # (R, T)
    max_d = np.array([np.inf if md is None else md for md in prob.max_distance])
    levels = np.sort(np.unique(prob.priority))[::-1]
    rank = np.searchsorted(-levels, -prob.priority)  # 0 for the highest priority
    single = prob.partner < 0
    while open_t.any():
        step = np.empty((n_r, n_t))
        for r in range(n_r):
            step[r] = prob.start_dist[r] if position[r] < 0 else prob.dist_of(r)[position[r]]
        new_length = length[:, None] + step
        ok = (prob.reachable & open_t[None, :] & (room > 0)[:, None] & np.isfinite(step)
              & np.isfinite(end_leg) & single[None, :] & (new_length + end_leg <= max_d[:, None]))
        with np.errstate(invalid="ignore"):
            come = now[:, None] + step / prob.speed[:, None]
        begin, in_window = _first_service(prob, np.where(np.isfinite(come), come, 0.0))
        finish = begin + prob.service[None, :] + end_leg / prob.speed[:, None]
        ok &= in_window & (finish <= prob.shift[:, 1:] * (1 + TOLERANCE) + TOLERANCE)
        if n_d:
            d_new = delivered[:, None, :] + prob.delivery[None]
            c_new = change[:, None, :] + prob.change[None]
            top = d_new + np.maximum(peak[:, None, :], c_new)
            ok &= np.all(top <= prob.capacity[:, None, :] * (1 + TOLERANCE) + TOLERANCE, axis=2)
        with np.errstate(invalid="ignore"):
            start = np.where(position[:, None] < 0, begin - step / prob.speed[:, None],
                             departed[:, None])
        score = (finish - start) if objective == "makespan" else step
        score = np.where(ok, score, np.inf)
        pairs = _pair_candidates(prob, routes, open_t, room, objective)
        if not ok.any() and not pairs:
            break
        ranks = [int(rank[t]) for t in np.flatnonzero(ok.any(axis=0))]
        ranks += [int(rank[p]) for _, p, _ in pairs]
        best_rank = min(ranks)
        score = np.where((rank == best_rank)[None, :], score, np.inf)
        choice: tuple[float, int, int] | None = None
        if np.isfinite(score).any():
            at = np.unravel_index(np.argmin(score), score.shape)
            choice = (float(score[at]), int(at[0]), int(at[1]))
        for rp, p, cost in pairs:
            if rank[p] == best_rank and (choice is None or (cost, rp, p) < choice):
                choice = (cost, rp, p)
        assert choice is not None
        r, t = choice[1], choice[2]
        stops = [t] if single[t] else [t, int(prob.partner[t])]
        for s in stops:
            routes[r].append(s)
            _advance(prob, r, s, position, length, now, departed, delivered, change, peak)
            open_t[s] = False
        room[r] -= len(stops)
    return routes


def _advance(prob: FleetProblem, r: int, t: int, position: NDArray[np.int64],
             length: NDArray[np.float64], now: NDArray[np.float64],
             departed: NDArray[np.float64], delivered: NDArray[np.float64],
             change: NDArray[np.float64], peak: NDArray[np.float64]) -> None:
    """Append target ``t`` to robot ``r``'s state."""
    leg = prob.start_dist[r, t] if position[r] < 0 else prob.dist_of(r)[position[r], t]
    come = now[r] + leg / prob.speed[r]
    begin, _ = _first_service(prob, np.full((1, prob.n_targets), come))
    if position[r] < 0:
        departed[r] += float(begin[0, t]) - come
    now[r] = float(begin[0, t]) + prob.service[t]
    length[r] += leg
    position[r] = t
    if prob.n_dims:
        delivered[r] += prob.delivery[t]
        change[r] += prob.change[t]
        peak[r] = np.maximum(peak[r], change[r])


def _pair_candidates(prob: FleetProblem, routes: list[list[int]], open_t: NDArray[np.bool_],
                     room: NDArray[np.int64], objective: str) -> list[tuple[int, int, float]]:
    """(robot, pickup, score) for every open shipment that fits at the end of a route."""
    out = []
    for t in np.flatnonzero(open_t & prob.is_pickup).tolist():
        d = int(prob.partner[t])
        for r in range(prob.n_robots):
            if room[r] < 2 or not (prob.reachable[r, t] and prob.reachable[r, d]):
                continue
            route = [*routes[r], t, d]
            if violations(prob, r, route):
                continue
            if objective == "makespan":
                cost = route_duration(prob, r, route, route_distance(prob, r, route))
            else:
                last = routes[r][-1] if routes[r] else -1
                dist = prob.dist_of(r)
                cost = (prob.start_dist[r, t] if last < 0 else dist[last, t]) + dist[t, d]
            out.append((r, t, float(cost)))
    return out
