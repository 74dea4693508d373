"""The fleet validation gate (planner.fleet.validation.validate_problem) on every rule it
checks: each bad field is refused with InvalidProblem naming it, and a good problem comes
back as arrays that say what was given."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner.errors import InvalidProblem
from planner.fleet.model import Robot, Shipment, Target
from planner.fleet.validation import validate_problem

START = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 4.0]])  # 2 robots x 3 targets
BETWEEN = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]])
ROBOTS = [Robot("r1"), Robot("r2")]
TARGETS = [Target("a"), Target("b"), Target("c")]


def gate(robots: list[Robot] | None = None, targets: list[Target] | None = None,
         start: Any = START, between: Any = BETWEEN, end: Any = None,
         shipments: tuple[Shipment, ...] = ()) -> Any:
    return validate_problem(start, between, end, robots if robots is not None else ROBOTS,
                            targets if targets is not None else TARGETS, shipments)


def refused(needle: str, **kw: Any) -> InvalidProblem:
    with pytest.raises(InvalidProblem) as info:
        gate(**kw)
    err = info.value
    assert needle in err.message, err.message
    assert err.code == "InvalidInput" and isinstance(err.detail, dict) and err.detail
    return err


def test_a_good_problem_becomes_arrays() -> None:
    robots = [Robot("r1", speed=2.0, max_targets=2, capacity=(3.0,), skills=frozenset({"x"})),
              Robot("r2", max_distance=9.0, fixed=("c",))]
    targets = [Target("a", service_time=1.5, priority=2, skills=frozenset({"x"})),
               Target("b", time_windows=((0.0, 5.0),), delivery=(1.0,)), Target("c")]
    prob = gate(robots, targets)
    assert (prob.n_robots, prob.n_targets) == (2, 3)
    np.testing.assert_array_equal(prob.speed, [2.0, 1.0])
    np.testing.assert_array_equal(prob.service, [1.5, 0.0, 0.0])
    np.testing.assert_array_equal(prob.priority, [2, 0, 0])
    assert prob.max_targets == [2, None] and prob.max_distance == [None, 9.0]
    # skills: only r1 holds "x", which target a needs
    np.testing.assert_array_equal(prob.skilled, [[True, True, True], [False, True, True]])
    assert prob.fixed == ((), (2,)) and prob.fixed_owner.tolist() == [-1, -1, 1]
    assert prob.timed and prob.loaded
    assert prob.capacity.tolist() == [[3.0], [0.0]]


@pytest.mark.parametrize(("kw", "needle"), [
    ({"robots": []}, "at least one robot"),
    ({"robots": [Robot("r1"), Robot("r1")]}, "duplicate robot id 'r1'"),
    ({"targets": [Target("a"), Target("a"), Target("c")]}, "duplicate target id 'a'"),
    ({"robots": [Robot(7), Robot("r2")]}, "id must be a string"),  # type: ignore[arg-type]
    ({"robots": [Robot("r1", speed=0.0), Robot("r2")]}, "speed must be positive"),
    ({"robots": [Robot("r1", speed=float("inf")), Robot("r2")]}, "speed must be positive"),
    ({"robots": [Robot("r1", max_targets=-1), Robot("r2")]}, "max_targets must be"),
    ({"robots": [Robot("r1", max_targets=1.5), Robot("r2")]},  # type: ignore[arg-type]
     "max_targets must be"),
    ({"robots": [Robot("r1", max_distance=-2.0), Robot("r2")]}, "max_distance must be >= 0"),
    ({"robots": [Robot("r1", profile=-1), Robot("r2")]}, "profile must be an integer"),
    ({"robots": [Robot("r1", profile=1), Robot("r2")]}, "profile 1 is not"),
    ({"robots": [Robot("r1", shift=(5.0, 1.0)), Robot("r2")]}, "closes before it opens"),
    ({"robots": [Robot("r1", capacity=(-1.0,)), Robot("r2")]}, "finite amounts >= 0"),
    ({"targets": [Target("a", service_time=-1.0), Target("b"), Target("c")]},
     "service_time must be finite"),
    ({"targets": [Target("a", priority=1.5), Target("b"), Target("c")]},  # type: ignore
     "priority must be an integer"),
    ({"targets": [Target("a", time_windows=((1.0,),)), Target("b"), Target("c")]},  # type: ignore
     "must be a pair"),
    ({"targets": [Target("a", time_windows=((-1.0, 2.0),)), Target("b"), Target("c")]},
     "finite times >= 0"),
    ({"start": START[:, :2]}, "must have shape"),
    ({"between": BETWEEN[:2]}, "target_to_target must have shape"),
    ({"start": [[1.0, -2.0, 3.0], [2.0, 1.0, 4.0]]}, "distances must be >= 0"),
    ({"start": [[1.0, "x", 3.0], [2.0, 1.0, 4.0]]}, "numeric array"),
    ({"robots": [Robot("r1", has_end=True), Robot("r2")]}, "target_to_end is None"),
    ({"robots": [Robot("r1", has_end=True), Robot("r2")], "end": np.ones((2, 2))},
     "target_to_end must have shape"),
    ({"robots": [Robot("r1", fixed=("zz",)), Robot("r2")]}, "is not a target"),
    ({"robots": [Robot("r1", fixed=("a",)), Robot("r2", fixed=("a",))]}, "already"),
    ({"robots": [Robot("r1", fixed=("a",)), Robot("r2")],
      "targets": [Target("a", skills=frozenset({"x"})), Target("b"), Target("c")]},
     "needs skills"),
    ({"robots": [Robot("r1", max_distance=0.5, fixed=("a",)), Robot("r2")]},
     "its fixed targets a are further in this order than its max_distance"),
    ({"shipments": (Shipment("s", 0, 0, (1.0,)),)}, "the same target"),
    ({"shipments": (Shipment("s", 0, 7, (1.0,)),)}, "is not one of"),
    ({"shipments": (Shipment("s", 0, 1, (1.0,)), Shipment("s", 2, 1, (1.0,)))},
     "duplicate shipment id"),
    ({"shipments": (Shipment("s", 0, 1, (5.0,)),),
      "robots": [Robot("r1", capacity=(1.0,)), Robot("r2", capacity=(1.0,))]},
     "no robot has"),
])
def test_the_gate_refuses(kw: dict[str, Any], needle: str) -> None:
    refused(needle, **kw)


def test_the_gate_names_the_robot_and_the_cell() -> None:
    err = refused("speed must be positive", robots=[Robot("r1"), Robot("slow", speed=-1.0)])
    assert "'slow'" in err.message
    err = refused("distances must be >= 0", between=[[0.0, 1.0, 2.0], [1.0, 0.0, np.nan],
                                                     [2.0, 1.0, 0.0]])
    assert "[1, 2]" in err.message


def test_unreachable_targets_are_marked_not_refused() -> None:
    start = np.array([[1.0, np.inf, 3.0], [np.inf, np.inf, 4.0]])
    between = np.array([[0.0, np.inf, 2.0], [np.inf, 0.0, np.inf], [2.0, np.inf, 0.0]])
    prob = gate(start=start, between=between)
    assert prob.reachable.tolist() == [[True, False, True], [True, False, True]]
