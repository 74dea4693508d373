"""The validation gate on its own: one FleetProblem, immutable, checked once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.errors import InvalidProblem
from planner.fleet.model import FleetProblem, Robot, Shipment, Target
from planner.fleet.timing import route_distance, route_duration, violations
from planner.fleet.validation import validate_problem


def _problem() -> FleetProblem:
    start = np.array([[1.0, 2.0, 3.0]])
    between = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]])
    robot = Robot("r", speed=2.0, max_targets=2, capacity=(1.0,))
    return validate_problem(start, between, None, [robot],
                            [Target("a"), Target("b", service_time=3.0), Target("c")],
                            [Shipment("s", pickup=0, delivery=2, amount=(1.0,))])


def test_the_problem_is_frozen_and_holds_the_arrays() -> None:
    prob = _problem()
    with pytest.raises(dataclasses.FrozenInstanceError):
        prob.speed = np.ones(1)  # type: ignore[misc]
    assert (prob.n_robots, prob.n_targets, prob.n_dims) == (1, 3, 1)
    assert prob.partner.tolist() == [2, -1, 0]
    assert not prob.plain  # a shipment


def test_route_arithmetic_on_the_validated_problem() -> None:
    prob = _problem()
    assert route_distance(prob, 0, [0, 1, 2]) == 3.0
    assert route_duration(prob, 0, [0, 1, 2], 3.0) == pytest.approx(1.5 + 3.0)
    assert violations(prob, 0, [0, 1, 2]) == ("max_targets",)
    assert violations(prob, 0, [2, 0]) == ("precedence",)


def test_the_first_failing_check_is_reported() -> None:
    with pytest.raises(InvalidProblem, match="at least one robot"):
        validate_problem(np.zeros((0, 1)), np.zeros((1, 1)), None, [], [Target("a")])
    with pytest.raises(InvalidProblem, match="speed must be positive"):
        validate_problem(np.zeros((1, 1)), np.zeros((1, 1)), None, [Robot("r", speed=0.0)],
                         [Target("a")])
    with pytest.raises(InvalidProblem, match="service_time"):
        validate_problem(np.zeros((1, 1)), np.zeros((1, 1)), None, [Robot("r")],
                         [Target("a", service_time=-1.0)])
