"""A lone search's arrays reserved up front (``SearchStore.reserved``).

A search that outgrows its arrays copies them into twice the room and holds both for a
moment; a route alone is given room for about twice the windows the solver's density
predicts, so the big ones do not copy.  The room must never change an answer.
"""

from __future__ import annotations

import numpy as np

from planner.geodesic import SurfaceSolver
from planner.geodesic.windows import ROOM_FACTOR, ROOM_PER_VERTEX, STORE_START, SearchStore
from planner.terrain import terrain_from_heightmap


def test_the_room_follows_the_expected_windows_within_its_bounds() -> None:
    store = SearchStore.reserved(1e6, 10**6)
    assert store is not None
    assert store.arrays[0].shape[0] == int(ROOM_FACTOR * 1e6)
    assert all(a.shape[0] == int(ROOM_FACTOR * 1e6) for a in store.arrays)
    capped = SearchStore.reserved(1e9, 10_000)  # never more than a few windows a vertex
    assert capped is not None and capped.arrays[0].shape[0] == ROOM_PER_VERTEX * 10_000
    assert SearchStore.reserved(100.0, 10**6) is None  # little: the kernel's small start
    assert SearchStore().arrays[0].shape[0] == STORE_START


def test_a_search_gives_the_same_answer_from_any_room() -> None:
    rng = np.random.default_rng(3)
    z = np.round(np.cumsum(rng.normal(0.0, 0.3, (40, 40)), axis=0), 1)  # rough, with ties
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0))
    snapped = solver._snap([[0.5, 0.7], [38.2, 37.9]], "route")
    fa, fb = int(snapped.face[0]), int(snapped.face[1])
    a, b = snapped.xyz[0], snapped.xyz[1]
    answers = []
    # a store that grows, one that never grows, and none (as a route gets it)
    for store in (SearchStore(), SearchStore(100_000), None):
        d, channel = solver.exact_pair(fa, a, fb, b, path=True, store=store)
        answers.append((d, None if channel is None else np.asarray(channel).tobytes()))
    assert answers[0] == answers[1] == answers[2]
    small = SearchStore()
    solver.exact_pair(fa, a, fb, b, path=False, store=small)
    assert small.arrays[0].shape[0] > STORE_START  # the small start had to grow
