"""Exact enumeration of small fleet problems: the test oracle (``method="brute_force"``)."""

from __future__ import annotations

import itertools

from planner.errors import InvalidProblem
from planner.fleet.model import FleetProblem
from planner.fleet.timing import route_distance, route_duration, violations

__all__ = ["check_brute_force_size", "solve_brute_force"]


_BRUTE_FORCE_MAX_TARGETS = 9


_BRUTE_FORCE_MAX_ASSIGNMENTS = 2_000_000


# (duration, distance, order): the orders of one subset that no other order beats on
# both duration and distance, by increasing duration
_Front = list[tuple[float, float, tuple[int, ...]]]


def check_brute_force_size(prob: FleetProblem) -> None:
    n_t = prob.n_targets
    assignments = (prob.n_robots + 1) ** n_t
    if n_t > _BRUTE_FORCE_MAX_TARGETS or assignments > _BRUTE_FORCE_MAX_ASSIGNMENTS:
        raise InvalidProblem(f"brute_force handles at most {_BRUTE_FORCE_MAX_TARGETS} targets "
                             f"and {_BRUTE_FORCE_MAX_ASSIGNMENTS} assignments, got {n_t} targets "
                             f"and {prob.n_robots} robots", {"field": "method"})


def _orders(prob: FleetProblem, r: int, subset: tuple[int, ...], objective: str) -> _Front:
    """Feasible orders of ``subset`` for robot ``r`` (after its fixed prefix)."""
    prefix = prob.fixed[r]
    free = [t for t in subset if t not in prefix]
    candidates = sorted((route_distance(prob, r, route), route) for route in
                        (prefix + p for p in itertools.permutations(free)))
    front: _Front = []
    for distance, route in candidates:
        if violations(prob, r, route):
            continue
        if objective != "makespan" or not prob.timed:
            return [(route_duration(prob, r, route, distance), distance, route)]
        duration = route_duration(prob, r, route, distance)
        if not front or duration < min(d for d, _, _ in front):
            front.append((duration, distance, route))
    return sorted(front)


def solve_brute_force(prob: FleetProblem, objective: str) -> list[list[int]]:
    """Exact optimum by enumeration (the test oracle).

    Every subset of targets a robot may serve (with its fixed prefix, with both
    or neither end of each shipment) gets its feasible orders from all
    permutations: the shortest one, or for ``makespan`` on a timed problem every
    order no other beats on both duration and distance.  Then every assignment
    of targets to a robot or to nobody is scored by (served priority, then the
    objective, then total distance), the priorities compared level by level from
    the highest.
    """
    n_r, n_t = prob.n_robots, prob.n_targets
    owner = prob.fixed_owner
    tables: list[dict[int, _Front]] = []
    for r in range(n_r):
        table: dict[int, _Front] = {}
        pool = [t for t in range(n_t) if prob.reachable[r, t] and owner[t] in (-1, r)]
        mt = prob.max_targets[r]
        limit = len(pool) if mt is None else min(len(pool), mt)
        must = set(prob.fixed[r])
        for size in range(len(must), limit + 1):
            for subset in itertools.combinations(pool, size):
                chosen = set(subset)
                if not must <= chosen or any(prob.partner[t] >= 0 and prob.partner[t]
                                             not in chosen for t in subset):
                    continue
                front = _orders(prob, r, subset, objective)
                if front:
                    table[sum(1 << t for t in subset)] = front
        tables.append(table)

    levels = sorted(set(prob.priority.tolist()), reverse=True)
    best_key: tuple[object, ...] | None = None
    best_routes: list[list[int]] = [list(prob.fixed[r]) for r in range(n_r)]
    choices = []
    for t in range(n_t):
        if owner[t] >= 0:
            choices.append([int(owner[t])])
        else:
            choices.append([-1, *(r for r in range(n_r) if prob.reachable[r, t])])
    for assignment in itertools.product(*choices):
        masks = [0] * n_r
        for t, r in enumerate(assignment):
            if r >= 0:
                masks[r] |= 1 << t
        if any(m not in tables[r] for r, m in enumerate(masks)):
            continue
        served = tuple(-sum(1 for t, r in enumerate(assignment)
                            if r >= 0 and prob.priority[t] == level) for level in levels)
        fronts = [tables[r][m] for r, m in enumerate(masks)]
        if objective == "makespan":
            span = max(front[0][0] for front in fronts)
            picks = [min((item for item in front if item[0] <= span), key=lambda x: x[1])
                     for front in fronts]
            key: tuple[object, ...] = (served, span, sum(p[1] for p in picks))
        else:
            picks = [front[0] for front in fronts]
            key = (served, sum(p[1] for p in picks))
        if best_key is None or key < best_key:
            best_key = key
            best_routes = [list(p[2]) for p in picks]
    return best_routes
