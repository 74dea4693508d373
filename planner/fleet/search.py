"""The default searches: PyVRP, the OR-Tools portfolio, makespan tightening and the helper
searches."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from planner import parallel
from planner.fleet.greedy import solve_greedy
from planner.fleet.model import TIME_MARGIN_S, FleetProblem
from planner.fleet.ortools_model import solve_ortools
from planner.fleet.pyvrp_model import PyvrpModel, build_model, search_model, solve_pyvrp
from planner.fleet.timing import plan_key, repair, route_distance, route_duration

__all__ = ["HELPER_MARGIN_S", "HELPER_SEARCH", "PORTFOLIO", "PORTFOLIO_MAX_TARGETS",
           "PYVRP_MARGIN_S", "Search", "helper_search", "pyvrp_rounds", "search_budget",
           "solve_makespan", "solve_portfolio", "solve_pyvrp_search", "tighten_makespan"]


@dataclass(frozen=True)
class Search:
    """One OR-Tools search: how the first solution is found and improved."""

    first_solution: str  # FirstSolutionStrategy name
    metaheuristic: str  # LocalSearchMetaheuristic name
    warm_start: bool  # start from the greedy routes instead of the first solution strategy


# Default OR-Tools searches per objective, tuned with bench/planning.py on seeded
# terrain-like instances up to 10 robots x 100 targets and on the random small
# cases of tests/planner/fleet/test_fleet.py.  Large problems run the first search
# for the whole time limit; problems of at most PORTFOLIO_MAX_TARGETS targets
# split the time between all of them (each converges in a fraction of it, and
# different starts escape different local optima) and keep the best plan.
# For makespan the span landscape is flat and a cheapest-arc start (one long
# route) takes the local search too long to spread out: the greedy routes are a
# balanced start, and tabu search moves along plateaus where guided local
# search stalls.
PORTFOLIO: dict[str, tuple[Search, ...]] = {
    "total_distance": (
        Search("PATH_CHEAPEST_ARC", "GUIDED_LOCAL_SEARCH", warm_start=False),
        Search("PARALLEL_CHEAPEST_INSERTION", "TABU_SEARCH", warm_start=False),
        Search("PARALLEL_CHEAPEST_INSERTION", "GUIDED_LOCAL_SEARCH", warm_start=True),
    ),
    "makespan": (
        Search("PARALLEL_CHEAPEST_INSERTION", "TABU_SEARCH", warm_start=True),
        Search("PARALLEL_CHEAPEST_INSERTION", "GUIDED_LOCAL_SEARCH", warm_start=False),
        Search("PATH_CHEAPEST_ARC", "TABU_SEARCH", warm_start=False),
    ),
}


PORTFOLIO_MAX_TARGETS = 12


# The search a helper process runs beside the default one (plan_fleet's workers): the
# portfolio's member at this index.  Total distance: the greedy routes improved by
# guided local search, whose local optima differ from the cheapest-arc start's (either
# alone was up to 2.8 % behind VROOM on some 5x50 and 10x100 instances, the better of
# the two within 0.9 %).  Makespan: the cheapest-arc start with tabu search, then the
# same capped rounds (it finds balanced plans the greedy start misses on a few 3x20
# and 5x50 instances).
HELPER_SEARCH = 2


HELPER_MARGIN_S = 0.05  # the helper stops this long before the deadline, and may be late by it


# Makespan on larger problems: the first searches get _TIGHTEN_AFTER of the time,
# then rounds of _TIGHTEN_ROUND of it each minimise total distance with every route
# capped at _TIGHTEN_FIRST of the best makespan (see tighten_makespan).  Tuned
# with bench/planning.py --seeds 4 and further 5x50 seeds.
_TIGHTEN_AFTER = 0.4


_TIGHTEN_ROUND = 0.2


_TIGHTEN_FIRST = 0.97


_TIGHTEN_LAST = 0.999  # give up once the cap asks for less than this


_TIGHTEN_MAX_ROUNDS = 16


def solve_makespan(prob: FleetProblem, search: Search, *, start: float, budget: float,
                    solution_limit: int | None) -> list[list[int]] | None:
    """``search`` for ``_TIGHTEN_AFTER`` of the budget, then :func:`tighten_makespan`."""
    routes = solve_portfolio(prob, "makespan", (search,),
                              deadline=start + budget * _TIGHTEN_AFTER,
                              solution_limit=solution_limit)
    if routes is None:
        return None
    return tighten_makespan(prob, routes, deadline=start + budget,
                             round_s=budget * _TIGHTEN_ROUND, solution_limit=solution_limit)


def helper_search(prob: FleetProblem, objective: str, search: Search, until: float,
                   solution_limit: int | None) -> list[list[int]] | None:
    """One search in a helper process, ending at wall-clock time ``until``.

    A helper that starts late (a cold pool, a busy one) searches for what is left
    and gives up at once when nothing is.
    """
    seconds = until - time.time()
    if seconds < 2 * TIME_MARGIN_S:
        return None
    start = time.perf_counter()
    if objective == "makespan":
        return solve_makespan(prob, search, start=start, budget=seconds,
                               solution_limit=solution_limit)
    return solve_portfolio(prob, objective, (search,), deadline=start + seconds,
                            solution_limit=solution_limit)


def search_budget(n_targets: int) -> float:
    """Seconds of search a problem of this size is given at most.

    ``time_limit_s`` is an upper bound, not a target: small problems converge in a
    fraction of a second, and a fleet asking for 3 targets should not wait 2 s.
    """
    return 0.25 + 0.02 * n_targets


def solve_portfolio(prob: FleetProblem, objective: str, searches: tuple[Search, ...], *,
                     deadline: float, solution_limit: int | None) -> list[list[int]] | None:
    """Run the searches one after the other and keep the best plan (None if none found)."""
    if prob.n_targets > PORTFOLIO_MAX_TARGETS:
        searches = searches[:1]
    best: list[list[int]] | None = None
    for k, search in enumerate(searches):
        now = time.perf_counter()
        share = now + (deadline - now) / (len(searches) - k)
        warm = solve_greedy(prob, objective) if search.warm_start else None
        routes = solve_ortools(prob, objective, deadline=share,
                                first_solution=search.first_solution,
                                metaheuristic=search.metaheuristic,
                                solution_limit=solution_limit, warm_start=warm)
        if routes is not None:
            routes = repair(prob, routes)
        if routes is not None and (best is None or plan_key(prob, routes, objective)
                                   < plan_key(prob, best, objective)):
            best = routes
    return best


def tighten_makespan(prob: FleetProblem, routes: list[list[int]], *, deadline: float,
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
    best, best_key = routes, plan_key(prob, routes, "makespan")
    shrink = _TIGHTEN_FIRST
    for k in range(_TIGHTEN_MAX_ROUNDS):
        now = time.perf_counter()
        if deadline - now < TIME_MARGIN_S + 0.02 or best_key[1] <= 0.0:
            break
        cap = best_key[1] * shrink
        candidate = solve_ortools(prob, "total_distance", deadline=min(deadline, now + round_s),
                                   first_solution="PARALLEL_CHEAPEST_INSERTION",
                                   metaheuristic="GUIDED_LOCAL_SEARCH",
                                   solution_limit=solution_limit,
                                   warm_start=_cut_to(prob, best, cap) if k % 2 else None,
                                   duration_cap=cap)
        if candidate is not None:
            candidate = repair(prob, candidate)
        key = None if candidate is None else plan_key(prob, candidate, "makespan")
        if candidate is not None and key is not None and key < best_key:
            best, best_key = candidate, key
        else:
            shrink = 0.5 * (1.0 + shrink)
            if shrink > _TIGHTEN_LAST:
                break
    return best


def _cut_to(prob: FleetProblem, routes: list[list[int]], cap: float) -> list[list[int]]:
    """``routes`` with targets taken off the end of each route until it lasts at most
    ``cap`` (the removed ones left unserved): a start that meets a duration cap."""
    out = []
    for r, route in enumerate(routes):
        kept = list(route)
        while len(kept) > len(prob.fixed[r]) and \
                route_duration(prob, r, kept, route_distance(prob, r, kept)) > cap:
            kept.pop()
        out.append(kept)
    return repair(prob, out)


def solve_pyvrp_search(prob: FleetProblem, *, deadline: float, seed: int,
                        max_iterations: int | None = None) -> list[list[int]] | None:
    """PyVRP until ``deadline`` (or convergence on a small problem, or
    ``max_iterations``)."""
    return solve_pyvrp(prob, deadline=deadline, seed=seed,
                        no_improvement=_pyvrp_patience(prob.n_targets),
                        max_iterations=max_iterations)


def _pyvrp_patience(n_targets: int) -> int | None:
    """Iterations without improvement after which a small problem is taken as solved."""
    return None if n_targets > PORTFOLIO_MAX_TARGETS else 2000 + 200 * n_targets


# PyVRP in two processes (plan_fleet's workers) runs two rounds: each process searches
# with its own seed for _PYVRP_FIRST_ROUND of the time, then both restart from the
# better of the two plans with fresh seeds.  Measured with PyVRP 0.14 on seeded
# bench/planning.py-style instances that are not the benchmark's: on 16 plain 10x100
# ones (32 runs of each variant) the better of two independent 1.9 s searches was the
# best plan found in 84 % of the runs (worst +0.28 %), two rounds split at 50 % or 65 %
# in 97 % (worst +0.16 %, +0.11 %); three rounds (40/30/30 %) did no better.  On 12
# windowed ones (R, C, RC; 4.9 s) two rounds beat two independent searches (mean
# +0.00 % against +0.14 % behind the best found) and a split at 45 % did better than
# at 60 % or 75 % (mean +0.05 %, +0.10 %, +0.14 %, mostly on RC; a small sample).
_PYVRP_FIRST_ROUND = 0.5


PYVRP_MARGIN_S = 0.04  # PyVRP's searches end this long before the budget: collecting,
# checking and assembling the plans take about 10 ms, 20 ms on a loaded machine


_PYVRP_GRACE_S = 0.02  # how long the caller waits for a helper's round past its end


def _helper_pyvrp(prob: FleetProblem, until: float, seed: int,
                  initial: list[list[int]] | None) -> list[list[int]] | None:
    """PyVRP with another seed in a helper process until wall-clock time ``until``,
    from ``initial`` routes when given."""
    seconds = until - time.time()
    if seconds < 2 * TIME_MARGIN_S:
        return None
    return solve_pyvrp(prob, deadline=time.perf_counter() + seconds, seed=seed,
                        initial=initial)


def pyvrp_rounds(prob: FleetProblem, *, deadline: float, seed: int, helpers: int,
                  before: Callable[[], None] = lambda: None
                  ) -> tuple[list[list[list[int]]], list[list[list[int]]]]:
    """PyVRP here and in a helper process until ``deadline``, in two rounds (see
    ``_PYVRP_FIRST_ROUND``); returns the plans found in each round (repaired).

    In the first round the two searches have seeds ``seed`` and ``seed + 1``; both
    searches of the second (``seed + 2`` and ``seed + 3``) start from the better plan
    of the first.  ``before`` runs here once the helper's first round is under way
    (the caller's own work).  A helper that is late or fails costs its plan only.
    """
    now = time.perf_counter()
    middle = now + _PYVRP_FIRST_ROUND * (deadline - now)
    helper = parallel.submit(_helper_pyvrp, prob, _wall(middle), seed + 1, None,
                             helpers=helpers)
    before()
    model = build_model(prob)
    if model is None:  # not expressible (the helper finds that out too)
        return [], []
    first = _round(prob, model, helper, until=middle, seed=seed, start=None)
    start = min(first, key=lambda routes: plan_key(prob, routes, "total_distance")) \
        if first else None
    helper = parallel.submit(_helper_pyvrp, prob, _wall(deadline), seed + 3, start,
                             helpers=helpers)
    return first, _round(prob, model, helper, until=deadline, seed=seed + 2, start=start)


def _round(prob: FleetProblem, model: PyvrpModel, helper: Future[Any] | None, *, until: float,
           seed: int, start: list[list[int]] | None) -> list[list[list[int]]]:
    """This process's search of a round, then the helper's plan if it arrives in time."""
    plans = [search_model(model, deadline=until, seed=seed, initial=start)]
    if helper is not None:
        plans.append(parallel.result(helper, until + _PYVRP_GRACE_S - time.perf_counter()))
    return [repair(prob, routes) for routes in plans if routes is not None]


def _wall(at: float) -> float:
    """``time.perf_counter()`` value ``at`` as wall-clock time (helpers have their own
    counters)."""
    return time.time() + (at - time.perf_counter())
