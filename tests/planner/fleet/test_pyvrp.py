"""PyVRP's deadline and its two rounds beside a helper process (the plans of
``plan_fleet`` with ``workers=2`` are checked in test_constraints.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner.fleet import Robot, Target
from planner.fleet.model import FleetProblem
from planner.fleet.pyvrp_model import solve_pyvrp
from planner.fleet.search import pyvrp_rounds
from planner.fleet.timing import plan_key
from planner.fleet.validation import validate_problem


def _plain_problem(n_robots: int, n_targets: int, seed: int) -> tuple[FleetProblem, int]:
    """Robots and targets at random points of a square, distances with detours."""
    rng = np.random.default_rng([seed, n_robots, n_targets])
    points = rng.uniform(0.0, 100.0, (n_robots + n_targets, 2))
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    dist *= 1.0 + 0.2 * rng.random(dist.shape)
    robots = [Robot(f"r{r}") for r in range(n_robots)]
    targets = [Target(f"t{t}") for t in range(n_targets)]
    return validate_problem(dist[:n_robots, n_robots:], dist[n_robots:, n_robots:], None, robots,
                     targets), n_targets


def test_a_deadline_already_past_still_answers_the_first_local_search() -> None:
    # the deadline counts building the model; when nothing is left PyVRP answers the
    # local optimum it starts from, which serves every target of a plain problem
    prob, n_t = _plain_problem(3, 30, seed=0)
    routes = solve_pyvrp(prob, deadline=time.perf_counter(), seed=0)
    assert routes is not None
    assert sorted(t for route in routes for t in route) == list(range(n_t))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_second_round_starts_from_the_better_plan_of_the_first(seed: int) -> None:
    prob, n_t = _plain_problem(4, 40, seed)
    first, second = pyvrp_rounds(prob, deadline=time.perf_counter() + 0.8, seed=seed,
                                  helpers=1)
    assert first and second  # this process's own plan of each round at least
    for routes in first + second:
        assert sorted(t for route in routes for t in route) == list(range(n_t))
    best_first = min(plan_key(prob, routes, "total_distance")[1] for routes in first)
    # this process's second search starts from that plan and keeps its best
    assert plan_key(prob, second[0], "total_distance")[1] <= best_first * (1 + 1e-9)
