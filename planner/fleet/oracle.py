"""Exact enumeration of small fleet problems: the test oracle (``method="brute_force"``)."""

from __future__ import annotations

import itertools

from planner.errors import InvalidProblem
from planner.fleet.problem import _fits, _Problem, _route_distance

__all__ = []


_BRUTE_FORCE_MAX_TARGETS = 9


_BRUTE_FORCE_MAX_ASSIGNMENTS = 2_000_000


def _check_brute_force_size(prob: _Problem) -> None:
    n_t = prob.n_targets
    assignments = (prob.n_robots + 1) ** n_t
    if n_t > _BRUTE_FORCE_MAX_TARGETS or assignments > _BRUTE_FORCE_MAX_ASSIGNMENTS:
        raise InvalidProblem(f"brute_force handles at most {_BRUTE_FORCE_MAX_TARGETS} targets "
                             f"and {_BRUTE_FORCE_MAX_ASSIGNMENTS} assignments, got {n_t} targets "
                             f"and {prob.n_robots} robots", {"field": "method"})


def _solve_brute_force(prob: _Problem, objective: str) -> list[list[int]]:
    """Exact optimum by enumeration (the test oracle).

    Every subset of targets a robot may serve gets its shortest order from all
    permutations; then every assignment of targets to a robot or to nobody is
    scored by (served priority, then the objective, then total distance), the
    priorities compared level by level from the highest.
    """
    n_r, n_t = prob.n_robots, prob.n_targets
    best_order: list[dict[int, tuple[float, tuple[int, ...]]]] = []
    for r in range(n_r):
        table: dict[int, tuple[float, tuple[int, ...]]] = {0: (0.0, ())}
        pool = [t for t in range(n_t) if prob.reachable[r, t]]
        mt = prob.max_targets[r]
        limit = len(pool) if mt is None else min(len(pool), mt)
        for size in range(1, limit + 1):
            for subset in itertools.combinations(pool, size):
                cost, order = min((_route_distance(prob, r, p), p)
                                  for p in itertools.permutations(subset))
                if _fits(prob, r, size, cost):
                    table[sum(1 << t for t in subset)] = (cost, order)
        best_order.append(table)

    levels = sorted(set(prob.priority.tolist()), reverse=True)
    best_key: tuple[object, ...] | None = None
    best_routes: list[list[int]] = [[] for _ in range(n_r)]
    choices = [[-1, *(r for r in range(n_r) if prob.reachable[r, t])] for t in range(n_t)]
    for assignment in itertools.product(*choices):
        masks = [0] * n_r
        for t, r in enumerate(assignment):
            if r >= 0:
                masks[r] |= 1 << t
        if any(m not in best_order[r] for r, m in enumerate(masks)):
            continue
        served = tuple(-sum(1 for t, r in enumerate(assignment)
                            if r >= 0 and prob.priority[t] == level) for level in levels)
        legs = [best_order[r][m] for r, m in enumerate(masks)]
        total = sum(cost for cost, _ in legs)
        if objective == "makespan":
            span = max(cost / prob.speed[r] + prob.service[list(order)].sum()
                       for r, (cost, order) in enumerate(legs))
            key: tuple[object, ...] = (served, span, total)
        else:
            key = (served, total)
        if best_key is None or key < best_key:
            best_key = key
            best_routes = [list(order) for _, order in legs]
    return best_routes
