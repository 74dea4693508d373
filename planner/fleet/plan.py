"""The one entry point of the fleet planner: :func:`plan_fleet`."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from numpy.typing import ArrayLike
from ortools.constraint_solver import routing_enums_pb2

from planner import parallel
from planner.errors import InvalidProblem
from planner.fleet.greedy import solve_greedy
from planner.fleet.model import OBJECTIVES, FleetPlan, FleetProblem, Robot, Shipment, Target
from planner.fleet.oracle import check_brute_force_size, solve_brute_force
from planner.fleet.ortools_model import enum_value
from planner.fleet.pyvrp_model import supports as pyvrp_supports
from planner.fleet.reasons import assemble_plan
from planner.fleet.search import (
    HELPER_MARGIN_S,
    HELPER_SEARCH,
    PORTFOLIO,
    PORTFOLIO_MAX_TARGETS,
    PYVRP_MARGIN_S,
    Search,
    helper_search,
    pyvrp_rounds,
    search_budget,
    solve_makespan,
    solve_portfolio,
    solve_pyvrp_search,
)
from planner.fleet.timing import plan_key, repair
from planner.fleet.validation import validate_problem

__all__ = ["METHODS", "plan_fleet"]


METHODS = ("auto", "pyvrp", "ortools", "greedy", "brute_force")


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
    method: str = "auto",
    shipments: Sequence[Shipment] = (),
    first_solution: str | None = None,
    metaheuristic: str | None = None,
    solution_limit: int | None = None,
    max_iterations: int | None = None,
    workers: int = 1,
) -> FleetPlan:
    """Allocate targets to robots and order every route.

    Parameters
    ----------
    robot_to_target : (R, T) array_like of float
        Distance from the start of each robot to each target; ``np.inf`` where
        no path exists.
    target_to_target : (T, T) or (P, T, T) array_like of float
        Distance between targets (diagonal ignored); ``np.inf`` where no path
        exists.  May be asymmetric.  With a profile axis robot ``r`` uses
        ``target_to_target[robots[r].profile]``.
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
        Wall-time budget of the call, ``> 0``.  The engines search until it is
        spent or until ``0.25 + 0.02 * len(targets)`` seconds have passed
        (PyVRP on a problem with windows, shifts, loads or shipments:
        ``0.25 + 0.05 * len(targets)``), whichever comes first (small problems
        converge long before); greedy and brute force ignore it.
    seed : int
        PyVRP's random seed (its searches in a helper process use ``seed + 1``
        and ``seed + 3``, the second round here ``seed + 2``).  The other engines
        are deterministic given the same amount of search (OR-Tools' routing
        search has no random seed; greedy and brute force break ties by
        index), so it changes nothing for them.
    method : {"auto", "pyvrp", "ortools", "greedy", "brute_force"}
        ``"auto"`` (the default): PyVRP for ``total_distance`` when it models
        the problem (no fixed prefixes; no ``max_targets`` beside shipments) and
        no OR-Tools option is given, OR-Tools otherwise.  Or one engine: PyVRP,
        OR-Tools routing, a nearest-target greedy baseline, or exact enumeration
        (at most 9 targets; the test oracle).
    shipments : sequence of Shipment
        Pairs of targets one robot serves, pickup first; both or neither.
    first_solution : str, optional
        OR-Tools ``FirstSolutionStrategy`` name, e.g. ``"SAVINGS"``.  Giving
        this or ``metaheuristic`` runs that one search for the whole time
        limit instead of the tuned default (see Notes).
    metaheuristic : str, optional
        OR-Tools ``LocalSearchMetaheuristic`` name, e.g. ``"TABU_SEARCH"``.
    solution_limit : int, optional
        Stop each OR-Tools search after this many solutions (``1``: the first
        solution only), or after ``FAILURES_PER_SOLUTION`` (40) times as many failed
        branches, where a small, tightly constrained problem stops yielding
        solutions.  The searches then end on their counts, not on the short budget
        small problems otherwise get: ``time_limit_s`` stays the upper bound.
    max_iterations : int, optional
        Stop the PyVRP search after this many iterations (or sooner, when a small
        problem has converged), in one process: like ``solution_limit`` for OR-Tools,
        the search ends on its count, not on the short budget, and ``time_limit_s``
        stays the upper bound.  A search so ended is reproducible.  The other engines
        ignore it.
    workers : int
        Processes the default search may use, ``>= 1``.  With 2 or more, a
        problem of more than 12 targets also runs a search in a helper process
        (:mod:`planner.parallel`) for the same time: PyVRP with other seeds, in
        two rounds (see Notes), or an OR-Tools search from another start, and
        keeps the better plan: a second core for a second local optimum.  The
        helper pool starts on first use, so the first such call may finish
        without the helper's answer.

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

    Fixed targets are never dropped: each robot's route starts with its
    ``fixed`` targets in order (a prefix that breaks a rule on its own is
    InvalidProblem).  A shipment's two targets are served by one robot, pickup
    first, or both are unassigned with one reason.

    Reasons, decided in this order (:data:`REASONS`):

    - ``skills``: no robot holds all of the target's skills;
    - ``unreachable``: no skilled robot has a finite route through it over
      its own profile (start -> ... -> target -> ... -> end, over finite
      legs), or no finite insertion into the final routes exists;
    - otherwise the target (a shipment: both of its targets, in order) was
      dropped from the final routes.  If inserting it at some place after the
      fixed prefix of some candidate robot's route breaks no rule, the reason
      is ``time_limit`` (the engine did not find the place; never the case
      for an optimal plan).  Else the robot with the cheapest finite
      insertion decides: the first of ``max_targets``, ``capacity``,
      ``time_window``, ``shift``, ``max_distance`` that every insertion into
      its route breaks, or else the first that its cheapest insertion breaks.
      On a problem without windows, shifts and loads this is ``max_targets``
      when its route is full and ``max_distance`` otherwise.

    Time (:mod:`planner.fleet.timing`): a route leaves at its shift start,
    waits at a target for the first of its windows still open on arrival, and
    its departure is then delayed as far as the waiting allows; duration is
    end minus start.

    PyVRP (Wouda, Lan and Kool, 2024) models total distance with every rule
    but fixed prefixes: one vehicle type per robot, a routing profile per
    (surface, speed, skill set), client groups for several windows, prize
    collecting when not everything may fit.  Its search ends 40 ms before
    the time it is given (see ``time_limit_s``) is up, building the model
    included, which leaves the rest for reading the answer.  With
    ``workers`` > 1 (and more than 12 targets) it runs in two rounds beside a
    helper process: each process searches with its own seed for half of the
    time, then both start again from the better of the two plans with fresh
    seeds.  The best plan found, and never worse than the
    greedy routes, is kept.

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
    if max_iterations is not None and (not isinstance(max_iterations, int)
                                       or isinstance(max_iterations, bool)
                                       or max_iterations < 1):
        raise InvalidProblem(f"max_iterations must be a positive integer, got "
                             f"{max_iterations!r}", {"field": "max_iterations"})
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise InvalidProblem(f"workers must be a positive integer, got {workers!r}",
                             {"field": "workers"})
    if first_solution is not None:
        enum_value(routing_enums_pb2.FirstSolutionStrategy.Value, first_solution, "first_solution")
    if metaheuristic is not None:
        enum_value(routing_enums_pb2.LocalSearchMetaheuristic.Value, metaheuristic, "metaheuristic")
    prob = validate_problem(robot_to_target, target_to_target, target_to_end, robots, targets,
                     shipments)
    if method == "brute_force":
        check_brute_force_size(prob)
    if method == "pyvrp" and not pyvrp_supports(prob, objective):
        raise InvalidProblem("method 'pyvrp' plans total_distance without fixed targets (and "
                             "without max_targets beside shipments); use 'ortools'",
                             {"field": "method"})
    chosen = first_solution is not None or metaheuristic is not None  # a search named
    tuned = chosen or solution_limit is not None
    if method == "auto":
        method = "pyvrp" if not tuned and pyvrp_supports(prob, objective) else "ortools"

    used = method
    routes: list[list[int]] | None
    if method == "greedy":
        routes = solve_greedy(prob, objective)
    elif method == "brute_force":
        routes = solve_brute_force(prob, objective)
    elif method == "pyvrp":
        routes, used = _plan_pyvrp(prob, t0, float(time_limit_s), seed, workers,
                                   max_iterations)
    else:
        if first_solution is None and metaheuristic is None:
            searches = PORTFOLIO[objective]
        else:
            default = PORTFOLIO[objective][0]
            searches = (Search(first_solution or default.first_solution,
                                metaheuristic or default.metaheuristic, warm_start=False),)
        # a search bounded by its solution count runs to it (time_limit_s stays the cap);
        # otherwise small problems get the short budget they converge in
        budget = float(time_limit_s) if solution_limit is not None else \
            min(float(time_limit_s), search_budget(len(targets)))
        # past the portfolio: one search (and its makespan rounds), plus another one in
        # a helper process when there are workers for it
        large = (first_solution is None and metaheuristic is None
                 and len(targets) > PORTFOLIO_MAX_TARGETS)
        helper = None
        if workers > 1 and large:
            until = time.time() + budget - (time.perf_counter() - t0) - HELPER_MARGIN_S
            helper = parallel.submit(helper_search, prob, objective,
                                     PORTFOLIO[objective][HELPER_SEARCH], until,
                                     solution_limit, helpers=workers - 1)
        # the span objective alone misleads on a timed problem (waiting counts): the
        # capped rounds measure each route's own span
        if objective == "makespan" and (large or (prob.timed and not chosen)):
            routes = solve_makespan(prob, searches[0], start=t0, budget=budget,
                                     solution_limit=solution_limit)
        else:
            routes = solve_portfolio(prob, objective, searches, deadline=t0 + budget,
                                      solution_limit=solution_limit)
        if helper is not None:
            wait = None if solution_limit is not None else \
                t0 + budget + HELPER_MARGIN_S - time.perf_counter()
            other = parallel.result(helper, wait)
            if other is not None and (routes is None or plan_key(prob, other, objective)
                                      < plan_key(prob, routes, objective)):
                routes = other
        if routes is None:
            routes, used = solve_greedy(prob, objective), "greedy"
    return assemble_plan(prob, robots, targets, repair(prob, routes), t0, used)


def _constrained_budget(n_targets: int) -> float:
    """Seconds of PyVRP search on a problem with windows, shifts, loads or shipments at
    most: they converge more slowly than plain routing (5.25 s at 100 targets)."""
    return 0.25 + 0.05 * n_targets


def _plan_pyvrp(prob: FleetProblem, t0: float, time_limit_s: float, seed: int,
                workers: int, max_iterations: int | None = None
                ) -> tuple[list[list[int]], str]:
    """PyVRP (in two rounds beside a helper process when there are workers for it and
    no ``max_iterations``), kept only when it beats the greedy routes."""
    if max_iterations is not None:  # ended by its count; the time limit only caps it
        budget = time_limit_s
    else:
        budget = min(time_limit_s, search_budget(prob.n_targets) if prob.plain
                     else _constrained_budget(prob.n_targets))
    deadline = t0 + budget - PYVRP_MARGIN_S
    greedy: list[list[int]] = []

    def run_greedy() -> None:
        greedy.extend(solve_greedy(prob, "total_distance"))

    if workers > 1 and prob.n_targets > PORTFOLIO_MAX_TARGETS and max_iterations is None:
        first, second = pyvrp_rounds(prob, deadline=deadline, seed=seed,
                                      helpers=workers - 1, before=run_greedy)
        candidates = first + second
    else:
        run_greedy()
        routes = solve_pyvrp_search(prob, deadline=deadline, seed=seed,
                                    max_iterations=max_iterations)
        candidates = [] if routes is None else [repair(prob, routes)]
    best, used = greedy, "greedy"
    for routes in candidates:
        if plan_key(prob, routes, "total_distance") < plan_key(prob, best, "total_distance"):
            best, used = routes, "pyvrp"
    return best, used
