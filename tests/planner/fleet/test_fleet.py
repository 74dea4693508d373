"""Tests of :mod:`planner.fleet` against an exact oracle and hand-computed cases.

Every plan is checked by :func:`check_plan`, which recomputes distances from the
raw arrays and re-derives each unassigned reason from the rule documented in
:func:`planner.fleet.plan_fleet` without using the planner's helpers.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from numpy.testing import assert_allclose
from plan_checker import Case, check_fleet_plan

import planner.fleet.ortools_model as ortools_model
from planner.errors import InvalidProblem
from planner.fleet import REASONS, FleetPlan, Robot, Target, plan_fleet
from planner.fleet.greedy import solve_greedy
from planner.fleet.ortools_model import solve_ortools
from planner.fleet.search import tighten_makespan
from planner.fleet.timing import plan_key
from planner.fleet.validation import validate_problem

# Time for each OR-Tools call on the tiny random cases; they converge in a
# fraction of it.
TIME_LIMIT_S = 0.3
# Optimality against the brute force: OR-Tools searches end on their solution count
# (50 reach the optimum of every case below), so a loaded machine changes nothing;
# the time limit is only a backstop.
EXACT_SEARCH: dict[str, object] = {"method": "ortools", "solution_limit": 50,
                                   "time_limit_s": 120.0}
OBJECTIVES = ("total_distance", "makespan")
FEATURES = ("plain", "max_targets", "max_distance", "skills", "priority", "has_end", "speed",
            "service_time", "unreachable", "all")
RNG_SEEDS = (0, 1, 2)

Instance = tuple[np.ndarray, np.ndarray, "np.ndarray | None", list[Robot], list[Target]]

# ---------------------------------------------------------------- hand-computed

# Two robots at x=0 and x=10, targets a, b, c at x=1, 2, 9 (distances |x - x'|).
LINE_X = np.array([1.0, 2.0, 9.0])
LINE_ROBOT_TO_TARGET = np.abs(np.array([[0.0], [10.0]]) - LINE_X)
LINE_TARGET_TO_TARGET = np.abs(LINE_X[:, None] - LINE_X)
LINE_ROBOTS = [Robot("west"), Robot("east")]
LINE_TARGETS = [Target("a"), Target("b"), Target("c")]
# total_distance: west a, b (1 + 1), east c (1): 3.  makespan: the same plan, 2.
LINE_ROUTES = [["a", "b"], ["c"]]
LINE_TOTAL = 3.0
LINE_MAKESPAN = 2.0

# One robot at x=0 that must end at x=10; targets at x=3 and x=12:
# 0 -> 3 -> 12 -> 10 is 3 + 9 + 2 = 14 (the other order is 12 + 9 + 7 = 28).
END_X = np.array([3.0, 12.0])
END_ROBOT_TO_TARGET = np.abs(np.array([[0.0]]) - END_X)
END_TARGET_TO_TARGET = np.abs(END_X[:, None] - END_X)
END_TARGET_TO_END = np.abs(END_X[:, None] - np.array([[10.0]]))
END_DISTANCE = 14.0

# One robot at x=0 with max_distance 5, targets at x=2, 5, 6: 0 -> 2 -> 5 is exactly
# 5 (allowed); the target at 6 does not fit.
BOUND_X = np.array([2.0, 5.0, 6.0])
BOUND_ROBOT_TO_TARGET = np.abs(np.array([[0.0]]) - BOUND_X)
BOUND_TARGET_TO_TARGET = np.abs(BOUND_X[:, None] - BOUND_X)

# Makespan with speed and service: robots "slow" (speed 1) and "fast" (speed 2)
# at x=0; targets "near" at x=4 (service 1) and "far" at x=8.  Two plans reach
# makespan 5: slow takes near (4 + 1) and fast far (8 / 2), total 12; or fast
# takes both (8 / 2 + 1), total 8.  The secondary total distance picks the
# second.
SPEED_X = np.array([4.0, 8.0])
SPEED_ROBOT_TO_TARGET = np.abs(np.array([[0.0], [0.0]]) - SPEED_X)
SPEED_TARGET_TO_TARGET = np.abs(SPEED_X[:, None] - SPEED_X)
SPEED_ROBOTS = [Robot("slow", speed=1.0), Robot("fast", speed=2.0)]
SPEED_TARGETS = [Target("near", service_time=1.0), Target("far")]
SPEED_MAKESPAN = 5.0
SPEED_TOTAL = 8.0


# ------------------------------------------------------------------ the checker


def _leg_table(inst: Instance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rt, tt, te, robots, _ = inst
    n_t = tt.shape[0]
    end = np.zeros((n_t, len(robots)))
    for r, robot in enumerate(robots):
        if robot.has_end:
            assert te is not None
            end[:, r] = te[:, r]
    return np.asarray(rt, dtype=float), np.asarray(tt, dtype=float), end


def route_distance(inst: Instance, r: int, route: Sequence[int]) -> float:
    """Distance of ``route`` for robot ``r``, straight from the arrays."""
    rt, tt, end = _leg_table(inst)
    if not route:
        return 0.0
    total = rt[r, route[0]]
    for a, b in itertools.pairwise(route):
        total += tt[a, b]
    return float(total + end[route[-1], r])


def _reachable(inst: Instance, r: int, t: int) -> bool:
    """Is there a route of finite legs through target ``t`` for robot ``r``?"""
    rt, tt, end = _leg_table(inst)
    _, _, _, robots, targets = inst
    allowed = [set(x.skills) <= set(robots[r].skills) for x in targets]
    if not allowed[t]:
        return False

    def grow(seed: set[int], finite_arc: Callable[[int, int], bool]) -> set[int]:
        seen, todo = set(seed), list(seed)
        while todo:
            a = todo.pop()
            for b in range(len(targets)):
                if allowed[b] and b not in seen and finite_arc(a, b):
                    seen.add(b)
                    todo.append(b)
        return seen

    forward = grow({b for b in range(len(targets)) if allowed[b] and np.isfinite(rt[r, b])},
                   lambda a, b: bool(np.isfinite(tt[a, b])))
    if t not in forward:
        return False
    if not robots[r].has_end:
        return True
    backward = grow({b for b in range(len(targets)) if allowed[b] and np.isfinite(end[b, r])},
                    lambda a, b: bool(np.isfinite(tt[b, a])))
    return t in backward


def expected_reason(inst: Instance, routes: list[list[int]], t: int) -> str:
    """The documented rule, implemented from scratch."""
    _, _, _, robots, targets = inst
    if not any(set(targets[t].skills) <= set(r.skills) for r in robots):
        return "skills"
    candidates = [r for r in range(len(robots)) if _reachable(inst, r, t)]
    if not candidates:
        return "unreachable"
    best: tuple[float, int] | None = None
    for r in candidates:
        route = routes[r]
        base = route_distance(inst, r, route)
        inserted = min(route_distance(inst, r, [*route[:p], t, *route[p:]])
                       for p in range(len(route) + 1))
        robot = robots[r]
        full = robot.max_targets is not None and len(route) >= robot.max_targets
        too_long = robot.max_distance is not None and inserted > robot.max_distance
        if math.isfinite(inserted) and not full and not too_long:
            return "time_limit"
        if math.isfinite(inserted) and (best is None or inserted - base < best[0]):
            best = (inserted - base, r)
    if best is None:
        return "unreachable"
    robot = robots[best[1]]
    full = robot.max_targets is not None and len(routes[best[1]]) >= robot.max_targets
    return "max_targets" if full else "max_distance"


def check_plan(plan: FleetPlan, inst: Instance) -> tuple[tuple[int, ...], float, float]:
    """Assert every invariant of ``plan``; return (served per level, total, makespan)."""
    _, _, _, robots, targets = inst
    check_fleet_plan(plan, Case(*inst))  # the shared checker of every v1.1 rule
    assert [route.robot for route in plan.routes] == [r.id for r in robots]
    seen: list[int] = []
    durations = []
    for r, (route, robot) in enumerate(zip(plan.routes, robots, strict=True)):
        assert route.targets == [targets[t].id for t in route.target_indices]
        seen += route.target_indices
        for t in route.target_indices:
            assert set(targets[t].skills) <= set(robot.skills), (robot.id, targets[t].id)
        if robot.max_targets is not None:
            assert len(route.target_indices) <= robot.max_targets
        distance = route_distance(inst, r, route.target_indices)
        assert math.isfinite(distance)
        assert_allclose(route.distance, distance, rtol=1e-12, atol=1e-12)
        if robot.max_distance is not None:
            assert distance <= robot.max_distance
        duration = distance / robot.speed + sum(targets[t].service_time
                                                for t in route.target_indices)
        assert_allclose(route.duration, duration, rtol=1e-12, atol=1e-12)
        durations.append(duration)
    index_of = {x.id: t for t, x in enumerate(targets)}
    unassigned = {index_of[tid]: reason for tid, reason in plan.unassigned}
    assert len(unassigned) == len(plan.unassigned)
    assert sorted(seen + list(unassigned)) == list(range(len(targets)))
    routes = [route.target_indices for route in plan.routes]
    for t, reason in unassigned.items():
        assert reason in REASONS
        assert reason == expected_reason(inst, routes, t), (targets[t].id, reason)
    assert_allclose(plan.total_distance, sum(r.distance for r in plan.routes), rtol=1e-12)
    assert_allclose(plan.makespan, max(durations, default=0.0), rtol=1e-12)
    levels = sorted({x.priority for x in targets}, reverse=True)
    served = tuple(sum(1 for t in seen if targets[t].priority == level) for level in levels)
    return served, plan.total_distance, plan.makespan


# ------------------------------------------------------------ random instances


def make_instance(seed: int, feature: str, size: tuple[int, int] | None = None) -> Instance:
    """A seeded instance exercising ``feature``: up to 3 robots and 7 targets, or
    ``size`` (robots, targets)."""
    rng = np.random.default_rng([seed, FEATURES.index(feature)])
    on = {feature} if feature != "all" else set(FEATURES)
    n_r, n_t = int(rng.integers(1, 4)), int(rng.integers(2, 8))
    if size is not None:
        n_r, n_t = size
    points = rng.uniform(0.0, 10.0, (n_r + n_t, 2))
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    dist *= 1.0 + 0.2 * rng.random(dist.shape)  # detours; asymmetric
    ends = rng.uniform(0.0, 10.0, (n_r, 2))
    rt, tt = dist[:n_r, n_r:].copy(), dist[n_r:, n_r:].copy()
    te = np.linalg.norm(points[n_r:, None] - ends[None], axis=-1)
    if "unreachable" in on:
        component = rng.integers(0, 2, n_r + n_t) * (rng.random(n_r + n_t) < 0.3)
        split = component[:, None] != component[None]
        rt[split[:n_r, n_r:]] = np.inf
        tt[split[n_r:, n_r:]] = np.inf
        te[component[n_r:] != 0, :] = np.inf
        tt[rng.random(tt.shape) < 0.1] = np.inf  # single one-way gaps, not transitive
    robots = []
    for r in range(n_r):
        robots.append(Robot(
            f"r{r}",
            speed=float(rng.choice([0.5, 1.0, 2.0])) if "speed" in on else 1.0,
            max_targets=int(rng.integers(0, 4)) if "max_targets" in on and rng.random() < 0.7
            else None,
            max_distance=float(rng.uniform(4.0, 20.0)) if "max_distance" in on
            and rng.random() < 0.7 else None,
            skills=frozenset(s for s in "ab" if rng.random() < 0.5) if "skills" in on
            else frozenset(),
            has_end=bool(rng.random() < 0.6) if "has_end" in on else False))
    targets = [Target(
        f"t{t}",
        service_time=float(rng.uniform(0.0, 3.0)) if "service_time" in on else 0.0,
        priority=int(rng.integers(0, 3)) if "priority" in on else 0,
        skills=frozenset(s for s in "ab" if rng.random() < 0.3) if "skills" in on
        else frozenset()) for t in range(n_t)]
    has_end = any(r.has_end for r in robots)
    return rt, tt, (te if has_end else None), robots, targets


def _plan(inst: Instance, **options: object) -> FleetPlan:
    rt, tt, te, robots, targets = inst
    return plan_fleet(rt, tt, te, robots, targets, **options)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", RNG_SEEDS)
@pytest.mark.parametrize("feature", FEATURES)
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_ortools_matches_brute_force(objective: str, feature: str, seed: int) -> None:
    inst = make_instance(seed, feature)
    exact = check_plan(_plan(inst, objective=objective, method="brute_force"), inst)
    plan = _plan(inst, objective=objective, **EXACT_SEARCH)
    assert plan.method == "ortools"
    found = check_plan(plan, inst)
    assert found[0] == exact[0], "served targets per priority level"
    if objective == "total_distance":
        assert_allclose(found[1], exact[1], rtol=1e-6, atol=1e-9)
    else:
        assert_allclose(found[2], exact[2], rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("seed", RNG_SEEDS)
@pytest.mark.parametrize("feature", FEATURES)
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_greedy_and_brute_force_invariants(objective: str, feature: str, seed: int) -> None:
    inst = make_instance(seed, feature)
    exact = _plan(inst, objective=objective, method="brute_force")
    greedy = _plan(inst, objective=objective, method="greedy")
    best, mine = check_plan(exact, inst), check_plan(greedy, inst)
    assert all(reason != "time_limit" for _, reason in exact.unassigned)  # optimal: no gaps
    assert mine[0] <= best[0]  # lexicographic: the oracle serves at least as much
    if mine[0] == best[0]:
        column = 1 if objective == "total_distance" else 2
        assert mine[column] >= best[column] - 1e-9


# ------------------------------------------------------------- hand-computed


@pytest.mark.parametrize("method", ["ortools", "greedy", "brute_force"])
def test_line(method: str) -> None:
    plan = plan_fleet(LINE_ROBOT_TO_TARGET, LINE_TARGET_TO_TARGET, None, LINE_ROBOTS,
                      LINE_TARGETS, method=method, time_limit_s=TIME_LIMIT_S)
    assert [r.targets for r in plan.routes] == LINE_ROUTES
    assert_allclose(plan.total_distance, LINE_TOTAL)
    assert_allclose(plan.makespan, LINE_MAKESPAN)
    assert plan.unassigned == []


@pytest.mark.parametrize("method", ["ortools", "brute_force"])
def test_line_makespan(method: str) -> None:
    plan = plan_fleet(LINE_ROBOT_TO_TARGET, LINE_TARGET_TO_TARGET, None, LINE_ROBOTS,
                      LINE_TARGETS, objective="makespan", method=method,
                      time_limit_s=TIME_LIMIT_S)
    assert_allclose(plan.makespan, LINE_MAKESPAN)
    assert_allclose(plan.total_distance, LINE_TOTAL)  # the secondary term


@pytest.mark.parametrize("method", ["ortools", "brute_force"])
def test_fixed_end(method: str) -> None:
    plan = plan_fleet(END_ROBOT_TO_TARGET, END_TARGET_TO_TARGET, END_TARGET_TO_END,
                      [Robot("r", has_end=True)], [Target("p"), Target("q")], method=method,
                      time_limit_s=TIME_LIMIT_S)
    assert plan.routes[0].targets == ["p", "q"]
    assert_allclose(plan.routes[0].distance, END_DISTANCE)


@pytest.mark.parametrize("method", ["ortools", "greedy", "brute_force"])
def test_max_distance_bound_is_inclusive(method: str) -> None:
    plan = plan_fleet(BOUND_ROBOT_TO_TARGET, BOUND_TARGET_TO_TARGET, None,
                      [Robot("r", max_distance=5.0)], [Target("x2"), Target("x5"), Target("x6")],
                      method=method, time_limit_s=TIME_LIMIT_S)
    inst = (BOUND_ROBOT_TO_TARGET, BOUND_TARGET_TO_TARGET, None, [Robot("r", max_distance=5.0)],
            [Target("x2"), Target("x5"), Target("x6")])
    check_plan(plan, inst)
    assert plan.routes[0].targets == ["x2", "x5"]
    assert plan.unassigned == [("x6", "max_distance")]


@pytest.mark.parametrize("method", ["ortools", "greedy", "brute_force"])
def test_priority_is_dropped_last(method: str) -> None:
    robots = [Robot("r", max_targets=1)]
    targets = [Target("near", priority=0), Target("far", priority=5)]
    plan = plan_fleet(np.array([[1.0, 9.0]]), np.array([[0.0, 8.0], [8.0, 0.0]]), None, robots,
                      targets, method=method, time_limit_s=TIME_LIMIT_S)
    assert plan.routes[0].targets == ["far"]
    assert plan.unassigned == [("near", "max_targets")]


@pytest.mark.parametrize("method", ["ortools", "greedy", "brute_force"])
def test_skills_and_unreachable(method: str) -> None:
    robots = [Robot("plain"), Robot("armed", skills=frozenset({"arm"}))]
    targets = [Target("lift", skills=frozenset({"arm"})),
               Target("weld", skills=frozenset({"torch"})), Target("island"), Target("easy")]
    inf = np.inf
    rt = np.array([[1.0, 1.0, inf, 1.0], [5.0, 1.0, inf, 5.0]])
    tt = np.array([[0.0, 1.0, inf, 4.0], [1.0, 0.0, inf, 1.0], [inf, inf, 0.0, inf],
                   [4.0, 1.0, inf, 0.0]])
    plan = plan_fleet(rt, tt, None, robots, targets, method=method, time_limit_s=TIME_LIMIT_S)
    check_plan(plan, (rt, tt, None, robots, targets))
    assert plan.routes[1].targets == ["lift"]
    assert plan.routes[0].targets == ["easy"]
    assert dict(plan.unassigned) == {"weld": "skills", "island": "unreachable"}


@pytest.mark.parametrize("method", ["ortools", "brute_force"])
def test_speed_and_service_time_makespan(method: str) -> None:
    plan = plan_fleet(SPEED_ROBOT_TO_TARGET, SPEED_TARGET_TO_TARGET, None, SPEED_ROBOTS,
                      SPEED_TARGETS, objective="makespan", method=method,
                      time_limit_s=TIME_LIMIT_S)
    assert_allclose(plan.makespan, SPEED_MAKESPAN)
    assert_allclose(plan.total_distance, SPEED_TOTAL)
    assert plan.routes[1].targets == ["near", "far"]


@pytest.mark.parametrize("method", ["ortools", "greedy", "brute_force"])
def test_no_targets(method: str) -> None:
    plan = plan_fleet(np.zeros((2, 0)), np.zeros((0, 0)), None, [Robot("a"), Robot("b")], [],
                      method=method)
    assert [r.targets for r in plan.routes] == [[], []]
    assert plan.total_distance == 0.0
    assert plan.makespan == 0.0


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_one_robot_one_target(objective: str) -> None:
    plan = plan_fleet([[2.5]], [[0.0]], [[1.5]], [Robot("r", has_end=True, speed=2.0)],
                      [Target("t", service_time=1.0)], objective=objective)
    assert plan.routes[0].targets == ["t"]
    assert_allclose([plan.total_distance, plan.makespan], [4.0, 3.0])


def test_one_target_goes_to_the_closer_feasible_robot() -> None:
    robots = [Robot("far"), Robot("near", max_distance=1.0), Robot("mid")]
    plan = plan_fleet([[9.0], [2.0], [3.0]], [[0.0]], None, robots, [Target("t")])
    assert [r.targets for r in plan.routes] == [[], [], ["t"]]


def test_regression_idle_robot_with_end_does_not_move() -> None:
    # The start -> end arc of an unused vehicle costs nothing, and its route
    # distance is 0, not the start -> end distance.
    robots = [Robot("a"), Robot("b", has_end=True)]
    plan = plan_fleet([[1.0], [50.0]], [[0.0]], [[1.0, 50.0]], robots, [Target("t")],
                      time_limit_s=TIME_LIMIT_S)
    assert plan.routes[1].targets == []
    assert plan.routes[1].distance == 0.0
    assert plan.total_distance == 1.0


@pytest.mark.parametrize("scale", [1e-200, 1e-3, 1e6, 1e200])
def test_huge_and_tiny_values(scale: float) -> None:
    plan = plan_fleet(LINE_ROBOT_TO_TARGET * scale, LINE_TARGET_TO_TARGET * scale, None,
                      [Robot("west", max_distance=1e300), Robot("east")], LINE_TARGETS,
                      time_limit_s=TIME_LIMIT_S)
    assert [r.targets for r in plan.routes] == LINE_ROUTES
    assert_allclose(plan.total_distance, LINE_TOTAL * scale)


def test_regression_max_distance_far_above_the_legs() -> None:
    # max_distance * scale overflowed to inf before the cap was taken.
    robots = [Robot("r", max_distance=1e308), Robot("s", max_distance=1e308)]
    plan = plan_fleet([[1.0, 5.0], [5.0, 1.0]], [[0.0, 3.0], [3.0, 0.0]], None, robots,
                      [Target("t"), Target("u")], time_limit_s=TIME_LIMIT_S)
    assert [r.targets for r in plan.routes] == [["t"], ["u"]]


def test_many_priority_levels_fit_int64() -> None:
    # 70 distinct priorities: lexicographic weights would need 2**70; the
    # planner compresses them and still serves the highest ones.
    n = 70
    x = np.arange(1.0, n + 1.0)
    targets = [Target(f"t{i}", priority=i) for i in range(n)]
    plan = plan_fleet(x[None, :], np.abs(x[:, None] - x), None, [Robot("r", max_targets=3)],
                      targets, time_limit_s=1.0)
    assert sorted(plan.routes[0].targets) == ["t67", "t68", "t69"]
    assert all(reason == "max_targets" for _, reason in plan.unassigned)


def test_regression_many_speeds_use_callbacks(monkeypatch: pytest.MonkeyPatch) -> None:
    # Too many distinct speeds for one time matrix each: Python transit callbacks.
    monkeypatch.setattr(ortools_model, "_MAX_MATRIX_ENTRIES", 0)
    plan = plan_fleet(SPEED_ROBOT_TO_TARGET, SPEED_TARGET_TO_TARGET, None, SPEED_ROBOTS,
                      SPEED_TARGETS, objective="makespan", time_limit_s=TIME_LIMIT_S)
    assert_allclose(plan.makespan, SPEED_MAKESPAN)


@pytest.mark.parametrize("seed", RNG_SEEDS)
@pytest.mark.parametrize("feature", ["plain", "speed", "service_time", "max_distance",
                                     "priority", "all"])
def test_makespan_on_larger_problems_keeps_every_rule(feature: str, seed: int) -> None:
    # 30 targets: past the portfolio, so the makespan is tightened under duration caps.
    inst = make_instance(seed, feature, size=(4, 30))
    served, _, makespan = check_plan(_plan(inst, objective="makespan", time_limit_s=0.6), inst)
    # the search starts from the greedy routes, so it never ends worse than them
    greedy_served, _, greedy_makespan = check_plan(
        _plan(inst, objective="makespan", method="greedy"), inst)
    assert served >= greedy_served
    if served == greedy_served:
        assert makespan <= greedy_makespan * (1 + 1e-9)


@pytest.mark.parametrize("seed", RNG_SEEDS)
def test_makespan_with_a_helper_process_keeps_every_rule(seed: int) -> None:
    # The helper runs the cheapest-arc search and its own capped rounds; the plan
    # kept is the better one, and never worse than the greedy routes.
    inst = make_instance(seed, "all", size=(4, 30))
    served, _, makespan = check_plan(_plan(inst, objective="makespan", time_limit_s=0.6,
                                           workers=2), inst)
    greedy_served, _, greedy_makespan = check_plan(
        _plan(inst, objective="makespan", method="greedy"), inst)
    assert served >= greedy_served
    if served == greedy_served:
        assert makespan <= greedy_makespan * (1 + 1e-9)


def test_tightening_never_loses_and_shortens_a_greedy_plan() -> None:
    rng = np.random.default_rng(7)
    points = rng.uniform(0.0, 100.0, (23, 2))
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    robots, targets = [Robot(f"r{r}") for r in range(3)], [Target(f"t{t}") for t in range(20)]
    inst: Instance = (dist[:3, 3:], dist[3:, 3:], None, robots, targets)
    prob = validate_problem(*inst)
    greedy = solve_greedy(prob, "makespan")
    start = plan_key(prob, greedy, "makespan")
    tightened = tighten_makespan(prob, greedy, deadline=time.perf_counter() + 1.0,
                                        round_s=0.2, solution_limit=None)
    key = plan_key(prob, tightened, "makespan")
    assert key[0] == start[0]  # every target still served
    assert key[1] < start[1]  # the greedy routes are far from balanced
    assert sorted(t for route in tightened for t in route) == list(range(20))


def test_regression_duration_cap_far_above_every_route() -> None:
    # A cap beyond any route must not overflow OR-Tools' int64 capacity.
    inst = make_instance(0, "all", size=(3, 15))
    prob = validate_problem(*inst)
    routes = solve_ortools(prob, "total_distance", deadline=time.perf_counter() + 0.3,
                                  first_solution="PATH_CHEAPEST_ARC",
                                  metaheuristic="GUIDED_LOCAL_SEARCH", solution_limit=None,
                                  duration_cap=1e300)
    assert routes is not None
    assert len({t for route in routes for t in route}) == sum(len(route) for route in routes)


@pytest.mark.parametrize(("feature", "helper_wins"), [("plain", True), ("all", False)])
def test_second_search_in_a_helper_process(feature: str, helper_wins: bool) -> None:
    # 30 targets, total distance: the helper runs the greedy-start search beside the
    # default one.  With a solution limit both searches end on their own and the
    # call waits for the helper, so the plan is reproducible and no worse than the
    # default search alone (on the plain instance the helper's plan is shorter).
    inst = make_instance(3, feature, size=(4, 30))
    # a warm helper: its process started and the planner imported in it (a cold one
    # may miss the search budget on a loaded machine, as documented)
    _plan(inst, solution_limit=1, time_limit_s=30.0, workers=2)
    alone = check_plan(_plan(inst, solution_limit=40, time_limit_s=30.0), inst)
    runs = [_plan(inst, solution_limit=40, time_limit_s=30.0, workers=2) for _ in range(2)]
    assert runs[0].routes == runs[1].routes
    both = check_plan(runs[0], inst)
    assert both[0] >= alone[0]
    if both[0] == alone[0]:
        assert both[1] <= alone[1] * (1 + 1e-12)
    if helper_wins:
        assert both[1] < alone[1] * (1 - 1e-3)
    check_plan(_plan(inst, time_limit_s=0.5, workers=2), inst)  # ended by the time limit


def test_solution_limit_is_reproducible() -> None:
    inst = make_instance(0, "all")
    runs = [_plan(inst, solution_limit=20, time_limit_s=30.0, metaheuristic="GREEDY_DESCENT")
            for _ in range(2)]
    assert runs[0].routes == runs[1].routes
    assert runs[0].unassigned == runs[1].unassigned


def test_max_iterations_ends_pyvrp_reproducibly() -> None:
    inst = make_instance(0, "plain")
    runs = [_plan(inst, method="pyvrp", max_iterations=300, time_limit_s=30.0)
            for _ in range(2)]
    assert runs[0].routes == runs[1].routes
    check_plan(runs[0], inst)


def test_first_solution_only_is_a_valid_plan() -> None:
    inst = make_instance(1, "all")
    check_plan(_plan(inst, solution_limit=1, first_solution="AUTOMATIC",
                     metaheuristic="AUTOMATIC"), inst)


# --------------------------------------------------------------- bad inputs

GOOD = {"robot_to_target": [[1.0, 2.0]], "target_to_target": [[0.0, 1.0], [1.0, 0.0]],
        "target_to_end": None, "robots": [Robot("r")], "targets": [Target("a"), Target("b")]}

BAD_INPUTS = [
    ({"robots": [], "robot_to_target": np.zeros((0, 2))}, "at least one robot"),
    ({"robots": [Robot("r"), Robot("r")], "robot_to_target": [[1.0, 2.0]] * 2},
     "duplicate robot id 'r'"),
    ({"targets": [Target("a"), Target("a")]}, "duplicate target id 'a'"),
    ({"robots": [Robot("r", speed=0.0)]}, "robot 'r': speed"),
    ({"robots": [Robot("r", speed=-1.0)]}, "robot 'r': speed"),
    ({"robots": [Robot("r", speed=math.inf)]}, "robot 'r': speed"),
    ({"robots": [Robot("r", speed=math.nan)]}, "robot 'r': speed"),
    ({"robots": [Robot("r", max_targets=-1)]}, "robot 'r': max_targets"),
    ({"robots": [Robot("r", max_targets=1.5)]}, "robot 'r': max_targets"),  # type: ignore[arg-type]
    ({"robots": [Robot("r", max_distance=-1.0)]}, "robot 'r': max_distance"),
    ({"robots": [Robot("r", max_distance=math.nan)]}, "robot 'r': max_distance"),
    ({"targets": [Target("a", service_time=-1.0), Target("b")]}, "target 'a': service_time"),
    ({"targets": [Target("a"), Target("b", service_time=math.inf)]}, "target 'b': service_time"),
    ({"robot_to_target": [[1.0, 2.0, 3.0]]}, r"robot_to_target must have shape \(1, 2\)"),
    ({"target_to_target": [[0.0]]}, r"target_to_target must have shape \(2, 2\)"),
    ({"robot_to_target": [[1.0, math.nan]]}, r"robot_to_target\[0, 1\]"),
    ({"target_to_target": [[0.0, -1.0], [1.0, 0.0]]}, r"target_to_target\[0, 1\]"),
    ({"robots": [Robot("r", has_end=True)]}, "robot 'r' has an end point"),
    ({"robots": [Robot("r", has_end=True)], "target_to_end": [[1.0, 2.0]]},
     r"target_to_end must have shape \(2, 1\)"),
    ({"robots": [Robot("r", has_end=True)], "target_to_end": [[1.0], [-2.0]]},
     r"target_to_end\[1, 0\]"),
    ({"robot_to_target": [[1e308, 1e308]]}, "too large"),
    ({"robots": [Robot("r", skills="arm")]}, "robot 'r': skills"),  # type: ignore[arg-type]
    ({"objective": "fastest"}, "objective"),
    ({"method": "magic"}, "method"),
    ({"time_limit_s": 0.0}, "time_limit_s"),
    ({"first_solution": "NOT_A_STRATEGY"}, "first_solution"),
    ({"solution_limit": 0}, "solution_limit"),
    ({"max_iterations": 0}, "max_iterations"),
    ({"max_iterations": True}, "max_iterations"),
    ({"workers": 0}, "workers"),
]


@pytest.mark.parametrize(("change", "message"), BAD_INPUTS)
def test_invalid_problem(change: dict[str, object], message: str) -> None:
    kwargs = {**GOOD, **change}
    with pytest.raises(InvalidProblem, match=message):
        plan_fleet(**kwargs)  # type: ignore[arg-type]


def test_diagonal_is_ignored() -> None:
    plan = plan_fleet([[1.0, 2.0]], [[math.nan, 1.0], [1.0, -5.0]], None, [Robot("r")],
                      [Target("a"), Target("b")], method="brute_force")
    assert_allclose(plan.total_distance, 2.0)


def test_brute_force_refuses_big_problems() -> None:
    n = 12
    with pytest.raises(InvalidProblem, match="brute_force handles at most"):
        plan_fleet(np.ones((1, n)), np.ones((n, n)), None, [Robot("r")],
                   [Target(f"t{i}") for i in range(n)], method="brute_force")
