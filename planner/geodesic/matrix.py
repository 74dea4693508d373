"""Matrix engines of :class:`planner.geodesic.SurfaceSolver`: rows, pairs and bounds as tasks.

A matrix is a set of independent tasks: one exact propagation per chosen source (its
destinations all at once, in distance order), one A* search per source for the
remaining pairs (its targets in turn), or the traditional Dijkstra's bounds from each
point; :func:`run_tasks` spreads them over threads (the kernels release the GIL) and
stops them through a :class:`planner.cancel.CancelToken`.  The cost model that picks
propagations over A* is :func:`planner.geodesic.bounds.one_to_many_rows`; the grouping
of pairs into A* searches :func:`planner.geodesic.bounds.goal_rows`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from planner import cancel
from planner.cancel import CancelToken
from planner.errors import Cancelled, SolveTimeout
from planner.geodesic.alt import Landmarks
from planner.geodesic.bounds import (
    close_upper_bounds,
    ellipse_area,
    goal_rows,
    neighbour_pairs,
    one_to_many_rows,
)
from planner.geodesic.density import WindowDensity
from planner.geodesic.drape import draped_bounds
from planner.geodesic.ends import End, Leg, Snapped
from planner.geodesic.exact import SearchStore, run_exact_search
from planner.geodesic.seeded import SeededRefiner
from planner.geodesic.steiner import SearchGraph
from planner.terrain import MeshTopology

__all__ = ["MatrixContext", "Ticker", "bounded", "drape_missing", "edge_bounds", "edge_cap",
           "edge_reach", "exact_matrix", "exact_pairs", "fast_pairs", "fill_unjoined",
           "goal_order", "run_tasks"]

_EDGE_REACH = 1.3  # an edge search's bound, in chords to its point's farthest neighbour
_EDGE_BATCH = 16  # points per csgraph call of the edge searches
_EDGE_VERTICES = 500_000  # maps above this many vertices get no edge searches (edge_cap)
_PARTIAL_GOALS = 4  # targets per goal row when a deadline may cut the matrix short
# targets per goal row otherwise: each next target keys the whole queue again
_ROW_GOALS = 32

_Task = TypeVar("_Task")
_Result = TypeVar("_Result")


class MatrixContext(Protocol):
    """What a matrix needs of a prepared surface (:class:`planner.geodesic.SurfaceSolver`
    provides it).

    Attributes
    ----------
    topology : MeshTopology
        The passable surface's topology.
    max_windows : int
        Window cap of one exact search.
    threads : int
        Threads a matrix may use.
    density : WindowDensity
        The window-density model, which the matrix's searches teach.
    seeded : SeededRefiner
        Seeded (fast) paths over the Steiner graph.
    vertex_graph : SearchGraph
        The graph of the mesh's vertices and edges.
    edge_length : float
        Mean edge length.
    landmarks : Landmarks or None
        Exact distances from a few vertices that bound the searches, if any.
    """

    topology: MeshTopology
    max_windows: int
    threads: int
    density: WindowDensity
    seeded: SeededRefiner
    vertex_graph: SearchGraph
    edge_length: float
    landmarks: Landmarks | None

    def ends(self, pts: Snapped) -> list[End]:
        """How each point enters an exact search."""
        ...

    def same_piece(self, pts: Snapped) -> NDArray[np.bool_]:
        """``(P, P)``: whether two points lie in one passable piece."""
        ...

    def search_from_second(self, a: NDArray[np.float64], b: NDArray[np.float64]
                           ) -> NDArray[np.bool_]:
        """Whether the exact search of each pair should start at its second point."""
        ...

    def exact_pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64], *,
                   path: bool, ends: tuple[End, End] | None = None,
                   token: CancelToken | None = None, store: SearchStore | None = None
                   ) -> tuple[float, NDArray[np.int64] | list[Leg] | None]:
        """Exact distance from ``a`` (in face ``fa``) to ``b`` and, if asked, its channel."""
        ...


class Ticker:
    """Counts a matrix's finished searches and reports their share to ``progress``."""

    def __init__(self, progress: Callable[[float], None] | None) -> None:
        self.progress = progress
        self.total = 0
        self.done = 0
        self._lock = threading.Lock()

    def __call__(self) -> None:
        with self._lock:
            self.done += 1
            share = min(self.done / max(self.total, 1), 1.0)
        if self.progress is not None:
            self.progress(share)


def exact_matrix(solver: MatrixContext, pts: Snapped, want: NDArray[np.bool_],
                 token: CancelToken, tick: Ticker | None = None) -> NDArray[np.float64]:
    """Exact distances of the wanted pairs ``i < j``, by rows and pairs (see matrix)."""
    n = len(pts.face)
    full = np.full((n, n), np.inf)
    ends = solver.ends(pts)
    chord = np.linalg.norm(pts.xyz[:, None, :] - pts.xyz[None, :, :], axis=2)
    todo = (want | want.T) & solver.same_piece(pts)
    np.fill_diagonal(todo, False)
    xy = solver.topology.vertices[:, :2]
    chosen = one_to_many_rows(chord, todo, xy.min(axis=0), xy.max(axis=0), pts.xyz,
                              pair_density=solver.density.goal_rate(),
                              row_density=solver.density.row_rate(), max_windows=solver.max_windows)
    rows: list[tuple[int, NDArray[np.int64]]] = []
    for u in np.flatnonzero(chosen)[np.argsort(-todo[chosen].sum(axis=1), kind="stable")]:
        targets = np.flatnonzero(todo[u])
        if len(targets) > 1:  # what earlier rows took is gone; one pair is a pair
            rows.append((int(u), targets))
            todo[u, :] = False
            todo[:, u] = False
    if tick is not None:
        tick.total = len(rows) + int(np.triu(todo, 1).sum())
    stores = threading.local()
    answers = run_tasks(solver.threads, rows,
                        lambda row: _exact_row(solver, pts, ends, row[0], row[1], token,
                                               _store(stores)), token, on_done=tick)
    for (u, targets), values in zip(rows, answers, strict=True):
        if values is None:  # past the window cap: the row's pairs one by one
            todo[u, targets] = todo[targets, u] = True
        else:
            full[u, targets] = full[targets, u] = values
    pairs = np.argwhere(np.triu(todo, 1))
    if tick is not None:
        tick.total = tick.done + len(pairs)
    values = exact_pairs(solver, pts, ends, pairs, token, on_done=tick)
    full[pairs[:, 0], pairs[:, 1]] = full[pairs[:, 1], pairs[:, 0]] = values
    return full


def _store(stores: threading.local) -> SearchStore:
    """This thread's search arrays among ``stores`` (one matrix's threads)."""
    store: SearchStore | None = getattr(stores, "store", None)
    if store is None:
        store = stores.store = SearchStore()
    return store


def _exact_row(solver: MatrixContext, pts: Snapped, ends: list[End], u: int,
               targets: NDArray[np.int64], token: CancelToken, store: SearchStore
               ) -> NDArray[np.float64] | None:
    """One propagation from point ``u`` in distance order, until every target is final.

    Returns the targets' distances, or None past the window cap.
    """
    t_dist, windows = _search(solver, pts, ends, u, targets, np.empty((0, 3)), token, store)
    if np.isnan(t_dist).any():
        token.check()
        return None
    solver.density.learn("row", windows, float(np.pi * np.max(
        np.linalg.norm(pts.xyz[targets] - pts.xyz[u], axis=1)) ** 2))
    return t_dist


def _search(solver: MatrixContext, pts: Snapped, ends: list[End], u: int,
            targets: NDArray[np.int64], goals: NDArray[np.float64], token: CancelToken,
            store: SearchStore) -> tuple[NDArray[np.float64], int]:
    """One exact search from point ``u`` to ``targets`` (``goals``: none for distance
    order, or each target's point for A* towards each in turn).

    Returns their distances (nan where the search gave up before one was final) and
    the windows it used.
    """
    t = solver.topology
    first = ends[u]
    t_face = np.concatenate([ends[j].face for j in targets])
    t_bary = np.concatenate([ends[j].bary for j in targets])
    t_vertex = np.concatenate([ends[j].vertices for j in targets])
    res = run_exact_search(t, first, pts.xyz[u], t_face, t_bary, t_vertex, goals=goals,
                           max_windows=solver.max_windows, stop=token.flag, store=store,
                           landmarks=solver.landmarks)
    t_dist = res.t_dist
    on_vertex = t_vertex >= 0
    t_dist[on_vertex] = np.minimum(t_dist[on_vertex], res.v_dist[t_vertex[on_vertex]])
    return t_dist, len(res.win_edge)


def exact_pairs(solver: MatrixContext, pts: Snapped, ends: list[End], pairs: NDArray[np.int64],
                token: CancelToken, *, partial: bool = False,
                on_done: Callable[[], None] | None = None) -> NDArray[np.float64]:
    """Exact distance of each pair of points: A* searches, one per source taking its
    targets in turn (:func:`planner.geodesic.bounds.goal_rows`); a lone pair from
    its better end.

    With ``partial``, a set ``token`` ends the work early and the pairs not
    answered are nan; otherwise it raises.  ``on_done`` is called once a pair.
    """
    out = np.full(len(pairs), np.nan)
    if len(pairs) == 0:
        return out
    a, b = pairs[:, 0], pairs[:, 1]
    joined = solver.same_piece(pts)[a, b]
    out[~joined] = np.inf
    live = np.flatnonzero(joined)
    rows = [(u, live[r]) for u, r in _goal_rows(solver, pts, pairs[live], partial)]
    lone = np.array([r[0] for _, r in rows if len(r) == 1], dtype=np.int64)
    swap = np.zeros(len(pairs), dtype=bool)
    swap[lone] = solver.search_from_second(pts.xyz[a[lone]], pts.xyz[b[lone]])
    start, end = np.where(swap, b, a), np.where(swap, a, b)  # a lone pair's better order

    stores = threading.local()

    def solve(row: tuple[int, NDArray[np.int64]]) -> NDArray[np.float64]:
        u, ks = row
        targets = np.where(a[ks] == u, b[ks], a[ks])
        values = np.full(len(ks), np.nan)
        store = _store(stores)
        if len(ks) > 1:
            values = _goal_row(solver, pts, ends, u, targets, token, store)
        for m in np.flatnonzero(np.isnan(values)):  # a lone pair, or past the window cap
            if token.cancelled:
                if partial:
                    break
                token.check()
            p, q = (int(start[ks[m]]), int(end[ks[m]])) if len(ks) == 1 else \
                (u, int(targets[m]))
            try:
                values[m] = solver.exact_pair(int(pts.face[p]), pts.xyz[p], int(pts.face[q]),
                                               pts.xyz[q], path=False, ends=(ends[p], ends[q]),
                                               token=token, store=store)[0]
            except (SolveTimeout, Cancelled):
                if not partial:
                    raise
                break
        if on_done is not None:
            for _ in range(int((~np.isnan(values)).sum())):
                on_done()
        return values

    answers = run_tasks(solver.threads, rows, solve, token, partial=partial)
    for (_, ks), values in zip(rows, answers, strict=True):
        if values is not None:
            out[ks] = values
    return out


def goal_order(solver: MatrixContext, pts: Snapped, pairs: NDArray[np.int64]
               ) -> NDArray[np.int64]:
    """The pairs of a matrix that a deadline may cut short, in the order to hand them to
    searches elsewhere in runs of consecutive pairs: the pieces of :func:`exact_pairs`
    (one source's few nearest targets each, the likeliest legs first) one after another,
    so a run holds whole pieces."""
    if len(pairs) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([r for _, r in _goal_rows(solver, pts, pairs, True)])


def _goal_rows(solver: MatrixContext, pts: Snapped, pairs: NDArray[np.int64], partial: bool
               ) -> list[tuple[int, NDArray[np.int64]]]:
    """:func:`planner.geodesic.bounds.goal_rows` of these pairs, sized by this solver's
    window density and cap; with ``partial``, in pieces of a few targets."""
    span = np.linalg.norm(pts.xyz[pairs[:, 0]] - pts.xyz[pairs[:, 1]], axis=1)
    return goal_rows(pairs[:, 0], pairs[:, 1], span,
                     solver.density.pair * ellipse_area(span), solver.max_windows,
                     _PARTIAL_GOALS if partial else _ROW_GOALS, near_first=partial)


def _goal_row(solver: MatrixContext, pts: Snapped, ends: list[End], u: int,
              targets: NDArray[np.int64], token: CancelToken, store: SearchStore
              ) -> NDArray[np.float64]:
    """One A* search from point ``u`` towards each of ``targets`` in turn.

    Returns their distances, nan for those not final when the search gave up (past
    the window cap, or ``token`` set: the caller asks the token which).
    """
    t_dist, windows = _search(solver, pts, ends, u, targets, pts.xyz[targets], token, store)
    if not np.isnan(t_dist).any():
        span = np.linalg.norm(pts.xyz[targets] - pts.xyz[u], axis=1)
        solver.density.learn("goal", windows, float(ellipse_area(span).sum()))
    return t_dist


def fast_pairs(solver: MatrixContext, pts: Snapped, pairs: NDArray[np.int64],
               token: CancelToken, tick: Ticker | None = None) -> NDArray[np.float64]:
    """``effort="fast"``: the refined Steiner seeds of each pair (a true path length)."""
    n = len(pts.face)
    full = np.full((n, n), np.inf)
    dist, pred = solver.seeded.graph.search(pts.face, pts.xyz)
    assert pred is not None

    def solve(k: int) -> float:
        route = solver.seeded.refine_pair(dist, pred, pts.face, pts.xyz, int(pairs[k, 0]),
                                           int(pairs[k, 1]), full=False)
        return np.inf if route is None else route.length

    if tick is not None:
        tick.total = len(pairs)
    values = run_tasks(solver.threads, list(range(len(pairs))), solve, token, on_done=tick)
    for (i, j), value in zip(pairs.tolist(), values, strict=True):
        full[i, j] = full[j, i] = value
    return full


def run_tasks(threads: int, tasks: list[_Task], solve: Callable[[_Task], _Result],
              token: CancelToken, *, partial: bool = False,
              on_done: Callable[[], None] | None = None) -> list[_Result | None]:
    """``solve`` each task on ``threads`` threads, in the order given.

    The kernels release the GIL, so tasks run side by side, taken from a shared
    queue one at a time (the first are the largest, so no thread is left with the
    long tail).  A set ``token`` raises; with ``partial`` it ends the work and the
    tasks not done answer None.
    """
    results: list[_Result | None] = [None] * len(tasks)
    queue = iter(range(len(tasks)))
    lock = threading.Lock()

    def work() -> None:
        while True:
            if token.cancelled:
                if partial:
                    return
                token.check()
            with lock:
                k = next(queue, None)
            if k is None:
                return
            try:
                results[k] = solve(tasks[k])
            except (SolveTimeout, Cancelled):
                if not partial:
                    raise
                return
            if on_done is not None:
                on_done()

    n_run = max(1, min(threads, len(tasks)))
    if n_run == 1:
        work()
    else:
        with ThreadPoolExecutor(max_workers=n_run) as pool:
            for future in [pool.submit(work) for _ in range(n_run)]:
                future.result()
    return results


def edge_bounds(solver: MatrixContext, pts: Snapped, chord: NDArray[np.float64], reach: int,
                token: CancelToken) -> NDArray[np.float64]:
    """Edge-graph (traditional Dijkstra) distances from each point to the others
    within about its ``reach``-th nearest: upper bounds, ``np.inf`` beyond.

    A set ``token`` ends the work early: the rows not searched stay ``np.inf``.
    """
    n = len(pts.face)
    limit = np.minimum(edge_reach(solver, chord, reach), edge_cap(solver))
    out = np.full((n, n), np.inf)
    if not np.any(limit > 0.0):
        return out
    for c in range(0, n, _EDGE_BATCH):
        if token.cancelled:
            break
        rows = slice(c, c + _EDGE_BATCH)
        dist, _ = solver.vertex_graph.search(pts.face[rows], pts.xyz[rows], predecessors=False,
                                       limit=limit[rows])
        out[rows] = solver.vertex_graph.gather(dist, pts.face, pts.xyz)[0]
    return np.minimum(out, out.T)


def edge_reach(solver: MatrixContext, chord: NDArray[np.float64], reach: int
               ) -> NDArray[np.float64]:
    """How far each point's edge search would go to reach its ``reach``-th nearest."""
    near = np.sort(chord, axis=1)[:, min(reach, len(chord) - 1)]
    return near * _EDGE_REACH + 2.0 * solver.edge_length


def edge_cap(solver: MatrixContext) -> float:
    """The farthest an edge search goes: unbounded on a map of at most ``_EDGE_VERTICES``
    vertices, none above.

    On a big map the searches cost a disc of the map each (at 4M vertices, 110 points
    reaching their 8th nearest: about 30 M vertices settled, holding the interpreter's
    lock), where the draped paths (:mod:`planner.geodesic.drape`) bound the same pairs
    in microseconds, and tighter (0.06-0.25 % over exact on the benchmark's hills).
    """
    return np.inf if len(solver.topology.vertices) <= _EDGE_VERTICES else 0.0


def drape_missing(solver: MatrixContext, pts: Snapped, upper: NDArray[np.float64],
                  which: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``upper`` with the draped-path bound of each pair ``i < j`` that ``which`` marks
    and ``upper`` has no finite bound for (in one passable piece)."""
    missing = np.triu(which & ~np.isfinite(upper) & solver.same_piece(pts), 1)
    pairs = np.argwhere(missing)
    if len(pairs) == 0:
        return upper
    values = draped_bounds(solver.topology, pts.xyz, pts.face, pairs)
    upper = upper.copy()
    i, j = pairs[:, 0], pairs[:, 1]
    upper[i, j] = upper[j, i] = np.minimum(upper[i, j], values)
    return upper


def fill_unjoined(solver: MatrixContext, pts: Snapped, upper: NDArray[np.float64],
                  token: CancelToken) -> NDArray[np.float64]:
    """Full edge searches for pairs in one passable piece that no chain joined."""
    joinable = solver.same_piece(pts)
    missing = ~np.isfinite(upper) & joinable
    while missing.any():
        token.check()
        u = int(np.argmax(missing.sum(axis=1)))
        dist, _ = solver.vertex_graph.search(pts.face[u:u + 1], pts.xyz[u:u + 1],
                                       predecessors=False)
        row = solver.vertex_graph.gather(dist, pts.face, pts.xyz)[0][0]
        upper[u] = upper[:, u] = np.minimum(upper[u], row)
        upper = close_upper_bounds(upper)
        missing = ~np.isfinite(upper) & joinable
    return upper


def bounded(solver: MatrixContext, pts: Snapped, *, neighbours: int, exact_until: float | None,
            deadline: float | None,
            pair_search: Callable[[NDArray[np.float64], NDArray[np.float64], CancelToken],
                                  NDArray[np.float64]] | None
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Upper bounds of every pair of distinct points and where they are exact (see
    :meth:`planner.geodesic.SurfaceSolver.bounded_matrix`)."""
    n = len(pts.face)
    token = cancel.current().child(deadline)
    try:
        upper = np.full((n, n), np.inf)
        exact = np.eye(n, dtype=bool)
        np.fill_diagonal(upper, 0.0)
        if n > 1:
            chord = np.linalg.norm(pts.xyz[:, None, :] - pts.xyz[None, :, :], axis=2)
            pairs = neighbour_pairs(chord, neighbours)
            pairs = pairs[solver.same_piece(pts)[pairs[:, 0], pairs[:, 1]]]
            ends = solver.ends(pts)
            limit = token.child(exact_until)
            # the exact searches run on their threads (the kernels release the GIL)
            # while this thread runs the edge searches (csgraph holds it)
            with ThreadPoolExecutor(max_workers=1) as side:
                if pair_search is None:
                    found = side.submit(exact_pairs, solver, pts, ends, pairs, limit,
                                        partial=True)
                else:
                    pairs = pairs[goal_order(solver, pts, pairs)]
                    found = side.submit(pair_search, pts.xyz[pairs[:, 0]],
                                        pts.xyz[pairs[:, 1]], limit)
                upper = np.minimum(upper, edge_bounds(solver, pts, chord, neighbours, limit))
                values = found.result()
            limit.close()
            token.check()
            done = ~np.isnan(values)
            i, j = pairs[done, 0], pairs[done, 1]
            upper[i, j] = upper[j, i] = values[done]
            exact[i, j] = exact[j, i] = True
            # the pairs the edge searches would have reached but for their cap: draped
            reach = edge_reach(solver, chord, neighbours)
            beyond = chord <= np.maximum(reach[:, None], reach[None, :])
            beyond &= chord >= edge_cap(solver)
            upper = close_upper_bounds(drape_missing(solver, pts, upper, beyond))
            # what no chain joins: draped, then searched along edges
            upper = close_upper_bounds(drape_missing(solver, pts, upper,
                                                     np.ones((n, n), dtype=bool)))
            upper = fill_unjoined(solver, pts, upper, token)
    finally:
        token.close()
    return upper, exact
