"""Cooperative cancellation (:mod:`planner.cancel`): the kernels read the token's flag."""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner import cancel
from planner.cancel import CancelToken
from planner.errors import Cancelled, SolveTimeout
from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh


def test_a_set_token_stops_the_exact_search_of_a_route(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    a, b = [0.3, 0.4], [7.6, 7.2]
    assert solver.route(a, b).distance > 0  # the same route answers without a token
    token = CancelToken()
    token.cancel()
    with cancel.scope(token), pytest.raises(Cancelled):
        solver.route(a, b)  # the kernel gives up on its first look at the flag


def test_a_past_deadline_stops_a_matrix_as_a_timeout(
        rough: tuple[TerrainMesh, SurfaceSolver]) -> None:
    _, solver = rough
    points = np.random.default_rng(3).uniform(0.2, 7.8, (6, 2))
    with pytest.raises(SolveTimeout):
        solver.matrix(points, deadline=time.monotonic() - 1.0)
    # an outer scope's cancel reaches the matrix's own (deadline) token
    outer = CancelToken()
    outer.cancel()
    with cancel.scope(outer), pytest.raises(Cancelled):
        solver.matrix(points, deadline=time.monotonic() + 60.0)
    assert np.isfinite(solver.matrix(points)).all()


def test_the_deadline_sets_the_flag_without_anyone_looking() -> None:
    token = CancelToken(time.monotonic() + 0.05)
    child = token.child()
    for _ in range(500):  # the timer thread sets both flags; nobody calls check()
        if token.flag[0] and child.flag[0]:
            break
        time.sleep(0.01)
    assert token.flag[0] and child.flag[0]
    with pytest.raises(SolveTimeout):
        child.check()
    assert not cancel.current().cancelled  # outside any scope: never set
