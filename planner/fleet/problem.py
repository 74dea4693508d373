"""The fleet problem: robots, targets, the validation gate and route arithmetic.

Conventions
-----------
``R`` robots, ``T`` targets.  Every distance is a ``float64`` surface length and
unreachable is ``np.inf``:

- ``robot_to_target`` is ``(R, T)``: start of robot ``r`` -> target ``t``;
- ``target_to_target`` is ``(T, T)``: target ``i`` -> target ``j`` (the diagonal is
  ignored; the matrix may be asymmetric);
- ``target_to_end`` is ``(T, R)``: target ``t`` -> end point of robot ``r``; only
  the columns of robots with ``has_end`` are read.

A route is a list of target indices in visiting order.  Its distance is
start -> targets -> end (the end leg only when the robot ``has_end``); an empty
route has distance 0, because an idle robot does not move.  Its duration is
``distance / speed`` plus the service times of its targets.

This module is the bottom of the package's ladder: every other fleet module may
import it, it imports none of them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidProblem

__all__ = ["OBJECTIVES", "REASONS", "FleetPlan", "Robot", "RoutePlan", "Target"]


OBJECTIVES = ("total_distance", "makespan")


REASONS = ("unreachable", "skills", "max_targets", "max_distance", "time_limit")


_TIME_MARGIN_S = 0.02  # kept back from the time limit for building and reading the answer


@dataclass(frozen=True)
class Robot:
    """One robot of the fleet.

    Attributes
    ----------
    id : str
        Unique robot id.
    speed : float
        Distance units per time unit, ``> 0``.
    max_targets : int or None
        At most this many targets on the route.
    max_distance : float or None
        Route distance bound (including the end leg when ``has_end``).
    skills : frozenset of str
        Skills the robot holds.
    has_end : bool
        True when the route must finish at a fixed end point (``end`` given or
        ``return_to_start``); the distances to it are the robot's column of
        ``target_to_end``.
    """

    id: str
    speed: float = 1.0
    max_targets: int | None = None
    max_distance: float | None = None
    skills: frozenset[str] = frozenset()
    has_end: bool = False


@dataclass(frozen=True)
class Target:
    """One target to visit.

    Attributes
    ----------
    id : str
        Unique target id.
    service_time : float
        Time spent at the target, ``>= 0``; counts in the route duration.
    priority : int
        Higher priority targets are dropped last when not everything fits.
    skills : frozenset of str
        Skills a robot needs, all of them, to serve the target.
    """

    id: str
    service_time: float = 0.0
    priority: int = 0
    skills: frozenset[str] = frozenset()


@dataclass(frozen=True)
class RoutePlan:
    """The route of one robot.

    Attributes
    ----------
    robot : str
        Robot id.
    targets : list of str
        Target ids in visiting order (empty when idle).
    target_indices : list of int
        The same targets as indices into the ``targets`` input.
    distance : float
        start -> targets -> (end if ``has_end``); 0 when idle.
    duration : float
        ``distance / speed`` plus the service times of the targets.
    """

    robot: str
    targets: list[str]
    target_indices: list[int]
    distance: float
    duration: float


@dataclass(frozen=True)
class FleetPlan:
    """The answer of :func:`plan_fleet`.

    Attributes
    ----------
    routes : list of RoutePlan
        One per robot, in input order.
    unassigned : list of (str, str)
        ``(target id, reason)`` for every target left out, in input order; the
        reason is one of :data:`REASONS`.
    total_distance : float
        Sum of the route distances.
    makespan : float
        Longest route duration (0 when every robot is idle).
    solve_ms : float
        Wall time of the whole call, in milliseconds.
    method : str
        The engine that produced the routes (``"greedy"`` when OR-Tools found no
        solution in time and the greedy routes were used instead).
    """

    routes: list[RoutePlan]
    unassigned: list[tuple[str, str]]
    total_distance: float
    makespan: float
    solve_ms: float
    method: str = "ortools"


@dataclass(frozen=True)
class _Problem:
    """A validated problem; downstream code trusts these arrays."""

    start_dist: NDArray[np.float64]  # (R, T)
    dist: NDArray[np.float64]  # (T, T), diagonal 0
    end_dist: NDArray[np.float64]  # (T, R), column 0 for open robots
    speed: NDArray[np.float64]  # (R,)
    service: NDArray[np.float64]  # (T,)
    priority: NDArray[np.int64]  # (T,)
    max_targets: list[int | None]  # per robot
    max_distance: list[float | None]  # per robot, None when unbounded
    has_end: NDArray[np.bool_]  # (R,)
    skilled: NDArray[np.bool_]  # (R, T) robot holds every skill of the target
    reachable: NDArray[np.bool_]  # (R, T) skilled and on some finite route of the robot

    @property
    def n_robots(self) -> int:
        return int(self.start_dist.shape[0])

    @property
    def n_targets(self) -> int:
        return int(self.start_dist.shape[1])


def _validate(robot_to_target: ArrayLike, target_to_target: ArrayLike,
              target_to_end: ArrayLike | None, robots: Sequence[Robot],
              targets: Sequence[Target]) -> _Problem:
    """The one validation gate: check the problem and convert it to arrays."""
    n_r, n_t = len(robots), len(targets)
    if n_r == 0:
        raise InvalidProblem("at least one robot is required", {"field": "robots"})
    _unique_ids([r.id for r in robots], "robot")
    _unique_ids([t.id for t in targets], "target")

    speed = np.empty(n_r)
    max_targets: list[int | None] = []
    max_distance: list[float | None] = []
    for r, robot in enumerate(robots):
        where = {"robot": robot.id, "index": r}
        s = _number(robot.speed, f"robot {robot.id!r}: speed", where)
        if not (math.isfinite(s) and s > 0):
            raise InvalidProblem(f"robot {robot.id!r}: speed must be positive and finite, got {s}",
                                 where)
        speed[r] = s
        mt = robot.max_targets
        if mt is not None and (isinstance(mt, bool) or not isinstance(mt, int | np.integer)
                               or mt < 0):
            raise InvalidProblem(f"robot {robot.id!r}: max_targets must be an integer >= 0, "
                                 f"got {mt!r}", where)
        max_targets.append(None if mt is None else int(mt))
        md = robot.max_distance
        if md is not None:
            md = _number(md, f"robot {robot.id!r}: max_distance", where)
            if math.isnan(md) or md < 0:
                raise InvalidProblem(f"robot {robot.id!r}: max_distance must be >= 0, got {md}",
                                     where)
        max_distance.append(None if md is None or math.isinf(md) else md)

    service = np.empty(n_t)
    priority = np.empty(n_t, dtype=np.int64)
    for t, target in enumerate(targets):
        where = {"target": target.id, "index": t}
        st = _number(target.service_time, f"target {target.id!r}: service_time", where)
        if not (math.isfinite(st) and st >= 0):
            raise InvalidProblem(f"target {target.id!r}: service_time must be finite and >= 0, "
                                 f"got {st}", where)
        service[t] = st
        p = target.priority
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or abs(int(p)) > 2**62:
            raise InvalidProblem(f"target {target.id!r}: priority must be an integer, got {p!r}",
                                 where)
        priority[t] = int(p)

    has_end = np.array([bool(r.has_end) for r in robots], dtype=bool)
    start_dist = _distances(robot_to_target, "robot_to_target", (n_r, n_t))
    raw_dist = _as_float(target_to_target, "target_to_target")
    if raw_dist.ndim == 2 and raw_dist.shape[0] == raw_dist.shape[1]:
        np.fill_diagonal(raw_dist, 0.0)  # ignored, whatever it holds
    dist = _distances(raw_dist, "target_to_target", (n_t, n_t))
    end_dist = np.zeros((n_t, n_r))
    if has_end.any():
        if target_to_end is None:
            first = robots[int(np.argmax(has_end))].id
            raise InvalidProblem(f"robot {first!r} has an end point but target_to_end is None",
                                 {"field": "target_to_end", "robot": first})
        raw = _as_float(target_to_end, "target_to_end")
        if raw.shape != (n_t, n_r):
            raise InvalidProblem(f"target_to_end must have shape {(n_t, n_r)}, got {raw.shape}",
                                 {"field": "target_to_end", "shape": list(raw.shape)})
        end_dist[:, has_end] = _distances(raw[:, has_end], "target_to_end", (n_t, -1),
                                          columns=np.flatnonzero(has_end))
    _check_magnitude(start_dist, dist, end_dist, speed, service)

    skill_sets = [_skills(r.skills, f"robot {r.id!r}") for r in robots]
    needs = [_skills(t.skills, f"target {t.id!r}") for t in targets]
    skilled = np.array([[need <= have for need in needs] for have in skill_sets],
                       dtype=bool).reshape(n_r, n_t)
    reachable = _reachable(start_dist, dist, end_dist, has_end, skilled)
    return _Problem(start_dist, dist, end_dist, speed, service, priority, max_targets,
                    max_distance, has_end, skilled, reachable)


def _unique_ids(ids: list[str], kind: str) -> None:
    seen: set[str] = set()
    for i, item in enumerate(ids):
        if not isinstance(item, str):
            raise InvalidProblem(f"{kind} {i}: id must be a string, got {item!r}",
                                 {kind: item, "index": i})
        if item in seen:
            raise InvalidProblem(f"duplicate {kind} id {item!r}", {kind: item, "index": i})
        seen.add(item)


def _number(value: object, what: str, where: dict[str, object]) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidProblem(f"{what} must be a number, got {value!r}", where)
    return float(value)


def _skills(skills: object, owner: str) -> frozenset[str]:
    if isinstance(skills, str) or not isinstance(skills, frozenset | set | list | tuple) \
            or not all(isinstance(s, str) for s in skills):
        raise InvalidProblem(f"{owner}: skills must be a set of strings, got {skills!r}",
                             {"field": "skills"})
    return frozenset(skills)


def _as_float(values: ArrayLike, what: str) -> NDArray[np.float64]:
    try:
        return np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidProblem(f"{what} must be a numeric array", {"field": what}) from exc


def _distances(values: ArrayLike, what: str, shape: tuple[int, int],
               columns: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
    arr = _as_float(values, what)
    if arr.ndim != 2 or arr.shape[0] != shape[0] or (shape[1] >= 0 and arr.shape[1] != shape[1]):
        raise InvalidProblem(f"{what} must have shape {shape}, got {arr.shape}",
                             {"field": what, "shape": list(arr.shape)})
    bad = np.isnan(arr) | (arr < 0)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        col = j if columns is None else int(columns[j])
        raise InvalidProblem(f"{what}[{i}, {col}] is {arr[i, j]}: distances must be >= 0 "
                             "(np.inf for unreachable)", {"field": what, "index": [i, col]})
    return arr


def _check_magnitude(start_dist: NDArray[np.float64], dist: NDArray[np.float64],
                     end_dist: NDArray[np.float64], speed: NDArray[np.float64],
                     service: NDArray[np.float64]) -> None:
    """Reject finite values so large that a route length overflows float64."""
    finite = [a[np.isfinite(a)] for a in (start_dist, dist, end_dist)]
    d_max = max((float(a.max()) for a in finite if a.size), default=0.0)
    n_legs = dist.shape[0] + 1
    with np.errstate(over="ignore"):
        worst = n_legs * (d_max / float(speed.min()) + float(service.max(initial=0.0)))
    if not math.isfinite(worst) or not math.isfinite(n_legs * d_max):
        raise InvalidProblem(f"distances up to {d_max:g} (or speeds down to {speed.min():g}) "
                             "are too large: a route duration would overflow",
                             {"field": "robot_to_target"})


def _reachable(start_dist: NDArray[np.float64], dist: NDArray[np.float64],
               end_dist: NDArray[np.float64], has_end: NDArray[np.bool_],
               skilled: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(R, T): targets a robot can serve on some route of finite legs.

    A target counts when it is reachable from the robot's start over finite
    legs through targets the robot is skilled for, and (with an end point)
    can reach the end the same way.
    """
    arc = np.isfinite(dist).astype(np.float64)
    forward = np.isfinite(start_dist) & skilled
    backward = np.isfinite(end_dist.T) & skilled
    if not arc.all():
        forward = _closure(forward, arc, skilled)
        backward = _closure(backward, arc.T.copy(), skilled)
    return forward & (backward | ~has_end[:, None])


def _closure(seed: NDArray[np.bool_], arc: NDArray[np.float64],
             allowed: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Grow ``seed`` (R, T) along ``arc`` (T, T) inside ``allowed`` until stable."""
    reach = seed.copy()
    while True:
        grown = reach | (((reach.astype(np.float64) @ arc) > 0) & allowed)
        if (grown == reach).all():
            return reach
        reach = grown


def _route_distance(prob: _Problem, r: int, route: Sequence[int]) -> float:
    """Float distance of ``route`` for robot ``r`` (0 when empty)."""
    if not route:
        return 0.0
    total = prob.start_dist[r, route[0]]
    for a, b in itertools.pairwise(route):
        total += prob.dist[a, b]
    return float(total + prob.end_dist[route[-1], r])


def _route_duration(prob: _Problem, r: int, route: Sequence[int], distance: float) -> float:
    return float(distance / prob.speed[r] + prob.service[list(route)].sum())


def _fits(prob: _Problem, r: int, n_visits: int, distance: float) -> bool:
    """Does a route of ``n_visits`` targets and ``distance`` respect robot ``r``'s bounds?"""
    mt, md = prob.max_targets[r], prob.max_distance[r]
    return (math.isfinite(distance) and (mt is None or n_visits <= mt)
            and (md is None or distance <= md))


def _plan_key(prob: _Problem, routes: Sequence[Sequence[int]],
              objective: str) -> tuple[tuple[int, ...], float, float]:
    """Sort key of a plan, smaller is better.

    Served targets per priority level (highest level first, negated), then the
    objective (total distance or makespan), then the total distance.
    """
    served = np.zeros(prob.n_targets, dtype=bool)
    for route in routes:
        served[list(route)] = True
    levels = np.unique(prob.priority)[::-1]
    counts = tuple(-int(np.count_nonzero(served & (prob.priority == level))) for level in levels)
    distance = [_route_distance(prob, r, route) for r, route in enumerate(routes)]
    total = float(sum(distance))
    if objective == "makespan":
        span = max((_route_duration(prob, r, route, d)
                    for r, (route, d) in enumerate(zip(routes, distance, strict=True))),
                   default=0.0)
        return counts, span, total
    return counts, total, total
