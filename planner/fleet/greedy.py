"""The nearest-target greedy baseline (also the warm start of some searches)."""

from __future__ import annotations

import numpy as np

from planner.fleet.problem import _Problem

__all__ = []


def _solve_greedy(prob: _Problem, objective: str) -> list[list[int]]:
    """Nearest-target baseline: repeatedly append the closest feasible target.

    Among the (robot, target) pairs whose append keeps the route within its
    bounds, the highest priority targets go first; then, for
    ``total_distance``, the smallest added distance, for ``makespan`` the
    smallest resulting route duration.  Ties go to the lowest robot, then
    target index.
    """
    n_r, n_t = prob.n_robots, prob.n_targets
    routes: list[list[int]] = [[] for _ in range(n_r)]
    if n_t == 0:
        return routes
    position = np.full(n_r, -1)
    length = np.zeros(n_r)  # route distance without the end leg
    busy = np.zeros(n_r)  # route duration without the end leg
    open_t = np.ones(n_t, dtype=bool)
    end_leg = np.where(prob.has_end[None, :], prob.end_dist, 0.0).T  # (R, T)
    max_d = np.array([np.inf if md is None else md for md in prob.max_distance])
    room = np.array([n_t if mt is None else mt for mt in prob.max_targets])
    levels = np.sort(np.unique(prob.priority))[::-1]
    rank = np.searchsorted(-levels, -prob.priority)  # 0 for the highest priority
    while open_t.any():
        step = np.where(position[:, None] < 0, prob.start_dist,
                        prob.dist[np.maximum(position, 0)])  # (R, T)
        new_length = length[:, None] + step
        ok = (prob.reachable & open_t[None, :] & (room > 0)[:, None] & np.isfinite(step)
              & np.isfinite(end_leg) & (new_length + end_leg <= max_d[:, None]))
        if not ok.any():
            break
        if objective == "makespan":
            score = busy[:, None] + (step + end_leg) / prob.speed[:, None] + prob.service
        else:
            score = step
        best_rank = rank[ok.any(axis=0)].min()
        ok &= (rank == best_rank)[None, :]
        r, t = np.unravel_index(np.argmin(np.where(ok, score, np.inf)), ok.shape)
        routes[r].append(int(t))
        position[r], length[r], room[r] = t, new_length[r, t], room[r] - 1
        busy[r] += step[r, t] / prob.speed[r] + prob.service[t]
        open_t[t] = False
    return routes
