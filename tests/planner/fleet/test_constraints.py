"""Time windows, shifts, capacities, pickups and deliveries, shipments, fixed prefixes and
robot profiles, against the brute-force oracle and hand-computed cases.

Every plan is checked by :func:`plan_checker.check_fleet_plan`, which recomputes each
schedule, load, precedence, profile and fixed prefix from the inputs and re-derives
each unassigned reason.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose
from plan_checker import Case, check_fleet_plan

from planner.errors import InvalidProblem
from planner.fleet import REASONS, FleetPlan, Robot, Shipment, Target, plan_fleet, timeline
from planner.fleet.pyvrp_model import supports as pyvrp_supports
from planner.fleet.validation import validate_problem

TIME_LIMIT_S = 0.5
# OR-Tools against the brute force: searches that end on their solution count (the
# time limit is only a backstop), so the answer does not depend on the machine's load
EXACT_SEARCH: dict[str, object] = {"method": "ortools", "solution_limit": 50,
                                   "time_limit_s": 120.0}
# PyVRP against the brute force: a search that ends on its iteration count (or sooner on
# convergence), with the time limit only a backstop
PYVRP_SEARCH: dict[str, object] = {"max_iterations": 5000, "time_limit_s": 120.0}
FEATURES = ("time_windows", "shift", "capacity", "pickup_delivery", "shipments", "fixed",
            "profiles", "combined")
SEEDS = (0, 1, 2, 3)


def make_case(seed: int, feature: str, n_targets: tuple[int, int] = (3, 7)) -> Case:
    """Up to 3 robots and 6 targets on a plane with detours, exercising ``feature``."""
    rng = np.random.default_rng([seed, FEATURES.index(feature), 12])
    on = set(FEATURES) if feature == "combined" else {feature}
    n_r, n_t = int(rng.integers(1, 4)), int(rng.integers(*n_targets))
    points = rng.uniform(0.0, 10.0, (n_r + n_t, 2))
    base = np.linalg.norm(points[:, None] - points[None], axis=-1)
    n_p = 2 if "profiles" in on else 1
    tt = np.stack([base[n_r:, n_r:] * (1.0 + 0.3 * rng.random((n_t, n_t)))
                   for _ in range(n_p)])
    if "profiles" in on:  # profile 1 cannot reach some targets at all
        closed = rng.random(n_t) < 0.3
        tt[1][closed, :] = np.inf
        tt[1][:, closed] = np.inf
    rt = base[:n_r, n_r:] * (1.0 + 0.1 * rng.random((n_r, n_t)))
    te = np.linalg.norm(points[n_r:, None] - rng.uniform(0, 10, (n_r, 2))[None], axis=-1)
    profile = [int(rng.integers(0, n_p)) for _ in range(n_r)]
    if "profiles" in on:
        for r in range(n_r):
            if profile[r] == 1:
                rt[r, closed] = np.inf
                te[closed, r] = np.inf
    shipments = []
    if "shipments" in on and n_t >= 2:
        k = int(rng.integers(1, 1 + min(2, n_t // 2)))
        ends = rng.permutation(n_t)[:2 * k]
        shipments = [Shipment(f"s{i}", int(ends[2 * i]), int(ends[2 * i + 1]),
                              amount=(float(rng.integers(1, 3)),)) for i in range(k)]
    loaded = {"capacity", "pickup_delivery", "shipments"} & on
    fixed: list[list[str]] = [[] for _ in range(n_r)]
    if "fixed" in on:
        free = [t for t in rng.permutation(n_t).tolist()
                if all(t not in (s.pickup, s.delivery) for s in shipments)]
        for r in range(n_r):
            take = int(rng.integers(0, 3))
            fixed[r], free = [f"t{t}" for t in free[:take]], free[take:]
    robots = []
    for r in range(n_r):
        shift = None
        if "shift" in on:
            lo = float(rng.uniform(0.0, 5.0))
            shift = (lo, lo + float(rng.uniform(10.0, 30.0)))
        robots.append(Robot(
            f"r{r}", speed=float(rng.choice([0.5, 1.0, 2.0])), has_end=bool(rng.random() < 0.4),
            profile=profile[r], shift=shift,
            capacity=(float(rng.integers(2, 5)),) if loaded else (),
            fixed=tuple(fixed[r]),
            max_targets=int(rng.integers(2, 5)) if feature == "combined"
            and rng.random() < 0.3 else None))
    targets = []
    for t in range(n_t):
        windows: tuple[tuple[float, float], ...] = ()
        if "time_windows" in on and rng.random() < 0.7:
            opens = np.sort(rng.uniform(0.0, 25.0, int(rng.integers(1, 3))))
            windows = tuple((float(o), float(o + rng.uniform(2.0, 8.0))) for o in opens)
            merged: list[tuple[float, float]] = []
            for o, c in windows:  # keep them disjoint
                if merged and o <= merged[-1][1]:
                    continue
                merged.append((o, c))
            windows = tuple(merged)
        in_shipment = any(t in (s.pickup, s.delivery) for s in shipments)
        delivery = pickup = ()
        if not in_shipment and "capacity" in on:
            delivery = (float(rng.integers(0, 3)),)
        if not in_shipment and "pickup_delivery" in on:
            delivery = (float(rng.integers(0, 3)),)
            pickup = (float(rng.integers(0, 3)),)
        targets.append(Target(f"t{t}", service_time=float(rng.uniform(0.0, 2.0)),
                              priority=int(rng.integers(0, 2)) if feature == "combined" else 0,
                              time_windows=windows, delivery=delivery, pickup=pickup))
    case = Case(rt, tt if n_p > 1 else tt[0], te, robots, targets, shipments)
    try:  # a random fixed prefix may be infeasible on its own: drop it then
        plan_fleet(case.rt, tt, te, robots, targets, shipments=shipments, method="greedy")
    except InvalidProblem:
        robots = [Robot(**{**r.__dict__, "fixed": ()}) for r in robots]
        case = Case(rt, tt if n_p > 1 else tt[0], te, robots, targets, shipments)
    return case


def solve(case: Case, **options: object) -> FleetPlan:
    return plan_fleet(case.rt, case.tt, case.te, case.robots, case.targets,
                      shipments=case.shipments, **options)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("feature", FEATURES)
def test_total_distance_matches_brute_force(feature: str, seed: int) -> None:
    case = make_case(seed, feature)
    exact = check_fleet_plan(solve(case, method="brute_force"), case)
    # the default engine: PyVRP where it models the case (count-bounded), else OR-Tools
    prob = validate_problem(case.rt, case.tt, case.te, case.robots, case.targets,
                            case.shipments)
    options = PYVRP_SEARCH if pyvrp_supports(prob, "total_distance") else EXACT_SEARCH
    found = check_fleet_plan(solve(case, **options), case)
    assert found[0] == exact[0], "served targets per priority level"
    assert_allclose(found[1], exact[1], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS[:2])
@pytest.mark.parametrize("feature", FEATURES)
def test_ortools_model_matches_brute_force(feature: str, seed: int) -> None:
    case = make_case(seed, feature)
    exact = check_fleet_plan(solve(case, method="brute_force"), case)
    found = check_fleet_plan(solve(case, **EXACT_SEARCH), case)
    assert found[0] == exact[0]
    assert_allclose(found[1], exact[1], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS[:2])
@pytest.mark.parametrize("feature", FEATURES)
def test_makespan_matches_brute_force(feature: str, seed: int) -> None:
    case = make_case(seed, feature, n_targets=(3, 6))
    exact = check_fleet_plan(solve(case, method="brute_force", objective="makespan"), case)
    found = check_fleet_plan(solve(case, objective="makespan", **EXACT_SEARCH), case)
    assert found[0] == exact[0]
    if all(len(t.time_windows) <= 1 for t in case.targets):
        assert found[2] <= exact[2] * (1 + 1e-3) + 1e-6
    # With several windows per target OR-Tools may pick a later window to wait less,
    # while the answered schedule serves in the first window open on arrival: the
    # engine's span and the answered duration can then rank plans differently.


@pytest.mark.parametrize(("feature", "seed", "objective"),
                         [("combined", 0, "total_distance"), ("fixed", 1, "total_distance"),
                          ("shift", 0, "makespan"), ("combined", 0, "makespan")])
def test_a_counted_search_ends_on_its_count(feature: str, seed: int, objective: str) -> None:
    """Searches that once ran to their 120 s cap, each for its own reason: one where
    the solutions stop coming (it now ends on its failures' count too), one whose warm
    start stalled while its times were completed (it now has a short bound of its own and
    the cold search follows).  Measured in CPU time, which the machine's load does not
    stretch: these take well under a second."""
    n_targets = (3, 7) if objective == "total_distance" else (3, 6)
    case = make_case(seed, feature, n_targets=n_targets)
    exact = check_fleet_plan(solve(case, method="brute_force", objective=objective), case)
    began = time.process_time()
    found = check_fleet_plan(solve(case, objective=objective, **EXACT_SEARCH), case)
    assert time.process_time() - began < 20.0, "the search ran on towards its time cap"
    assert found[0] == exact[0]
    if objective == "total_distance":
        assert_allclose(found[1], exact[1], rtol=1e-6, atol=1e-9)
    else:
        assert found[2] <= exact[2] * (1 + 1e-3) + 1e-6


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("feature", FEATURES)
def test_greedy_keeps_every_rule(feature: str, seed: int) -> None:
    case = make_case(seed, feature)
    exact = check_fleet_plan(solve(case, method="brute_force"), case)
    greedy = check_fleet_plan(solve(case, method="greedy"), case)
    assert greedy[0] <= exact[0]


@pytest.mark.parametrize("feature", ["time_windows", "capacity", "shipments", "combined"])
def test_larger_problems_keep_every_rule(feature: str) -> None:
    for seed in (0, 1):
        case = make_case(seed, feature, n_targets=(25, 26))
        pyvrp = check_fleet_plan(solve(case, time_limit_s=1.0), case)
        greedy = check_fleet_plan(solve(case, method="greedy"), case)
        assert pyvrp[0] >= greedy[0]
        if pyvrp[0] == greedy[0]:
            assert pyvrp[1] <= greedy[1] * (1 + 1e-9)
        check_fleet_plan(solve(case, method="ortools", time_limit_s=1.0), case)


@pytest.mark.parametrize("feature", ["plain", "time_windows", "capacity", "shipments",
                                     "profiles"])
def test_two_processes_keep_every_rule(feature: str) -> None:
    # more than 12 targets: PyVRP runs in two rounds beside a helper process
    case = make_case(2, "time_windows" if feature == "plain" else feature, n_targets=(30, 31))
    if feature == "plain":
        case = Case(case.rt, case.tt, case.te, case.robots,
                    [Target(t.id) for t in case.targets])
    both = check_fleet_plan(solve(case, time_limit_s=1.0, workers=2), case)
    greedy = check_fleet_plan(solve(case, method="greedy"), case)
    assert both[0] >= greedy[0]
    if both[0] == greedy[0]:
        assert both[1] <= greedy[1] * (1 + 1e-9)


# ------------------------------------------------------------- hand-computed

# A line: robot at 0, targets a at 2 and b at 6 (distances |x - x'|, speed 1).
LINE = np.array([2.0, 6.0])
LINE_RT = np.abs(np.array([[0.0]]) - LINE)
LINE_TT = np.abs(LINE[:, None] - LINE)


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_time_window_waits(method: str) -> None:
    # b opens at 10: the robot would reach a at 2 and b at 6; it leaves 4 s later
    # instead of waiting at b.
    targets = [Target("a"), Target("b", time_windows=((10.0, 12.0),))]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r")], targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    route = plan.routes[0]
    assert route.targets == ["a", "b"]
    assert_allclose([s.arrival for s in route.stops], [6.0, 10.0])
    assert_allclose([s.waiting for s in route.stops], [0.0, 0.0])
    assert_allclose([route.start_time, route.end_time, route.duration], [4.0, 10.0, 6.0])
    # a closes at 3: the robot must leave at once and wait at b
    targets = [Target("a", time_windows=((0.0, 3.0),)), Target("b", time_windows=((10.0, 12.0),))]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r")], targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    route = plan.routes[0]
    assert_allclose([s.arrival for s in route.stops], [3.0, 10.0])
    assert_allclose([s.waiting for s in route.stops], [0.0, 3.0])
    assert_allclose([route.start_time, route.end_time], [1.0, 10.0])


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force"])
def test_time_window_reverses_the_order(method: str) -> None:
    # a only opens at 20, b closes at 7: b first (6), then a (10 -> wait until 20).
    targets = [Target("a", time_windows=((20.0, 30.0),)), Target("b", time_windows=((0.0, 7.0),))]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r")], targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.routes[0].targets == ["b", "a"]
    assert_allclose(plan.total_distance, 10.0)


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_missed_window_and_shift_are_reasons(method: str) -> None:
    # b's window closed before anyone can get there; the shift ends at 3, so only a fits.
    targets = [Target("a"), Target("b", time_windows=((0.0, 1.0),))]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r")], targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.unassigned == [("b", "time_window")]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r", shift=(0.0, 3.0))],
                [Target("a"), Target("b")])
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.unassigned == [("b", "shift")]


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_capacity_splits_the_deliveries(method: str) -> None:
    # Each target takes 2 of a capacity of 3: one each, the second robot serves the other.
    robots = [Robot("r", capacity=(3.0,)), Robot("s", capacity=(3.0,))]
    targets = [Target("a", delivery=(2.0,)), Target("b", delivery=(2.0,))]
    case = Case(np.vstack([LINE_RT, LINE_RT + 1.0]), LINE_TT, None, robots, targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert sorted(len(r.targets) for r in plan.routes) == [1, 1]
    one = Case(LINE_RT, LINE_TT, None, [Robot("r", capacity=(3.0,))], targets)
    plan = solve(one, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, one)
    assert plan.unassigned == [("b", "capacity")]


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force"])
def test_pickup_then_delivery_fits_where_the_reverse_does_not(method: str) -> None:
    # Capacity 2: a picks up 2, b delivers 2 (on board from the start).  Start with
    # 2 on board, drop them at b, pick 2 at a: b must come first although a is nearer.
    targets = [Target("a", pickup=(2.0,)), Target("b", delivery=(2.0,))]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r", capacity=(2.0,))], targets)
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.routes[0].targets == ["b", "a"]
    assert_allclose([s.load for s in plan.routes[0].stops], [(0.0,), (2.0,)])


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_shipment_pickup_before_delivery(method: str) -> None:
    # Load at b (6), drop at a (2): 6 + 4 = 10, although a is on the way.
    targets = [Target("a"), Target("b")]
    case = Case(LINE_RT, LINE_TT, None, [Robot("r", capacity=(1.0,))], targets,
                [Shipment("box", pickup=1, delivery=0, amount=(1.0,))])
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.routes[0].targets == ["b", "a"]
    assert_allclose(plan.total_distance, 10.0)
    heavy = Case(LINE_RT, LINE_TT, None, [Robot("r", capacity=(1.0,))], targets,
                 [Shipment("box", pickup=1, delivery=0, amount=(1.0,))])
    assert solve(heavy, method=method).unassigned == []


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_fixed_prefix_stays_first(method: str) -> None:
    # b is committed first although a is on the way: 6 + 4.
    case = Case(LINE_RT, LINE_TT, None, [Robot("r", fixed=("b",))], [Target("a"), Target("b")])
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert plan.routes[0].targets == ["b", "a"]
    assert plan.method in {"ortools", "brute_force", "greedy"}


@pytest.mark.parametrize("method", ["auto", "ortools", "brute_force", "greedy"])
def test_profiles_route_each_robot_on_its_matrix(method: str) -> None:
    # Profile 1 cannot reach b.  "light" (profile 0) starts at 8, "heavy" (profile 1)
    # at 0: light takes b (2) and heavy a (2); light alone would drive 2 + 4.
    tt = np.stack([LINE_TT, np.where(np.eye(2, dtype=bool), 0.0, np.inf)])
    robots = [Robot("light", profile=0), Robot("heavy", profile=1)]
    rt = np.array([[6.0, 2.0], [2.0, np.inf]])
    case = Case(rt, tt, None, robots, [Target("a"), Target("b")])
    plan = solve(case, method=method, time_limit_s=TIME_LIMIT_S)
    check_fleet_plan(plan, case)
    assert [r.targets for r in plan.routes] == [["b"], ["a"]]
    only_heavy = Case(rt[1:], tt, None, robots[1:], [Target("a"), Target("b")])
    plan = solve(only_heavy, method=method, time_limit_s=TIME_LIMIT_S)
    assert plan.unassigned == [("b", "unreachable")]


def test_reasons_are_documented_in_order() -> None:
    assert REASONS == ("skills", "unreachable", "max_targets", "capacity", "time_window",
                       "shift", "max_distance", "time_limit")


def test_timeline_is_the_planner_schedule() -> None:
    start, end, arrival, waiting = timeline([3.0, 4.0, 2.0], 2.0, [1.0, 0.5],
                                            [[[5.0, 9.0]], []], shift_start=1.0)
    # leaves at 1, would arrive at 2.5, window opens 5: the departure moves to 3.5
    assert_allclose([start, end], [3.5, 9.5])
    assert_allclose(arrival, [5.0, 8.0])
    assert_allclose(waiting, [0.0, 0.0])


# --------------------------------------------------------------- bad inputs

GOOD = {"robot_to_target": LINE_RT, "target_to_target": LINE_TT, "target_to_end": None,
        "robots": [Robot("r")], "targets": [Target("a"), Target("b")]}

BAD_INPUTS = [
    ({"targets": [Target("a", time_windows=((5.0, 4.0),)), Target("b")]},
     "closes before it opens"),
    ({"robots": [Robot("r", shift=(5.0, 1.0))]}, "closes before it opens"),
    ({"targets": [Target("a", time_windows=((math.nan, 4.0),)), Target("b")]}, "finite"),
    ({"targets": [Target("a", delivery=(-1.0,)), Target("b")]}, "amounts >= 0"),
    ({"targets": [Target("a", pickup=(math.inf,)), Target("b")]}, "amounts >= 0"),
    ({"robots": [Robot("r", capacity=(-2.0,))]}, "capacity must be finite amounts >= 0"),
    ({"robots": [Robot("r", fixed=("zz",))]}, "fixed target 'zz' is not a target"),
    ({"robots": [Robot("r", fixed=("a", "a"))]}, "already fixed"),
    ({"robots": [Robot("r", fixed=("a",)), Robot("s", fixed=("a",))],
      "robot_to_target": np.vstack([LINE_RT, LINE_RT])}, "already fixed to robot 'r'"),
    ({"robots": [Robot("r", fixed=("b",), shift=(0.0, 1.0))]},
     "robot 'r': its fixed targets b do not fit in its shift"),
    ({"robots": [Robot("r", capacity=(1.0,))],
      "shipments": [Shipment("s", 0, 1, amount=(2.0,))]}, "shipment 's': no robot"),
    ({"targets": [Target("a", skills=frozenset({"arm"})), Target("b")],
      "shipments": [Shipment("s", 0, 1)]}, "shipment 's': no robot"),
    ({"shipments": [Shipment("s", 0, 0)]}, "same target"),
    ({"shipments": [Shipment("s", 0, 5)]}, "not one of the 2 targets"),
    ({"shipments": [Shipment("s", 0, 1), Shipment("u", 1, 0)]}, "another shipment"),
    ({"robots": [Robot("r", fixed=("b",))], "shipments": [Shipment("s", 0, 1)]},
     "pickup is not fixed before it"),
    ({"robots": [Robot("r", profile=1)]}, "profile 1 is not an index"),
    ({"robots": [Robot("r", profile=-1)]}, "profile must be an integer"),
    ({"target_to_target": np.zeros((2, 3, 3))}, r"shape \(P, 2, 2\)"),
    ({"method": "pyvrp", "objective": "makespan"}, "method 'pyvrp'"),
]


@pytest.mark.parametrize(("change", "message"), BAD_INPUTS)
def test_invalid_problem(change: dict[str, object], message: str) -> None:
    kwargs = {**GOOD, **change}
    with pytest.raises(InvalidProblem, match=message):
        plan_fleet(**kwargs)  # type: ignore[arg-type]
