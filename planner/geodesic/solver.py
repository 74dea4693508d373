"""Surface-optimal paths and distance matrices on a terrain (the extended Dijkstra).

:class:`SurfaceSolver` keeps everything a query needs (point locator, mesh
adjacency, edge graph, and the Steiner graph once a fast matrix needs it) so the
service can cache one per map;
:func:`shortest_path` and :func:`distance_matrix` are one-shot wrappers.

Method ``"extended"`` (the default) answers the exact shortest path *on the
surface*: a window search (:mod:`planner.geodesic.exact`) unfolds cones of straight rays
face by face from the source, bends only at saddle and rim vertices, and runs
in A* order towards the target, so it touches little more than the ellipse
round the answer; the chain of faces it found is then funnelled into the 3-D
polyline.  ``effort="fast"`` matrices instead refine the two Steiner-graph
seeds of each pair (:mod:`planner.geodesic.channel`): a true surface path, usually the
geodesic, never shorter.  Method ``"dijkstra"`` is the traditional baseline of
the paper (Algorithm 1): Dijkstra over mesh edges with 3-D Euclidean lengths.

Notes
-----
Method after Surface Optimal Path Planning Using an Extended Dijkstra
Algorithm (IEEE Access, 2020); the channel/funnel form follows Lee and
Preparata (1984); the bend rule follows the characterisation of shortest
paths on polyhedra (Mitchell, Mount and Papadimitriou 1987); the window search
follows Chen and Han (1990) with the filter of Xin and Wang (2009).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planner import cancel
from planner.cancel import CancelToken
from planner.errors import InvalidInput, Unreachable
from planner.geodesic import matrix
from planner.geodesic.bounds import ellipse_area
from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.density import WindowDensity
from planner.geodesic.ends import BoundedMatrix, End, Leg, Snapped, SurfacePath, surface_end
from planner.geodesic.exact import SearchStore, run_exact_search
from planner.geodesic.landmarks import Landmarks, restore_landmarks, with_landmarks
from planner.geodesic.legs import split_legs
from planner.geodesic.preparation import (
    TOPOLOGY_ARRAYS,
    Prepared,
    build_prepared,
    distinct_nbytes,
    prepared_arrays,
    restore_prepared,
)
from planner.geodesic.refine import refine, route_length
from planner.geodesic.seeded import SeededRefiner
from planner.geodesic.steiner import SearchGraph
from planner.parallel import usable_cpus
from planner.terrain import MeshTopology, TerrainMesh, check_query_points
from planner.terrain.locate import Located
from planner.terrain.snap import LazySnapper, Placed, classify_points, place_points

__all__ = ["METHODS", "BoundedMatrix", "SurfacePath", "SurfaceSolver", "distance_matrix",
           "shortest_path"]

METHODS = ("extended", "dijkstra")
_CHORD_SAMPLES = 15  # points along a pair's chord that choose the end to search from
_UNCAPPED = 2**31 - 2  # the window cap of one pair's search: none (the kernel's int32 ids)



class SurfaceSolver:
    """Prepared shortest-path queries on one terrain.

    Parameters
    ----------
    terrain : TerrainMesh
    steiner_points : int
        Points per edge of the seeding Steiner graph.
    max_via : int
        Extra seeds through via vertices (valleys of d(a, u) + d(u, b) that no
        tried channel covers), like the via-node alternatives of road routers.
    via_slack : float
        A via vertex is tried when its seed length is within this fraction of the best.
    via_rings : int
        Width, in rings of faces, of the band round each tried corridor inside
        which the second pass of via vertices is not tried.
    n_improve : int
        How many of the best distinct channels get side flips.
    max_flips : int
        Side flips tried per round, most promising first (by the angle test).
    threads : int, optional
        Threads a matrix spreads its pairs over (default: the usable cores, at most 4).
    max_windows : int
        Windows one goal row of a matrix may hold (about 90 bytes each); past it, pair by
        pair.  A pair's search has no cap: every answer is exact.

    The seed parameters serve ``effort="fast"`` matrices; routes and exact
    matrices use the exact window search of :mod:`planner.geodesic.exact`.

    Examples
    --------
    >>> from planner.terrain.mesh import terrain_from_heightmap
    >>> roof = [[0.0, 1.0, 0.0]] * 3          # a ridge along y, slopes of 45 degrees
    >>> solver = SurfaceSolver(terrain_from_heightmap(roof, 1.0))
    >>> path = solver.route([0, 0], [2, 1])
    >>> round(path.distance, 6)                # unfolded: sqrt((2*sqrt(2))**2 + 1**2)
    3.0
    >>> round(solver.route([0, 0], [2, 1], method="dijkstra").distance, 6)
    3.146264
    """

    def __init__(self, terrain: TerrainMesh, *, steiner_points: int = 2, max_via: int = 10,
                 via_slack: float = 0.3, via_rings: int = 2, n_improve: int = 1,
                 max_flips: int = 24, threads: int | None = None,
                 max_windows: int = 16_000_000,
                 prepared: Mapping[str, NDArray[Any]] | None = None) -> None:
        self.terrain = terrain
        self.max_windows = min(int(max_windows), 2**31 - 2)  # the search's int32 indices
        self.threads = int(threads) if threads is not None else _default_threads()
        verts = terrain.vertices
        self._pass_faces = np.flatnonzero(terrain.passable).astype(np.int64)
        self._to_pass = np.full(terrain.n_faces, -1, dtype=np.int64)
        self._to_pass[self._pass_faces] = np.arange(len(self._pass_faces))
        # every face passable (a plain grid): the terrain's own face array, not a copy
        pfaces = terrain.faces if len(self._pass_faces) == terrain.n_faces \
            else terrain.faces[self._pass_faces]
        if len(pfaces) == 0:
            pfaces = np.zeros((0, 3), dtype=np.int64)
        parts = build_prepared(terrain, pfaces) if prepared is None \
            else restore_prepared(terrain, pfaces, prepared)
        self.topology: MeshTopology = parts.topology
        self.vertex_graph: SearchGraph = parts.vertex_graph
        self._locator = parts.locator
        self._piece = parts.piece
        # exact distances from a few vertices that bound the searches (landmarks.py)
        self.landmarks: Landmarks | None = restore_landmarks(prepared or {}, len(verts))
        polys = [shapely.Polygon(r) for r in terrain.obstacles]
        self._blocked = shapely.union_all(polys) if polys else None
        if self._blocked is not None:
            shapely.prepare(self._blocked)
        self._scale = float(np.ptp(verts, axis=0).max()) or 1.0
        self._snapper = LazySnapper(verts, terrain.faces, terrain.passable)
        # the edge graph's weights are the edges' lengths, each edge twice
        weights = self.vertex_graph.weights
        self.edge_length = float(weights.mean()) if len(weights) else 0.0
        box = np.ptp(verts[:, :2], axis=0)
        # windows per unit area of each kind of search, learnt as they run
        self.density = WindowDensity.guess(len(verts), float(box[0] * box[1]))
        # the seeded paths serve only fast matrices and the window-cap fallback; their
        # Steiner graph is built on first use (most of the memory per vertex)
        self.seeded = SeededRefiner(
            self.topology, steiner_points=int(steiner_points), max_via=int(max_via),
            via_slack=float(via_slack), via_rings=int(via_rings), n_improve=int(n_improve),
            max_flips=int(max_flips))

    def prepared_arrays(self) -> dict[str, NDArray[Any]]:
        """What preparing this solver computed, as plain arrays (``prepared=`` takes them).

        A caller that keeps them beside the map (the service's store does) prepares the
        map again by loading instead of rebuilding; the Steiner graph, built on first
        use, is not among them; the :attr:`landmarks` are, when set.
        """
        return with_landmarks(prepared_arrays(Prepared(
            self._locator, self.topology, self.vertex_graph, self._piece)), self.landmarks)

    @property
    def _steiner_graph(self) -> SearchGraph | None:
        """The Steiner seeding graph once built (None before its first use)."""
        return self.seeded.built

    def _scratch(self) -> NDArray[np.int64]:
        return self.seeded.scratch()

    @property
    def nbytes(self) -> int:
        """Memory held by the precomputation, in bytes (the Steiner graph once built)."""
        t, g = self.terrain, self.vertex_graph
        held = [t.vertices, t.faces, t.passable, self.topology.faces, g.indptr, g.indices,
                g.weights, g.face_nodes, self._pass_faces, self._to_pass, self._piece,
                *self._locator.arrays().values(),
                *(getattr(self.topology, name) for name in TOPOLOGY_ARRAYS)]
        steiner = 0 if self._steiner_graph is None else self._steiner_graph.nbytes
        return distinct_nbytes(held) + steiner

    @property
    def bytes_per_vertex(self) -> float:
        """Memory of the precomputation per mesh vertex."""
        return self.nbytes / max(self.terrain.n_vertices, 1)

    # ------------------------------------------------------------------ points
    def classify(self, points: ArrayLike, *, snap_radius: float = 0.0
                 ) -> tuple[NDArray[np.float64], list[str]]:
        """Drop points onto the surface without raising (those in closed ground within
        ``snap_radius`` of passable ground moved, see :meth:`place`).

        Returns
        -------
        xyz : (K, 3) float64, nan rows where the status is not ``"ok"``
        status : list of ``"ok"``, ``"outside_map"`` or ``"in_obstacle"``
        """
        placed = self.place(points, snap_radius=snap_radius)
        return placed.xyz, placed.status

    def place(self, points: ArrayLike, *, snap_radius: float = 0.0) -> Placed:
        """Drop points onto the surface, say why closed ones are closed, and move those
        within ``snap_radius`` (xy) of passable ground to its nearest point."""
        xy = check_query_points(points)
        return place_points(xy, self._classify, self.terrain.cause, self._snapper,
                            float(snap_radius))

    def under(self, points: ArrayLike) -> Located:
        """The face under each point and the surface point there, closed ground included
        (a passable face where a rim is shared)."""
        return self._locator.locate(check_query_points(points))

    def _classify(self, xy: NDArray[np.float64]
                  ) -> tuple[NDArray[np.int64], NDArray[np.float64], list[str]]:
        """Faces (of the whole mesh), surface points and statuses of validated ``xy``."""
        return classify_points(self._locator, self._blocked, 1e-9 * self._scale, xy)

    def locate(self, points: ArrayLike, *, snap_radius: float = 0.0) -> NDArray[np.float64]:
        """Drop points onto the surface (moving those in closed ground within
        ``snap_radius`` of passable ground, see :meth:`place`).

        Returns
        -------
        xyz : (K, 3) float64

        Raises
        ------
        OutsideMap, InObstacle
            With ``detail={"index": i}`` for the first bad point (and its ``"cause"``).
        """
        return self._snap(points, "points", snap_radius).xyz

    def _snap(self, points: ArrayLike, what: str, snap_radius: float = 0.0) -> Snapped:
        xy = check_query_points(points, what)
        placed = place_points(xy, self._classify, self.terrain.cause, self._snapper,
                              float(snap_radius))
        placed.check(what, xy)
        face = self._locator.locate(np.ascontiguousarray(placed.xyz[:, :2])).face
        return Snapped(face=self._to_pass[face], xyz=placed.xyz)

    # ----------------------------------------------------------------- queries
    def route(self, a: ArrayLike, b: ArrayLike, *, method: str = "extended") -> SurfacePath:
        """Shortest path between two points.

        Parameters
        ----------
        a, b : [x, y] or [x, y, z]
        method : ``"extended"`` or ``"dijkstra"``

        Returns
        -------
        SurfacePath

        Raises
        ------
        OutsideMap, InObstacle, Unreachable
        """
        _check_method(method)
        ends = self._snap(np.stack([_point(a, "from"), _point(b, "to")]), "points")
        if np.all(np.abs(ends.xyz[0] - ends.xyz[1]) <= 1e-12 * self._scale):
            return SurfacePath(distance=0.0, points=ends.xyz.copy(), method=method)
        if method == "dijkstra":
            return self._dijkstra_route(ends)
        # a fixed order of the ends (choosing the cheaper end, as a matrix does, costs
        # more than it saves on one route)
        flip = _canonical_flip(ends.xyz[0], ends.xyz[1])
        if flip:
            ends = Snapped(ends.face[::-1].copy(), ends.xyz[::-1].copy())
        dist, channel = self.exact_pair(int(ends.face[0]), ends.xyz[0], int(ends.face[1]),
                                         ends.xyz[1], path=True)
        if not np.isfinite(dist) or channel is None:
            raise Unreachable("no passable path joins the two points")
        t = self.topology
        if isinstance(channel, list):  # through a pinch vertex: one channel per leg
            parts = [route_length(t.vertices, t.faces, leg.channel, leg.start, leg.end)[:2]
                     for leg in channel]
            length = sum(float(p[0]) for p in parts)
            pts = np.concatenate([parts[0][1]] + [p[1][1:] for p in parts[1:]])
        else:
            length, pts = route_length(t.vertices, t.faces, channel, ends.xyz[0],
                                       ends.xyz[1])[:2]
        pts = pts[::-1].copy() if flip else pts
        return SurfacePath(distance=float(length), points=pts, method="extended")

    def matrix(self, sources: ArrayLike, destinations: ArrayLike | None = None, *,
               method: str = "extended", deadline: float | None = None,
               effort: str = "exact", progress: Callable[[float], None] | None = None
               ) -> NDArray[np.float64]:
        """Surface distances from every source to every destination.

        Parameters
        ----------
        sources : (S, 2|3)
        destinations : (D, 2|3), default ``sources``
        method : ``"extended"`` or ``"dijkstra"``
        deadline : float, optional
            ``time.monotonic()`` value after which :class:`SolveTimeout` is raised (the
            searches stop then too: see :mod:`planner.cancel`).
        effort : ``"exact"`` or ``"fast"``
            ``"fast"`` refines only the two Steiner seeds of each pair (no via
            seeds, no side flips): a true surface path length, never shorter than
            the geodesic and usually equal to it, several times cheaper.
        progress : callable, optional
            Called with the share of the searches done after each one, from the
            threads that run them; an exception it raises stops the matrix.

        Returns
        -------
        dist : (S, D) float64, np.inf where no passable path exists

        Notes
        -----
        An exact matrix answers each distinct pair once.  A source with many
        destinations is answered by one propagation in distance order that stops when
        its last destination is final, the others by one A* search per pair; a cost
        model (:func:`planner.geodesic.bounds.one_to_many_rows`, with the window
        density measured by this solver's earlier searches) picks which.  Every task
        (a row or a pair) is independent and they run on ``threads`` threads.
        """
        _check_method(method)
        if effort not in ("exact", "fast"):
            raise InvalidInput(f"unknown effort {effort!r}; use exact or fast", {"field": "effort"})
        src = self._snap(sources, "sources")
        dst = src if destinations is None else self._snap(destinations, "destinations")
        s, d = len(src.face), len(dst.face)
        if s == 0 or d == 0:
            return np.zeros((s, d))
        if method == "dijkstra":
            dist, _ = self.vertex_graph.search(src.face, src.xyz, predecessors=False)
            out = self.vertex_graph.gather(dist, dst.face, dst.xyz)[0]
            same = np.all(np.abs(src.xyz[:, None, :] - dst.xyz[None, :, :]) <=
                          1e-12 * self._scale, axis=2)
            out[same | (out < 1e-200)] = 0.0
            return out
        pts, at = self._distinct(src if destinations is None else
                                 Snapped(np.concatenate([src.face, dst.face]),
                                          np.concatenate([src.xyz, dst.xyz])))
        rows, cols = at[:s], at[s:] if destinations is not None else at
        want = np.zeros((len(pts.face), len(pts.face)), dtype=bool)
        want[rows[:, None], cols[None, :]] = True
        want = np.triu(want | want.T, 1)  # each unordered distinct pair once
        token = cancel.current().child(deadline)
        try:
            tick = matrix.Ticker(progress)
            if effort == "fast":
                full = matrix.fast_pairs(self, pts, np.argwhere(want), token, tick)
            else:
                full = matrix.exact_matrix(self, pts, want, token, tick)
        finally:
            token.close()
        np.fill_diagonal(full, 0.0)
        return full[rows[:, None], cols[None, :]]

    def bounded_matrix(self, points: ArrayLike, *, neighbours: int = 8,
                       exact_until: float | None = None, deadline: float | None = None,
                       pair_search: Callable[[NDArray[np.float64], NDArray[np.float64],
                                              CancelToken], NDArray[np.float64]] | None = None
                       ) -> BoundedMatrix:
        """Certified upper bounds of every pairwise surface distance, exact where it pays.

        For a fleet plan: the solver ranks on these numbers, and every leg it chooses
        is then answered exactly (most are exact already).

        Parameters
        ----------
        points : (P, 2|3)
        neighbours : int
            Each point's this many nearest others (by the straight chord) are searched
            exactly, nearest first, until ``exact_until``; the edge searches reach a
            little beyond the farthest of them, until then too.
        exact_until, deadline : float, optional
            ``time.monotonic()`` values: the exact searches stop at the first (what
            they finished is kept), the whole call raises :class:`SolveTimeout` past
            the second.
        pair_search : callable, optional
            Where the exact searches run (default: this solver's threads):
            ``pair_search(a, b, token)`` answers the exact surface distance of each
            pair of snapped points ``(a[k], b[k])`` as this solver would, nan for the
            pairs it has not answered once ``token`` is set (at ``exact_until`` or on
            cancellation).  The service passes one that runs them on a cluster.

        Returns
        -------
        BoundedMatrix

        Notes
        -----
        Upper bounds: the traditional Dijkstra over mesh edges from each point, out to
        a little beyond its ``neighbours``-th nearest point (a path along edges
        lies on the surface, so it is never shorter than the geodesic), the exact
        values, and chains of those through other points
        (:func:`planner.geodesic.bounds.close_upper_bounds`).  A pair that no chain
        joins but that lies in one passable piece gets a full edge search.  Pairs in
        different pieces are ``np.inf``: no path joins them.
        """
        pts, at = self._distinct(self._snap(points, "points"))
        upper, exact = matrix.bounded(self, pts, neighbours=neighbours, exact_until=exact_until,
                                      deadline=deadline, pair_search=pair_search)
        return BoundedMatrix(upper=upper[at[:, None], at[None, :]],
                             exact=exact[at[:, None], at[None, :]])

    def pair_distances(self, a: ArrayLike, b: ArrayLike, *, deadline: float | None = None
                       ) -> NDArray[np.float64]:
        """Exact surface distance of each pair ``(a[k], b[k])``.

        Returns
        -------
        (K,) float64, np.inf where no passable path joins the pair
        """
        pa, pb = self._snap(a, "a"), self._snap(b, "b")
        if len(pa.face) != len(pb.face):
            raise InvalidInput("a and b must hold the same number of points",
                               {"a": len(pa.face), "b": len(pb.face)})
        k = len(pa.face)
        if k == 0:
            return np.zeros(0)
        pts, at = self._distinct(Snapped(np.concatenate([pa.face, pb.face]),
                                          np.concatenate([pa.xyz, pb.xyz])))
        lo, hi = np.minimum(at[:k], at[k:]), np.maximum(at[:k], at[k:])
        pairs = np.unique(np.stack([lo, hi], axis=1), axis=0)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        token = cancel.current().child(deadline)
        try:
            values = matrix.exact_pairs(self, pts, self.ends(pts), pairs, token)
        finally:
            token.close()
        full = np.zeros((len(pts.face), len(pts.face)))
        full[pairs[:, 0], pairs[:, 1]] = full[pairs[:, 1], pairs[:, 0]] = values
        return full[at[:k], at[k:]]

    # ------------------------------------------- what a matrix uses (MatrixContext)
    def _distinct(self, pts: Snapped) -> tuple[Snapped, NDArray[np.int64]]:
        """The distinct points (equal to 1e-12 of the map's size) and each one's index."""
        keys = np.round(pts.xyz / self._scale * 1e12).astype(np.int64)
        _, first, at = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        return Snapped(pts.face[first], pts.xyz[first]), at.reshape(-1).astype(np.int64)

    def ends(self, pts: Snapped) -> list[End]:
        """How each point enters an exact search (see :class:`End`)."""
        return [surface_end(self.topology, int(f), p)
                for f, p in zip(pts.face, pts.xyz, strict=True)]

    def same_piece(self, pts: Snapped) -> NDArray[np.bool_]:
        """``(P, P)``: whether two points lie in one passable piece (else no path joins them)."""
        piece = self._piece[self.topology.faces[pts.face, 0]]
        return piece[:, None] == piece[None, :]

    def search_from_second(self, a: NDArray[np.float64], b: NDArray[np.float64]
                           ) -> NDArray[np.bool_]:
        """Whether the exact search of each pair (``a[k]``, ``b[k]``) should start at ``b[k]``.

        The search, keyed by the straight 3-D distance to its target, covers less
        when it starts at the end near which the surface strays farther from the
        straight chord between the two: the chord is sampled, each sample's height
        is compared with the surface's under it, and the gaps are weighted towards
        each end.  On the benchmark's terrains this picks the cheaper end of most
        pairs (within 2-4 % of the better end chosen in hindsight, 1.2-1.35x fewer
        windows than a fixed order, measured with 9 to 39 samples); the answer is the
        same either way.  A near tie (flat ground) is broken by the ends'
        coordinates, so a pair given the other way round is searched the same way.
        """
        f = np.linspace(0.0, 1.0, _CHORD_SAMPLES + 2)[1:-1]
        out = np.zeros(len(a), dtype=bool)
        step = max(1, 200_000 // len(f))  # pairs per chunk: bounded temporaries
        for c in range(0, len(a), step):
            pa, pb = a[c:c + step], b[c:c + step]
            chord = pa[:, None, :] + f[None, :, None] * (pb - pa)[:, None, :]
            surface = self._locator.locate(chord[..., :2].reshape(-1, 2)).xyz[:, 2]
            gap = np.nan_to_num(np.abs(surface.reshape(len(pa), -1) - chord[..., 2]))
            lean = gap @ f - gap @ (1.0 - f)
            out[c:c + step] = lean > 0.0
            for k in np.flatnonzero(np.abs(lean) <= 1e-9 * self._scale):
                out[c + k] = _canonical_flip(pa[k], pb[k])
        return out

    # ---------------------------------------------------------------- internals
    def exact_pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64], *,
                   path: bool, ends: tuple[End, End] | None = None,
                    token: CancelToken | None = None, store: SearchStore | None = None
                    ) -> tuple[float, NDArray[np.int64] | list[Leg] | None]:
        """Exact distance from ``a`` (in face ``fa``) to ``b`` and, if asked, its channel
        (or its legs, when the path passes a vertex where two passable pieces meet).

        ``ends``: the two points' :meth:`_end`, when the caller has them already;
        ``token``: the computation's cancel token (default :func:`planner.cancel.current`),
        whose flag the search reads; a set token raises instead of an answer.
        ``store``: the calling thread's search arrays, when it runs many searches.
        """
        token = token if token is not None else cancel.current()
        t = self.topology
        if self._piece[t.faces[fa, 0]] != self._piece[t.faces[fb, 0]]:
            return np.inf, None
        first, second = ends if ends is not None else (surface_end(t, fa, a), surface_end(t, fb, b))
        src_vertex, tv = first.vertex, second.vertex
        area = float(ellipse_area(np.array(np.linalg.norm(b - a))))
        # no window cap: an answer is exact, never the seeded one (see max_windows); a
        # search alone gets room for the windows it is expected to make
        if store is None:
            store = SearchStore.reserved(self.density.pair * area, len(t.vertices))
        res = run_exact_search(t, first, a, second.face, second.bary, second.vertices,
                               goals=b[None, :], max_windows=_UNCAPPED, stop=token.flag,
                               store=store, landmarks=self.landmarks)
        t_dist, v_dist, t_win, t_src, v_win, v_src, w_edge, w_parent = res
        if np.isnan(t_dist[0]):
            token.check()  # stopped: raises
            raise RuntimeError("an uncapped exact search gave up")
        self.density.learn("pair", len(w_edge), area)
        at_vertex = tv >= 0 and v_dist[tv] <= t_dist[0]
        dist = float(v_dist[tv] if at_vertex else t_dist[0])
        if not path or not np.isfinite(dist):
            return dist, None
        n = t.vertices.shape[0]
        rev: list[int] = []
        if at_vertex:
            rev.append(tv)
            win, ps = int(v_win[tv]), int(v_src[tv])
        else:
            win, ps = int(t_win[0]), int(t_src[0])
        for _ in range(n + 1):
            while win >= 0:
                rev.append(n + int(w_edge[win]))
                win = int(w_parent[win])
            if ps < 0 or ps == src_vertex:
                break
            rev.append(ps)
            win, ps = int(v_win[ps]), int(v_src[ps])
        if src_vertex >= 0:
            rev.append(src_vertex)
        channel = channel_from_nodes(t, n, 1, rev[::-1], fa, fb, self._scratch())
        if channel is None:
            # no chain of faces joined by edges: the path passes a pinch vertex (two
            # passable pieces meeting at one vertex, as slope limits make); each leg
            # between the vertices it bends at has its own channel
            inner = rev[::-1][(1 if src_vertex >= 0 else 0):len(rev) - (1 if at_vertex else 0)]
            legs = split_legs(t, self._scratch, inner, fa, a, src_vertex, fb, b,
                              tv if at_vertex else -1)
            if legs is not None:
                return dist, legs
            # not seen in tests; the seeded refinement gives the geometry
            seeded, channel = self.seeded.pair(fa, a, fb, b)
            return min(dist, seeded), channel
        final, _ = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                          t.corner_angles, t.vertex_angle, channel, a, b, self._scratch())
        return dist, final

    def _dijkstra_route(self, ends: Snapped) -> SurfacePath:
        graph = self.vertex_graph
        dist, pred = graph.search(ends.face[:1], ends.xyz[:1])
        assert pred is not None
        d, via = graph.gather(dist, ends.face[1:], ends.xyz[1:])
        if not np.isfinite(d[0, 0]):
            raise Unreachable("no passable path joins the two points")
        nodes: list[int] = []
        cur = int(via[0, 0])
        while 0 <= cur < graph.n_nodes:
            nodes.append(cur)
            cur = int(pred[0, cur])
        nodes.reverse()
        pts = np.concatenate([ends.xyz[:1], graph.positions[nodes], ends.xyz[1:]])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        return SurfacePath(distance=length, points=pts, method="dijkstra")


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise InvalidInput(f"unknown method {method!r}; use one of {', '.join(METHODS)}",
                           {"field": "method"})


def _point(p: ArrayLike, what: str) -> NDArray[np.float64]:
    arr = check_query_points(p, what)
    if len(arr) != 1:
        raise InvalidInput(f"{what} must be one [x, y] point", {"field": what})
    return arr[0]


def _default_threads() -> int:
    return max(1, min(usable_cpus(), 4))


def _canonical_flip(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Order the two ends of a query the same way whichever is given first."""
    return bool(tuple(b.tolist()) < tuple(a.tolist()))


def shortest_path(terrain: TerrainMesh, a: ArrayLike, b: ArrayLike, *,
                  method: str = "extended") -> SurfacePath:
    """One-shot :meth:`SurfaceSolver.route`."""
    return SurfaceSolver(terrain).route(a, b, method=method)


def distance_matrix(terrain: TerrainMesh, sources: ArrayLike,
                    destinations: ArrayLike | None = None, *,
                    method: str = "extended") -> NDArray[np.float64]:
    """One-shot :meth:`SurfaceSolver.matrix`."""
    return SurfaceSolver(terrain).matrix(sources, destinations, method=method)
