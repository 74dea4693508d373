"""Fleet planning: allocate targets to robots and sequence every route.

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

The planner knows nothing about meshes or HTTP: it turns distance arrays into
routes.  :func:`plan_fleet` is the one entry point; its ``method`` picks the
engine (OR-Tools routing, a greedy baseline or exact enumeration).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from planner import parallel
from planner.errors import InvalidProblem

__all__ = [
    "METHODS",
    "OBJECTIVES",
    "REASONS",
    "FleetPlan",
    "Robot",
    "RoutePlan",
    "Target",
    "plan_fleet",
]

OBJECTIVES = ("total_distance", "makespan")
METHODS = ("ortools", "greedy", "brute_force")
REASONS = ("unreachable", "skills", "max_targets", "max_distance", "time_limit")


@dataclass(frozen=True)
class _Search:
    """One OR-Tools search: how the first solution is found and improved."""

    first_solution: str  # FirstSolutionStrategy name
    metaheuristic: str  # LocalSearchMetaheuristic name
    warm_start: bool  # start from the greedy routes instead of the first solution strategy


# Default OR-Tools searches per objective, tuned with bench/planning.py on seeded
# terrain-like instances up to 10 robots x 100 targets and on the random small
# cases of tests/planner/test_fleet.py.  Large problems run the first search
# for the whole time limit; problems of at most _PORTFOLIO_MAX_TARGETS targets
# split the time between all of them (each converges in a fraction of it, and
# different starts escape different local optima) and keep the best plan.
# For makespan the span landscape is flat and a cheapest-arc start (one long
# route) takes the local search too long to spread out: the greedy routes are a
# balanced start, and tabu search moves along plateaus where guided local
# search stalls.
_PORTFOLIO: dict[str, tuple[_Search, ...]] = {
    "total_distance": (
        _Search("PATH_CHEAPEST_ARC", "GUIDED_LOCAL_SEARCH", warm_start=False),
        _Search("PARALLEL_CHEAPEST_INSERTION", "TABU_SEARCH", warm_start=False),
        _Search("PARALLEL_CHEAPEST_INSERTION", "GUIDED_LOCAL_SEARCH", warm_start=True),
    ),
    "makespan": (
        _Search("PARALLEL_CHEAPEST_INSERTION", "TABU_SEARCH", warm_start=True),
        _Search("PARALLEL_CHEAPEST_INSERTION", "GUIDED_LOCAL_SEARCH", warm_start=False),
        _Search("PATH_CHEAPEST_ARC", "TABU_SEARCH", warm_start=False),
    ),
}
_PORTFOLIO_MAX_TARGETS = 12

# The search a helper process runs beside the default one (plan_fleet's workers): the
# portfolio's member at this index.  Total distance: the greedy routes improved by
# guided local search, whose local optima differ from the cheapest-arc start's (either
# alone was up to 2.8 % behind VROOM on some 5x50 and 10x100 instances, the better of
# the two within 0.9 %).  Makespan: the cheapest-arc start with tabu search, then the
# same capped rounds (it finds balanced plans the greedy start misses on a few 3x20
# and 5x50 instances).
_HELPER_SEARCH = 2
_HELPER_MARGIN_S = 0.05  # the helper stops this long before the deadline, and may be late by it

# Makespan on larger problems: the first searches get _TIGHTEN_AFTER of the time,
# then rounds of _TIGHTEN_ROUND of it each minimise total distance with every route
# capped at _TIGHTEN_FIRST of the best makespan (see _tighten_makespan).  Tuned
# with bench/planning.py --seeds 4 and further 5x50 seeds.
_TIGHTEN_AFTER = 0.4
_TIGHTEN_ROUND = 0.2
_TIGHTEN_FIRST = 0.97
_TIGHTEN_LAST = 0.999  # give up once the cap asks for less than this
_TIGHTEN_MAX_ROUNDS = 16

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
_BRUTE_FORCE_MAX_TARGETS = 9
_BRUTE_FORCE_MAX_ASSIGNMENTS = 2_000_000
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


# --------------------------------------------------------------------------- API


def plan_fleet(
    robot_to_target: ArrayLike,
    target_to_target: ArrayLike,
    target_to_end: ArrayLike | None,
    robots: Sequence[Robot],
    targets: Sequence[Target],
    *,
    objective: str = "total_distance",
    time_limit_s: float = 2.0,
    seed: int = 0,
    method: str = "ortools",
    first_solution: str | None = None,
    metaheuristic: str | None = None,
    solution_limit: int | None = None,
    workers: int = 1,
) -> FleetPlan:
    """Allocate targets to robots and order every route.

    Parameters
    ----------
    robot_to_target : (R, T) array_like of float
        Distance from the start of each robot to each target; ``np.inf`` where
        no path exists.
    target_to_target : (T, T) array_like of float
        Distance between targets (diagonal ignored); ``np.inf`` where no path
        exists.  May be asymmetric.
    target_to_end : (T, R) array_like of float or None
        Distance from each target to each robot's end point, read only in the
        columns of robots with ``has_end``; None when no robot has an end.
    robots : sequence of Robot
        At least one, unique ids.
    targets : sequence of Target
        Unique ids; may be empty.
    objective : {"total_distance", "makespan"}
        Minimise the sum of route distances, or the longest route duration
        (ties broken by the smaller total distance).
    time_limit_s : float
        Wall-time budget of the call, ``> 0``.  OR-Tools searches until it is
        spent or until ``0.25 + 0.02 * len(targets)`` seconds have passed,
        whichever comes first (small problems converge long before); the other
        methods ignore it.
    seed : int
        Accepted for the pluggable interface.  Every engine here is
        deterministic given the same amount of search (OR-Tools' routing
        search has no random seed; greedy and brute force break ties by
        index), so the seed changes nothing yet.
    method : {"ortools", "greedy", "brute_force"}
        OR-Tools routing (the default), a nearest-target greedy baseline, or
        exact enumeration (at most 9 targets; the test oracle).
    first_solution : str, optional
        OR-Tools ``FirstSolutionStrategy`` name, e.g. ``"SAVINGS"``.  Giving
        this or ``metaheuristic`` runs that one search for the whole time
        limit instead of the tuned default (see Notes).
    metaheuristic : str, optional
        OR-Tools ``LocalSearchMetaheuristic`` name, e.g. ``"TABU_SEARCH"``.
    solution_limit : int, optional
        Stop each OR-Tools search after this many solutions (``1``: the first
        solution only).
    workers : int
        Processes the default OR-Tools search may use, ``>= 1``.  With 2 or more,
        a problem of more than 12 targets also runs a search from another start
        in a helper process (:mod:`planner.parallel`) for the same time and keeps
        the better plan: a second core for a second local optimum.  The helper
        pool starts on first use, so the first such call may finish without the
        helper's answer.

    Returns
    -------
    FleetPlan
        One route per robot in input order, the unassigned targets with their
        reason, totals and timing.

    Raises
    ------
    InvalidProblem
        No robot, duplicate ids, a bad speed, bound or service time, arrays of
        the wrong shape, NaN or negative distances, an unknown objective or
        method, or too many targets for ``brute_force``.

    Notes
    -----
    Every target ends up in exactly one route or in ``unassigned``.  Served
    targets are maximised lexicographically by priority: a target is never
    dropped to make room for any number of lower priority ones, and among
    plans serving the same targets the objective decides.

    Reasons, decided in this order:

    - ``skills``: no robot holds all of the target's skills;
    - ``unreachable``: no skilled robot has a finite route through it
      (start -> ... -> target -> ... -> end, over finite legs), or no finite
      insertion into the final routes exists;
    - otherwise the target was dropped from the final routes.  If inserting it
      at its cheapest place in some skilled robot's route would break neither
      ``max_targets`` nor ``max_distance``, the reason is ``time_limit`` (the
      engine did not find the place; never the case for an optimal plan).
      Else the robot with the cheapest finite insertion decides: ``max_targets``
      if its route is full, ``max_distance`` otherwise.

    The default OR-Tools search, tuned on bench/planning.py: for
    ``total_distance`` the cheapest-arc first solution improved by guided
    local search; for ``makespan`` the greedy routes as first solution,
    improved by tabu search, for 40 % of the time, then rounds that minimise
    total distance with every route capped below the best makespan so far (the
    span objective alone is too flat for the local search to follow).  With
    ``workers`` > 1 a helper process runs, beside it, the greedy routes improved
    by guided local search (``total_distance``) or the cheapest-arc start with
    tabu search and the same rounds (``makespan``).  With at most 12 targets
    three different searches share the time limit and the best plan is kept.

    OR-Tools works on integers.  Distances are scaled by a power of two so the
    longest finite leg has about 2**30 units (fewer when many targets or
    priority levels must fit the int64 budget) and rounded *up*, so a route the
    solver accepts never exceeds ``max_distance`` in floats; a route within a
    few units of its bound may be rejected.  Dropping a target costs more than
    any set of routes, times its priority weight (when the lexicographic
    weights do not fit in int64, the weights fall back to the rank of the
    priority level, then to 1).  The makespan model keeps each robot's time
    (distance / speed + service time) in a time dimension whose global span is
    minimised, with the total distance as a strictly smaller secondary term.
    Reported distances and durations are recomputed from the float arrays.

    Reproducibility: validation, greedy, brute force and the reasons of a
    given set of routes are deterministic.  An OR-Tools search ended by the
    time limit is not: how far it gets depends on the machine and its load,
    so two runs may return different (equally valid) plans.  A search ended by
    ``solution_limit``, or by a ``"GREEDY_DESCENT"`` local optimum, before the
    time limit is reproducible.

    The routing model follows the OR-Tools vehicle routing library (Perron and
    Furnon, Google OR-Tools): one start depot per robot, a free dummy end node
    per open route, disjunctions for optional visits, guided local search
    (Voudouris and Tsang, 1999) and tabu search (Glover, 1989).

    Examples
    --------
    Two robots at opposite ends of a line, three targets between them:

    >>> import numpy as np
    >>> robots = [Robot("west"), Robot("east")]
    >>> targets = [Target("a"), Target("b"), Target("c")]
    >>> position = np.array([1.0, 2.0, 9.0])
    >>> robot_to_target = np.abs(np.array([[0.0], [10.0]]) - position)
    >>> target_to_target = np.abs(position[:, None] - position)
    >>> plan = plan_fleet(robot_to_target, target_to_target, None, robots, targets,
    ...                   time_limit_s=0.5)
    >>> [route.targets for route in plan.routes]
    [['a', 'b'], ['c']]
    >>> plan.total_distance
    3.0
    >>> plan_fleet(robot_to_target, target_to_target, None, robots, targets,
    ...            method="brute_force").total_distance
    3.0
    """
    t0 = time.perf_counter()
    if objective not in OBJECTIVES:
        raise InvalidProblem(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}",
                             {"field": "objective"})
    if method not in METHODS:
        raise InvalidProblem(f"method must be one of {list(METHODS)}, got {method!r}",
                             {"field": "method"})
    if not (isinstance(time_limit_s, int | float) and math.isfinite(time_limit_s)
            and time_limit_s > 0):
        raise InvalidProblem(f"time_limit_s must be a positive number, got {time_limit_s!r}",
                             {"field": "time_limit_s"})
    if solution_limit is not None and (not isinstance(solution_limit, int)
                                       or solution_limit < 1):
        raise InvalidProblem(f"solution_limit must be a positive integer, got {solution_limit!r}",
                             {"field": "solution_limit"})
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise InvalidProblem(f"workers must be a positive integer, got {workers!r}",
                             {"field": "workers"})
    if first_solution is not None:
        _enum(routing_enums_pb2.FirstSolutionStrategy.Value, first_solution, "first_solution")
    if metaheuristic is not None:
        _enum(routing_enums_pb2.LocalSearchMetaheuristic.Value, metaheuristic, "metaheuristic")
    prob = _validate(robot_to_target, target_to_target, target_to_end, robots, targets)
    if method == "brute_force":
        _check_brute_force_size(prob)

    used = method
    routes: list[list[int]] | None
    if method == "greedy":
        routes = _solve_greedy(prob, objective)
    elif method == "brute_force":
        routes = _solve_brute_force(prob, objective)
    else:
        if first_solution is None and metaheuristic is None:
            searches = _PORTFOLIO[objective]
        else:
            default = _PORTFOLIO[objective][0]
            searches = (_Search(first_solution or default.first_solution,
                                metaheuristic or default.metaheuristic, warm_start=False),)
        budget = min(float(time_limit_s), _search_budget(len(targets)))
        # past the portfolio: one search (and its makespan rounds), plus another one in
        # a helper process when there are workers for it
        large = (first_solution is None and metaheuristic is None
                 and len(targets) > _PORTFOLIO_MAX_TARGETS)
        helper = None
        if workers > 1 and large:
            until = time.time() + budget - (time.perf_counter() - t0) - _HELPER_MARGIN_S
            helper = parallel.submit(_helper_search, prob, objective,
                                     _PORTFOLIO[objective][_HELPER_SEARCH], until,
                                     solution_limit, helpers=workers - 1)
        if large and objective == "makespan":
            routes = _solve_makespan(prob, searches[0], start=t0, budget=budget,
                                     solution_limit=solution_limit)
        else:
            routes = _solve_portfolio(prob, objective, searches, deadline=t0 + budget,
                                      solution_limit=solution_limit)
        if helper is not None:
            wait = None if solution_limit is not None else \
                t0 + budget + _HELPER_MARGIN_S - time.perf_counter()
            other = parallel.result(helper, wait)
            if other is not None and (routes is None or _plan_key(prob, other, objective)
                                      < _plan_key(prob, routes, objective)):
                routes = other
        if routes is None:
            routes, used = _solve_greedy(prob, objective), "greedy"
    return _assemble(prob, robots, targets, routes, t0, used)


def _solve_makespan(prob: _Problem, search: _Search, *, start: float, budget: float,
                    solution_limit: int | None) -> list[list[int]] | None:
    """``search`` for ``_TIGHTEN_AFTER`` of the budget, then :func:`_tighten_makespan`."""
    routes = _solve_portfolio(prob, "makespan", (search,),
                              deadline=start + budget * _TIGHTEN_AFTER,
                              solution_limit=solution_limit)
    if routes is None:
        return None
    return _tighten_makespan(prob, routes, deadline=start + budget,
                             round_s=budget * _TIGHTEN_ROUND, solution_limit=solution_limit)


def _helper_search(prob: _Problem, objective: str, search: _Search, until: float,
                   solution_limit: int | None) -> list[list[int]] | None:
    """One search in a helper process, ending at wall-clock time ``until``.

    A helper that starts late (a cold pool, a busy one) searches for what is left
    and gives up at once when nothing is.
    """
    seconds = until - time.time()
    if seconds < 2 * _TIME_MARGIN_S:
        return None
    start = time.perf_counter()
    if objective == "makespan":
        return _solve_makespan(prob, search, start=start, budget=seconds,
                               solution_limit=solution_limit)
    return _solve_portfolio(prob, objective, (search,), deadline=start + seconds,
                            solution_limit=solution_limit)


def _search_budget(n_targets: int) -> float:
    """Seconds of search a problem of this size is given at most.

    ``time_limit_s`` is an upper bound, not a target: small problems converge in a
    fraction of a second, and a fleet asking for 3 targets should not wait 2 s.
    """
    return 0.25 + 0.02 * n_targets


# -------------------------------------------------------------------- validation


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


# ------------------------------------------------------------------ route costs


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


# ---------------------------------------------------------------------- OR-Tools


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


def _solve_portfolio(prob: _Problem, objective: str, searches: tuple[_Search, ...], *,
                     deadline: float, solution_limit: int | None) -> list[list[int]] | None:
    """Run the searches one after the other and keep the best plan (None if none found)."""
    if prob.n_targets > _PORTFOLIO_MAX_TARGETS:
        searches = searches[:1]
    best: list[list[int]] | None = None
    for k, search in enumerate(searches):
        now = time.perf_counter()
        share = now + (deadline - now) / (len(searches) - k)
        warm = _solve_greedy(prob, objective) if search.warm_start else None
        routes = _solve_ortools(prob, objective, deadline=share,
                                first_solution=search.first_solution,
                                metaheuristic=search.metaheuristic,
                                solution_limit=solution_limit, warm_start=warm)
        if routes is not None and (best is None or _plan_key(prob, routes, objective)
                                   < _plan_key(prob, best, objective)):
            best = routes
    return best


def _tighten_makespan(prob: _Problem, routes: list[list[int]], *, deadline: float,
                      round_s: float, solution_limit: int | None) -> list[list[int]]:
    """Shorten the longest route by solving for total distance under a duration cap.

    The span objective is flat: most moves leave the longest route as it is, so
    the local search has little to follow.  Minimising total distance while
    every route must finish within a cap below the current makespan is a
    problem OR-Tools' guided local search is good at, and any answer that
    serves everything is a shorter makespan.  Rounds alternate between a fresh
    start and the best plan cut down to the cap (its routes shortened from the
    end, the removed targets left for the search to place): different starts
    reach different plans.  A cap that cannot be met is relaxed halfway towards
    the current makespan.  Returns the best plan found (``routes`` itself when
    nothing beat it).
    """
    best, best_key = routes, _plan_key(prob, routes, "makespan")
    shrink = _TIGHTEN_FIRST
    for k in range(_TIGHTEN_MAX_ROUNDS):
        now = time.perf_counter()
        if deadline - now < _TIME_MARGIN_S + 0.02 or best_key[1] <= 0.0:
            break
        cap = best_key[1] * shrink
        candidate = _solve_ortools(prob, "total_distance", deadline=min(deadline, now + round_s),
                                   first_solution="PARALLEL_CHEAPEST_INSERTION",
                                   metaheuristic="GUIDED_LOCAL_SEARCH",
                                   solution_limit=solution_limit,
                                   warm_start=_cut_to(prob, best, cap) if k % 2 else None,
                                   duration_cap=cap)
        key = None if candidate is None else _plan_key(prob, candidate, "makespan")
        if candidate is not None and key is not None and key < best_key:
            best, best_key = candidate, key
        else:
            shrink = 0.5 * (1.0 + shrink)
            if shrink > _TIGHTEN_LAST:
                break
    return best


def _cut_to(prob: _Problem, routes: list[list[int]], cap: float) -> list[list[int]]:
    """``routes`` with targets taken off the end of each route until it lasts at most
    ``cap`` (the removed ones left unserved): a start that meets a duration cap."""
    out = []
    for r, route in enumerate(routes):
        kept = list(route)
        while kept and _route_duration(prob, r, kept, _route_distance(prob, r, kept)) > cap:
            kept.pop()
        out.append(kept)
    return out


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


# ------------------------------------------------------------------------ greedy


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


# ------------------------------------------------------------------- brute force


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
