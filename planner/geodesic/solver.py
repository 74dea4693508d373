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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from planner import cancel
from planner.cancel import CancelToken
from planner.errors import (
    InObstacle,
    InvalidInput,
    OutsideMap,
    Unreachable,
)
from planner.geodesic import matrix
from planner.geodesic.bounds import (
    close_upper_bounds,
    ellipse_area,
    neighbour_pairs,
)
from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.exact import SearchStore, exact_search
from planner.geodesic.refine import refine, route_length
from planner.geodesic.seeded import SeededRefiner
from planner.geodesic.steiner import SearchGraph, edge_graph
from planner.parallel import usable_cpus
from planner.terrain import (
    FaceLocator,
    MeshTopology,
    TerrainMesh,
    build_topology,
    check_query_points,
)

__all__ = ["METHODS", "BoundedMatrix", "SurfacePath", "SurfaceSolver", "distance_matrix",
           "shortest_path"]

METHODS = ("extended", "dijkstra")
_CHORD_SAMPLES = 15  # points along a pair's chord that choose the end to search from
_WINDOWS_PER_VERTEX = 30.0  # first guess of a search's window density, before any search
# first guess of how many more windows per area a propagation in distance order meets
# than an A* search (rows chosen at 4x made the benchmark's 16k matrix 2x slower)
_ROW_PENALTY = 10.0

_PREPARED_FORMAT = 1  # bump when prepared_arrays changes what it holds
_TOPOLOGY_ARRAYS = ("edges", "face_edges", "edge_faces", "corner_angles", "vertex_angle",
                    "rim_vertex", "vertex_faces_ptr", "vertex_faces")


@dataclass(frozen=True)
class SurfacePath:
    """A path on the surface.

    Attributes
    ----------
    distance : float
        Surface length; equals the length of ``points``.
    points : (K, 3) float64
        From the snapped start to the snapped end; consecutive points share a face.
    method : str
    """

    distance: float
    points: NDArray[np.float64]
    method: str


@dataclass(frozen=True)
class BoundedMatrix:
    """Certified upper bounds of pairwise surface distances (:meth:`SurfaceSolver.bounded_matrix`).

    Attributes
    ----------
    upper : (P, P) float64
        Never below the surface distance; ``np.inf`` only where no path exists.
    exact : (P, P) bool
        Where ``upper`` is the exact surface distance.
    """

    upper: NDArray[np.float64]
    exact: NDArray[np.bool_]


@dataclass(frozen=True)
class _Leg:
    """One straight leg of a route that passes pinch vertices: its channel and ends."""

    channel: NDArray[np.int64]
    start: NDArray[np.float64]
    end: NDArray[np.float64]


@dataclass(frozen=True)
class _End:
    """A surface point as either end of an exact search: as the source, the faces
    holding it (its fan at a vertex) and the vertex it sits on (-1: none); as the
    target, its face (1,), barycentric coordinates (1, 3) and vertex (1,)."""

    faces: NDArray[np.int64]
    vertex: int
    face: NDArray[np.int64]
    bary: NDArray[np.float64]
    vertices: NDArray[np.int64]


@dataclass(frozen=True)
class _Snapped:
    face: NDArray[np.int64]  # (K,) index into the passable faces
    xyz: NDArray[np.float64]  # (K, 3)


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
        Windows one exact search may hold (about 90 bytes each); a pair that needs
        more is answered from the seeds instead, so memory stays bounded on huge maps.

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
        pfaces = terrain.faces[self._pass_faces]
        if len(pfaces) == 0:
            pfaces = np.zeros((0, 3), dtype=np.int64)
        if prepared is None:
            # the locator's bucket grid and the topology are independent and numpy
            # releases the GIL in their sorts: built side by side
            with ThreadPoolExecutor(max_workers=1) as side:
                locator = side.submit(FaceLocator, verts, terrain.faces, terrain.passable)
                self.topology: MeshTopology = build_topology(verts, pfaces)
                self._locator = locator.result()
            self._edges: SearchGraph = edge_graph(self.topology)
            # passable pieces (joined through shared vertices too): a pair in two pieces
            # is unreachable without a search over the whole of its piece
            n_v = len(verts)
            adjacency = csr_matrix((np.ones(len(self._edges.indices)), self._edges.indices,
                                    self._edges.indptr), shape=(n_v, n_v))
            self._piece = connected_components(adjacency, directed=False)[1].astype(np.int64)
        else:
            self._restore(prepared, pfaces)
        polys = [shapely.Polygon(r) for r in terrain.obstacles]
        self._blocked = shapely.union_all(polys) if polys else None
        if self._blocked is not None:
            shapely.prepare(self._blocked)
        self._scale = float(np.ptp(verts, axis=0).max()) or 1.0
        # the edge graph's weights are the edges' lengths, each edge twice
        weights = self._edges.weights
        self._edge_length = float(weights.mean()) if len(weights) else 0.0
        box = np.ptp(verts[:, :2], axis=0)
        pair = _WINDOWS_PER_VERTEX * len(verts) / max(float(box[0] * box[1]), 1e-300)
        # windows per unit area; a row's is _ROW_PENALTY times the pairs' until one is seen,
        # a goal row's (per unit of its ellipses' summed area) the pairs'
        self._density = {"pair": pair, "row": 0.0, "goal": 0.0}
        # the seeded paths serve only fast matrices and the window-cap fallback; their
        # Steiner graph is built on first use (most of the memory per vertex)
        self._seeded = SeededRefiner(
            self.topology, steiner_points=int(steiner_points), max_via=int(max_via),
            via_slack=float(via_slack), via_rings=int(via_rings), n_improve=int(n_improve),
            max_flips=int(max_flips))

    def prepared_arrays(self) -> dict[str, NDArray[Any]]:
        """What preparing this solver computed, as plain arrays (``prepared=`` takes them).

        A caller that keeps them beside the map (the service's store does) prepares the
        map again by loading instead of rebuilding; the Steiner graph, built on first
        use, is not among them.
        """
        t = self.topology
        out: dict[str, NDArray[Any]] = {
            "format": np.array([_PREPARED_FORMAT]),
            "piece": self._piece,
            "edges_indptr": self._edges.indptr, "edges_indices": self._edges.indices,
            "edges_weights": self._edges.weights,
        }
        out |= {f"locator{name}": value for name, value in self._locator.arrays().items()}
        out |= {f"topology_{name}": getattr(t, name) for name in _TOPOLOGY_ARRAYS}
        return out

    def _restore(self, prepared: Mapping[str, NDArray[Any]], pfaces: NDArray[np.int64]) -> None:
        """Take :meth:`prepared_arrays` of the same terrain; ValueError when they do not fit."""
        terrain = self.terrain
        verts = terrain.vertices
        try:
            if int(np.asarray(prepared["format"]).reshape(-1)[0]) != _PREPARED_FORMAT:
                raise ValueError("prepared arrays of another format")
            self._locator = FaceLocator.from_arrays(
                verts, terrain.faces, terrain.passable,
                {k.removeprefix("locator"): v for k, v in prepared.items()
                 if k.startswith("locator")})
            self.topology = MeshTopology(
                vertices=verts, faces=pfaces,
                **{name: np.asarray(prepared[f"topology_{name}"]) for name in _TOPOLOGY_ARRAYS})
            self._edges = SearchGraph(
                n_nodes=len(verts), positions=verts, indptr=prepared["edges_indptr"],
                indices=prepared["edges_indices"], weights=prepared["edges_weights"],
                face_nodes=self.topology.faces.astype(np.int64))
            self._piece = np.asarray(prepared["piece"])
        except KeyError as exc:
            raise ValueError(f"prepared arrays lack {exc}") from None
        except (TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"prepared arrays of the wrong kind: {exc}") from None
        t, n, m = self.topology, len(verts), len(pfaces)
        if (t.face_edges.shape != (m, 3) or t.vertex_angle.shape != (n,) or
                t.edge_faces.shape != (len(t.edges), 2) or self._piece.shape != (n,) or
                self._edges.indptr.shape != (n + 1,) or
                t.vertex_faces_ptr.shape != (n + 1,) or
                (len(t.edges) and int(t.edges.max()) >= n)):
            raise ValueError("the prepared arrays do not fit the terrain")

    @property
    def _steiner_graph(self) -> SearchGraph | None:
        """The Steiner seeding graph once built (None before its first use)."""
        return self._seeded.built

    def _scratch(self) -> NDArray[np.int64]:
        return self._seeded.scratch()

    @property
    def nbytes(self) -> int:
        """Memory held by the precomputation, in bytes (the Steiner graph once built)."""
        t = self.terrain
        steiner = 0 if self._steiner_graph is None else self._steiner_graph.nbytes
        return int(t.vertices.nbytes + t.faces.nbytes + t.passable.nbytes +
                   self._locator.nbytes + self.topology.nbytes + steiner +
                   self._edges.nbytes + self._pass_faces.nbytes + self._to_pass.nbytes +
                   self._piece.nbytes)

    @property
    def bytes_per_vertex(self) -> float:
        """Memory of the precomputation per mesh vertex."""
        return self.nbytes / max(self.terrain.n_vertices, 1)

    # ------------------------------------------------------------------ points
    def classify(self, points: ArrayLike) -> tuple[NDArray[np.float64], list[str]]:
        """Drop points onto the surface without raising.

        Returns
        -------
        xyz : (K, 3) float64, nan rows where the status is not ``"ok"``
        status : list of ``"ok"``, ``"outside_map"`` or ``"in_obstacle"``
        """
        _, xyz, status = self._classify(check_query_points(points))
        return xyz, status

    def _classify(self, xy: NDArray[np.float64]
                  ) -> tuple[NDArray[np.int64], NDArray[np.float64], list[str]]:
        """Faces (of the whole mesh), surface points and statuses of validated ``xy``."""
        loc = self._locator.locate(xy)
        status = np.where(loc.face < 0, "outside_map",
                          np.where(loc.passable, "ok", "in_obstacle")).astype(object)
        if self._blocked is not None and len(xy):
            # an obstacle's rim is inside the map, with the same tolerance as the map's rim
            inside = shapely.contains_xy(self._blocked, xy[:, 0], xy[:, 1])
            near_rim = shapely.distance(self._blocked.boundary,
                                        shapely.points(xy)) <= 1e-9 * self._scale
            status[(status == "ok") & inside & ~near_rim] = "in_obstacle"
        xyz = np.where((status == "ok")[:, None], loc.xyz, np.nan)
        return loc.face, xyz, [str(s) for s in status]

    def locate(self, points: ArrayLike) -> NDArray[np.float64]:
        """Drop points onto the surface.

        Returns
        -------
        xyz : (K, 3) float64

        Raises
        ------
        OutsideMap, InObstacle
            With ``detail={"index": i}`` for the first bad point.
        """
        return self._snap(points, "points").xyz

    def _snap(self, points: ArrayLike, what: str) -> _Snapped:
        xy = check_query_points(points, what)
        face, xyz, status = self._classify(xy)
        for i, s in enumerate(status):
            if s == "outside_map":
                raise OutsideMap(f"{what}[{i}] {xy[i].tolist()} lies outside the map",
                                 {"field": what, "index": i})
            if s == "in_obstacle":
                raise InObstacle(f"{what}[{i}] {xy[i].tolist()} lies inside an obstacle or an "
                                 f"impassable area", {"field": what, "index": i})
        return _Snapped(face=self._to_pass[face], xyz=xyz)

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
            ends = _Snapped(ends.face[::-1].copy(), ends.xyz[::-1].copy())
        dist, channel = self._exact_pair(int(ends.face[0]), ends.xyz[0], int(ends.face[1]),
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
            dist, _ = self._edges.search(src.face, src.xyz, predecessors=False)
            out = self._edges.gather(dist, dst.face, dst.xyz)[0]
            same = np.all(np.abs(src.xyz[:, None, :] - dst.xyz[None, :, :]) <=
                          1e-12 * self._scale, axis=2)
            out[same | (out < 1e-200)] = 0.0
            return out
        pts, at = self._distinct(src if destinations is None else
                                 _Snapped(np.concatenate([src.face, dst.face]),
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
        snapped = self._snap(points, "points")
        pts, at = self._distinct(snapped)
        n = len(pts.face)
        token = cancel.current().child(deadline)
        try:
            upper = np.full((n, n), np.inf)
            exact = np.eye(n, dtype=bool)
            np.fill_diagonal(upper, 0.0)
            if n > 1:
                chord = np.linalg.norm(pts.xyz[:, None, :] - pts.xyz[None, :, :], axis=2)
                pairs = neighbour_pairs(chord, neighbours)
                pairs = pairs[self._same_piece(pts)[pairs[:, 0], pairs[:, 1]]]
                ends = self._ends(pts)
                limit = token.child(exact_until)
                # the exact searches run on their threads (the kernels release the GIL)
                # while this thread runs the edge searches (csgraph holds it)
                with ThreadPoolExecutor(max_workers=1) as side:
                    if pair_search is None:
                        found = side.submit(matrix.exact_pairs, self, pts, ends, pairs, limit,
                                            partial=True)
                    else:
                        pairs = pairs[matrix.goal_order(self, pts, pairs)]
                        found = side.submit(pair_search, pts.xyz[pairs[:, 0]],
                                            pts.xyz[pairs[:, 1]], limit)
                    upper = np.minimum(upper, matrix.edge_bounds(self, pts, chord, neighbours,
                                                                limit))
                    values = found.result()
                limit.close()
                token.check()
                done = ~np.isnan(values)
                i, j = pairs[done, 0], pairs[done, 1]
                upper[i, j] = upper[j, i] = values[done]
                exact[i, j] = exact[j, i] = True
                upper = close_upper_bounds(upper)
                upper = matrix.fill_unjoined(self, pts, upper, token)
        finally:
            token.close()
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
        pts, at = self._distinct(_Snapped(np.concatenate([pa.face, pb.face]),
                                          np.concatenate([pa.xyz, pb.xyz])))
        lo, hi = np.minimum(at[:k], at[k:]), np.maximum(at[:k], at[k:])
        pairs = np.unique(np.stack([lo, hi], axis=1), axis=0)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        token = cancel.current().child(deadline)
        try:
            values = matrix.exact_pairs(self, pts, self._ends(pts), pairs, token)
        finally:
            token.close()
        full = np.zeros((len(pts.face), len(pts.face)))
        full[pairs[:, 0], pairs[:, 1]] = full[pairs[:, 1], pairs[:, 0]] = values
        return full[at[:k], at[k:]]

    # ---------------------------------------------------------- matrix internals
    def _distinct(self, pts: _Snapped) -> tuple[_Snapped, NDArray[np.int64]]:
        """The distinct points (equal to 1e-12 of the map's size) and each one's index."""
        keys = np.round(pts.xyz / self._scale * 1e12).astype(np.int64)
        _, first, at = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        return _Snapped(pts.face[first], pts.xyz[first]), at.reshape(-1).astype(np.int64)

    def _ends(self, pts: _Snapped) -> list[_End]:
        return [self._end(int(f), p) for f, p in zip(pts.face, pts.xyz, strict=True)]

    def _same_piece(self, pts: _Snapped) -> NDArray[np.bool_]:
        """``(P, P)``: whether two points lie in one passable piece (else no path joins them)."""
        piece = self._piece[self.topology.faces[pts.face, 0]]
        return piece[:, None] == piece[None, :]

    def _learn_density(self, kind: str, windows: int, area: float) -> None:
        """Fold one search's windows per unit of area into the running estimate of its
        kind (``"pair"``: A* over an ellipse, ``"row"``: a propagation over a disc,
        ``"goal"``: A* towards several targets in turn, over their ellipses' summed
        area, which they share)."""
        if area > 0.0 and windows > 0:
            seen = windows / area
            old = self._density[kind]
            self._density[kind] = seen if old == 0.0 else 0.8 * old + 0.2 * seen

    def _goal_density(self) -> float:
        """Windows per unit of summed ellipse area of A* towards targets in turn."""
        return self._density["goal"] or self._density["pair"]

    def _row_density(self) -> float:
        """Windows per unit area of a propagation: measured, or a multiple of the pairs'."""
        return self._density["row"] or _ROW_PENALTY * self._density["pair"]

    # ---------------------------------------------------------------- internals
    def _search_from_second(self, a: NDArray[np.float64], b: NDArray[np.float64]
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

    def _end(self, face: int, p: NDArray[np.float64]) -> _End:
        """How surface point ``p`` of ``face`` enters an exact search, at either end."""
        t = self.topology
        bary = _bary(t.vertices[t.faces[face]], p)
        k = int(np.argmax(bary))
        if bary[k] >= 1.0 - 1e-9:
            v = int(t.faces[face, k])
            fan = t.vertex_faces[t.vertex_faces_ptr[v]:t.vertex_faces_ptr[v + 1]]
            return _End(fan, v, np.array([face]), bary[None, :], np.array([v]))
        k = int(np.argmin(bary))
        if bary[k] <= 1e-9:
            e = t.face_edges[face, (k + 1) % 3]  # the edge opposite corner k
            other = t.edge_faces[e]
            holding = other[other >= 0].astype(np.int64)
            return _End(holding, -1, np.array([face]), bary[None, :], np.array([-1]))
        return _End(np.array([face]), -1, np.array([face]), bary[None, :], np.array([-1]))

    def _exact_pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64], *,
                    path: bool, ends: tuple[_End, _End] | None = None,
                    token: CancelToken | None = None, store: SearchStore | None = None
                    ) -> tuple[float, NDArray[np.int64] | list[_Leg] | None]:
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
        first, second = ends if ends is not None else (self._end(fa, a), self._end(fb, b))
        src_vertex, tv = first.vertex, second.vertex
        res = exact_search(t.vertices, t.faces, t.face_edges, t.edge_faces, t.vertex_faces_ptr,
                           t.vertex_faces, t.vertex_angle, t.corner_angles, t.rim_vertex,
                           first.faces, a, src_vertex, second.face, second.bary,
                           second.vertices, np.inf, b[None, :], self.max_windows, token.flag,
                           SearchStore.fresh() if store is None else store.arrays)
        t_dist, v_dist, t_win, t_src, v_win, v_src, w_edge, w_parent, grown = res
        if store is not None:
            store.keep(grown)
        if np.isnan(t_dist[0]):
            token.check()
            return self._seeded.pair(fa, a, fb, b)
        self._learn_density("pair", len(w_edge),
                            float(ellipse_area(np.array(np.linalg.norm(b - a)))))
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
            legs = self._legs(inner, fa, a, src_vertex, fb, b, tv if at_vertex else -1)
            if legs is not None:
                return dist, legs
            # not seen in tests; the seeded refinement gives the geometry
            seeded, channel = self._seeded.pair(fa, a, fb, b)
            return min(dist, seeded), channel
        final, _ = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                          t.corner_angles, t.vertex_angle, channel, a, b, self._scratch())
        return dist, final

    def _legs(self, nodes: list[int], fa: int, a: NDArray[np.float64], va: int, fb: int,
              b: NDArray[np.float64], vb: int) -> list[_Leg] | None:
        """Split an exact search's path at the vertices it bends at, one refined
        channel per leg; None if a leg has none.

        ``nodes`` are the path's vertex and ``n + edge`` nodes strictly between ``a``
        (in face ``fa``, on vertex ``va`` or -1) and ``b`` (``fb``, ``vb``).  A geodesic
        is straight between its bend vertices, so the legs' lengths add up to the
        searched distance.
        """
        t = self.topology
        n = t.vertices.shape[0]
        # each stop: (point, face holding it, its vertex or -1)
        stops: list[tuple[NDArray[np.float64], int, int]] = [(a, fa, va)]
        between: list[list[int]] = [[]]  # the edge nodes crossed after each stop
        for node in nodes:
            if node < n:
                stops.append((t.vertices[node], -1, node))
                between.append([])
            else:
                between[-1].append(node)
        stops.append((b, fb, vb))
        legs: list[_Leg] = []
        for k, edges in enumerate(between):
            (p, pf, pv), (q, qf, qv) = stops[k], stops[k + 1]
            first = self._leg_face(pf, pv, edges[0] - n if edges else -1, qf, qv)
            last = self._leg_face(qf, qv, edges[-1] - n if edges else -1, pf, pv)
            if first < 0 or last < 0:
                return None
            if not edges and first != last:
                last = first
            channel = channel_from_nodes(t, n, 1, edges, first, last, self._scratch())
            if channel is None:
                return None
            final, _ = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                              t.corner_angles, t.vertex_angle, channel, p, q, self._scratch())
            legs.append(_Leg(final, p, q))
        return legs

    def _leg_face(self, face: int, vertex: int, edge: int, other_face: int,
                  other_vertex: int) -> int:
        """The face a leg starts in at a stop (a point in ``face``, on ``vertex`` or -1):
        the face holding ``vertex`` beside the leg's first crossed ``edge``, or, with no
        edge crossed, one holding both stops; -1 when there is none."""
        t = self.topology
        if vertex < 0:
            return face
        if edge >= 0:
            cands = t.edge_faces[edge]
        else:
            cands = t.vertex_faces[t.vertex_faces_ptr[vertex]:t.vertex_faces_ptr[vertex + 1]]
        for f in cands.tolist():
            if f < 0 or vertex not in t.faces[f]:
                continue
            if edge >= 0 or (other_vertex >= 0 and other_vertex in t.faces[f]) or \
                    (other_vertex < 0 and f == other_face):
                return int(f)
        return -1

    def _dijkstra_route(self, ends: _Snapped) -> SurfacePath:
        graph = self._edges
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


def _bary(tri: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Barycentric coordinates of ``p`` in triangle ``tri`` (3, 3), clipped to the face."""
    e1, e2, r = tri[1] - tri[0], tri[2] - tri[0], p - tri[0]
    a11, a12, a22 = e1 @ e1, e1 @ e2, e2 @ e2
    b1, b2 = r @ e1, r @ e2
    det = a11 * a22 - a12 * a12
    u = (b1 * a22 - b2 * a12) / det
    w = (a11 * b2 - a12 * b1) / det
    out = np.clip(np.array([1.0 - u - w, u, w]), 0.0, 1.0)
    return out / out.sum()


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
