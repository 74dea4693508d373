"""The small kernels of the exact search on their own: the 4-ary heap, the plane
helpers and the window-density model."""

from __future__ import annotations

import numpy as np
import pytest

from planner.geodesic.density import ROW_PENALTY, WindowDensity
from planner.geodesic.heap import heap_pop, heap_push
from planner.geodesic.planar import cross2, point_along, ray_hit, seg_dist


def test_heap_pops_in_key_order() -> None:
    rng = np.random.default_rng(3)
    keys_in = rng.uniform(0.0, 100.0, 200)
    keys = np.empty(200)
    items = np.empty(200, dtype=np.int64)
    n = 0
    for i, k in enumerate(keys_in):
        n = heap_push(keys, items, n, float(k), i)
    popped = []
    while n:
        key, item, n = heap_pop(keys, items, n)
        assert key == keys_in[item]
        popped.append(key)
    assert popped == sorted(keys_in.tolist())


def test_plane_helpers() -> None:
    assert cross2(1.0, 0.0, 0.0, 1.0) == 1.0
    assert seg_dist(-1.0, 2.0, 1.0, 2.0) == pytest.approx(2.0)  # the foot inside PQ
    assert seg_dist(3.0, 4.0, 6.0, 8.0) == pytest.approx(5.0)  # the nearer end
    # the ray along +x meets the segment from (2, -1) to (2, 3) a quarter of the way
    assert ray_hit(1.0, 0.0, 2.0, -1.0, 2.0, 3.0) == pytest.approx(0.25)
    assert point_along(0.0, 0.0, 4.0, 2.0, 0.5) == (2.0, 1.0)
    assert point_along(0.0, 0.0, 4.0, 2.0, 1.0) == (4.0, 2.0)


def test_window_density_learns_each_kind() -> None:
    density = WindowDensity.guess(100, 50.0)
    assert density.pair == pytest.approx(30.0 * 100 / 50.0)
    assert density.row_rate() == pytest.approx(ROW_PENALTY * density.pair)  # before any row
    assert density.goal_rate() == density.pair
    density.learn("row", 400, 10.0)  # the first one is taken as it is
    assert density.row_rate() == pytest.approx(40.0)
    density.learn("row", 200, 10.0)  # then a running mean
    assert density.row_rate() == pytest.approx(0.8 * 40.0 + 0.2 * 20.0)
    density.learn("goal", 0, 10.0)  # nothing seen: nothing learnt
    assert density.goal == 0.0
