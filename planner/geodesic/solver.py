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

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from planner.errors import InObstacle, InvalidInput, OutsideMap, SolveTimeout, Unreachable
from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.exact import exact_search
from planner.geodesic.refine import improve_sides, refine, route_length
from planner.geodesic.steiner import SearchGraph, edge_graph, steiner_graph
from planner.parallel import usable_cpus
from planner.terrain import (
    FaceLocator,
    MeshTopology,
    TerrainMesh,
    build_topology,
    check_query_points,
)

__all__ = ["METHODS", "SurfacePath", "SurfaceSolver", "distance_matrix", "shortest_path"]

METHODS = ("extended", "dijkstra")
_CHORD_SAMPLES = 15  # points along a pair's chord that choose the end to search from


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
class _Route:
    length: float
    channel: NDArray[np.int64]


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
                 max_windows: int = 2_000_000) -> None:
        self.terrain = terrain
        self.max_windows = min(int(max_windows), 2**31 - 2)  # the search's int32 indices
        self.threads = int(threads) if threads is not None else _default_threads()
        self.n_improve = int(n_improve)
        self.max_flips = int(max_flips)
        self.max_via = int(max_via)
        self.via_slack = float(via_slack)
        self.via_rings = int(via_rings)
        self.steiner_points = int(steiner_points)
        verts = terrain.vertices
        self._locator = FaceLocator(verts, terrain.faces, terrain.passable)
        self._pass_faces = np.flatnonzero(terrain.passable).astype(np.int64)
        self._to_pass = np.full(terrain.n_faces, -1, dtype=np.int64)
        self._to_pass[self._pass_faces] = np.arange(len(self._pass_faces))
        pfaces = terrain.faces[self._pass_faces]
        if len(pfaces) == 0:
            pfaces = np.zeros((0, 3), dtype=np.int64)
        self.topology: MeshTopology = build_topology(verts, pfaces)
        # the seeding graph serves only fast matrices and the window-cap fallback: built
        # on first use (most of the memory per vertex)
        self._steiner_graph: SearchGraph | None = None
        self._steiner_lock = threading.Lock()
        self._edges: SearchGraph = edge_graph(self.topology)
        # passable pieces (joined through shared vertices too): a pair in two pieces is
        # unreachable without a search over the whole of its piece
        n_v = len(verts)
        adjacency = csr_matrix((np.ones(len(self._edges.indices)), self._edges.indices,
                                self._edges.indptr), shape=(n_v, n_v))
        self._piece = connected_components(adjacency, directed=False)[1].astype(np.int64)
        polys = [shapely.Polygon(r) for r in terrain.obstacles]
        self._blocked = shapely.union_all(polys) if polys else None
        if self._blocked is not None:
            shapely.prepare(self._blocked)
        self._scale = float(np.ptp(verts, axis=0).max()) or 1.0
        self._local = threading.local()  # per-thread scratch for the kernels

    @property
    def _steiner(self) -> SearchGraph:
        """The Steiner seeding graph, built on first use (thread-safe)."""
        graph = self._steiner_graph
        if graph is None:
            with self._steiner_lock:
                if self._steiner_graph is None:
                    self._steiner_graph = steiner_graph(self.topology, self.steiner_points)
                graph = self._steiner_graph
        return graph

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
               effort: str = "exact") -> NDArray[np.float64]:
        """Surface distances from every source to every destination.

        Parameters
        ----------
        sources : (S, 2|3)
        destinations : (D, 2|3), default ``sources``
        method : ``"extended"`` or ``"dijkstra"``
        deadline : float, optional
            ``time.monotonic()`` value after which :class:`SolveTimeout` is raised.
        effort : ``"exact"`` or ``"fast"``
            ``"fast"`` refines only the two Steiner seeds of each pair (no via
            seeds, no side flips): a true surface path length, never shorter than
            the geodesic and usually equal to it, several times cheaper; good
            for ranking targets in a plan, whose legs are then routed exactly.

        Returns
        -------
        dist : (S, D) float64, np.inf where no passable path exists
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
        if destinations is None:
            pts, offset = src, 0
        else:
            pts = _Snapped(np.concatenate([src.face, dst.face]),
                           np.concatenate([src.xyz, dst.xyz]))
            offset = s
        # each distinct pair once, its ends in canonical order (the matrix is symmetric)
        keys = [tuple(p) for p in np.round(pts.xyz / self._scale * 1e12).astype(np.int64)]
        cells: dict[tuple[tuple[int, ...], tuple[int, ...]], list[tuple[int, int]]] = {}
        ends: dict[tuple[tuple[int, ...], tuple[int, ...]], tuple[int, int]] = {}
        out = np.full((s, d), np.inf)
        for i in range(s):
            for j in range(d):
                qa, qb = i, offset + j
                if keys[qa] == keys[qb]:
                    out[i, j] = 0.0
                    continue
                if _canonical_flip(pts.xyz[qa], pts.xyz[qb]):
                    qa, qb = qb, qa
                key = (keys[qa], keys[qb])
                cells.setdefault(key, []).append((i, j))
                ends.setdefault(key, (qa, qb))
        pairs = list(ends.items())
        if effort == "exact" and pairs:
            # search each pair from the end that makes the search smaller
            first = np.array([q[0] for _, q in pairs])
            second = np.array([q[1] for _, q in pairs])
            swap = self._search_from_second(pts.xyz[first], pts.xyz[second])
            pairs = [(key, (b, a) if sw else (a, b))
                     for (key, _), a, b, sw in zip(pairs, first.tolist(), second.tolist(), swap,
                                                   strict=True)]
        if effort == "fast":
            dist, pred = self._steiner.search(pts.face, pts.xyz)
            assert pred is not None

            def solve(qa: int, qb: int) -> float:
                route = self._refine_pair(dist, pred, pts, qa, qb, full=False)
                return np.inf if route is None else route.length
        else:
            prepared = [self._end(int(f), p) for f, p in zip(pts.face, pts.xyz, strict=True)]

            def solve(qa: int, qb: int) -> float:
                return self._exact_pair(int(pts.face[qa]), pts.xyz[qa], int(pts.face[qb]),
                                        pts.xyz[qb], path=False,
                                        ends=(prepared[qa], prepared[qb]))[0]

        def run(chunk: list[tuple[tuple[tuple[int, ...], tuple[int, ...]], tuple[int, int]]]
                ) -> list[float]:
            values = []
            for _, (qa, qb) in chunk:
                if deadline is not None and time.monotonic() > deadline:
                    raise SolveTimeout("the distance matrix did not finish within its time bound")
                values.append(solve(qa, qb))
            return values

        n_run = max(1, min(self.threads, len(pairs)))
        if n_run == 1:
            values = run(pairs)
        else:
            # the kernels release the GIL: pairs run side by side, taken from a shared
            # queue in small chunks, the farthest first (a pair's cost grows with the
            # square of its length), so no thread is left with the long tail
            span = np.array([np.linalg.norm(pts.xyz[qa] - pts.xyz[qb]) for _, (qa, qb) in pairs])
            order = np.argsort(-span, kind="stable")
            size = 4
            chunks = [[pairs[k] for k in order[c:c + size]] for c in range(0, len(order), size)]
            with ThreadPoolExecutor(max_workers=n_run) as pool:
                parts = list(pool.map(run, chunks))
            values = [0.0] * len(pairs)
            for c, part in zip(range(0, len(order), size), parts, strict=True):
                for k, value in zip(order[c:c + size], part, strict=True):
                    values[k] = value
        for (key, _), value in zip(pairs, values, strict=True):
            for i, j in cells[key]:
                out[i, j] = value
        return out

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

    def _seeded_pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64]
                     ) -> tuple[float, NDArray[np.int64] | None]:
        """Length and channel from the Steiner seeds (bounded memory, usually exact)."""
        ends = _Snapped(np.array([fa, fb]), np.stack([a, b]))
        dist, pred = self._steiner.search(ends.face, ends.xyz)
        assert pred is not None
        route = self._refine_pair(dist, pred, ends, 0, 1)
        return (np.inf, None) if route is None else (route.length, route.channel)

    def _exact_pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64], *,
                    path: bool, ends: tuple[_End, _End] | None = None
                    ) -> tuple[float, NDArray[np.int64] | list[_Leg] | None]:
        """Exact distance from ``a`` (in face ``fa``) to ``b`` and, if asked, its channel
        (or its legs, when the path passes a vertex where two passable pieces meet).

        ``ends``: the two points' :meth:`_end`, when the caller has them already.
        """
        t = self.topology
        if self._piece[t.faces[fa, 0]] != self._piece[t.faces[fb, 0]]:
            return np.inf, None
        first, second = ends if ends is not None else (self._end(fa, a), self._end(fb, b))
        src_vertex, tv = first.vertex, second.vertex
        res = exact_search(t.vertices, t.faces, t.face_edges, t.edge_faces, t.vertex_faces_ptr,
                           t.vertex_faces, t.vertex_angle, t.corner_angles, t.rim_vertex,
                           first.faces, a, src_vertex, second.face, second.bary,
                           second.vertices, np.inf, b, self.max_windows)
        t_dist, v_dist, t_win, t_src, v_win, v_src, w_edge, w_parent = res
        if np.isnan(t_dist[0]):
            return self._seeded_pair(fa, a, fb, b)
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
            seeded, channel = self._seeded_pair(fa, a, fb, b)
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

    def _tree_nodes(self, pred: NDArray[np.int32], row: int, node: int) -> list[int]:
        """Graph nodes from the query of ``row`` to ``node`` (query excluded)."""
        graph_n = self._steiner.n_nodes
        out: list[int] = []
        cur = int(node)
        while cur >= 0 and cur < graph_n:
            out.append(cur)
            cur = int(pred[row, cur])
        out.reverse()
        return out

    def _refine_pair(self, dist: NDArray[np.float64], pred: NDArray[np.int32], pts: _Snapped,
                     qa: int, qb: int, full: bool = True) -> _Route | None:
        """Exact-refined route from query ``qa`` to query ``qb`` (rows of ``dist``)."""
        fa, fb = int(pts.face[qa]), int(pts.face[qb])
        a, b = pts.xyz[qa], pts.xyz[qb]
        rows = np.array([qa, qb])
        d, via = self._steiner.gather(dist[rows], pts.face[[qb, qa]], pts.xyz[[qb, qa]])
        if not np.isfinite(d[0, 0]) and not np.isfinite(d[1, 1]):
            return None
        if fa == fb:
            return _Route(float(np.linalg.norm(b - a)), np.array([fa], dtype=np.int64))
        n = self.topology.vertices.shape[0]
        seeds: list[list[int]] = []
        if np.isfinite(d[0, 0]):
            seeds.append(self._tree_nodes(pred, qa, int(via[0, 0])))
        if np.isfinite(d[1, 1]):
            seeds.append(self._tree_nodes(pred, qb, int(via[1, 1]))[::-1])
        tried: list[_Route] = []
        covered = np.zeros(n, dtype=bool)
        for nodes in seeds:
            self._try_seed(nodes, fa, fb, a, b, tried, covered)
        if not tried:
            return None
        if not full:
            return min(tried, key=lambda r: r.length)
        # via-vertex alternatives: valleys of d(a, u) + d(u, b) away from tried channels
        total = dist[qa, :n] + dist[qb, :n]
        bound = min(d[0, 0], d[1, 1]) * (1.0 + self.via_slack)
        edges = self.topology.edges
        lo = np.ones(n, dtype=bool)
        su, sv = total[edges[:, 0]], total[edges[:, 1]]
        lo[edges[:, 0][su > sv]] = False
        lo[edges[:, 1][sv > su]] = False
        ok = (total <= bound) & np.isfinite(total)
        # first the valleys' local minima (other corridors, e.g. round the other side of
        # a hill), then any vertex outside a band round every corridor tried so far
        for pool, rings in ((np.flatnonzero(lo & ok), 0),
                            (np.flatnonzero(ok & ~lo), self.via_rings)):
            pool = pool[np.argsort(total[pool])]
            band = covered.copy()
            for route in tried:
                self._cover(band, route.channel, rings)
            n_via = 0
            for u in pool.tolist():
                if n_via >= self.max_via:
                    break
                if band[u]:
                    continue
                n_via += 1
                nodes = self._tree_nodes(pred, qa, u) + self._tree_nodes(pred, qb, u)[::-1][1:]
                count = len(tried)
                self._try_seed(nodes, fa, fb, a, b, tried, covered)
                band[covered] = True
                if len(tried) > count:
                    self._cover(band, tried[-1].channel, rings)
        return self._improve(tried, a, b)

    def _scratch(self) -> NDArray[np.int64]:
        mark = getattr(self._local, "mark", None)
        if mark is None:
            mark = np.full(max(len(self.topology.faces), 1), -1, dtype=np.int64)
            self._local.mark = mark
        return mark

    def _cover(self, band: NDArray[np.bool_], channel: NDArray[np.int64], rings: int) -> None:
        """Mark the vertices of ``channel`` and ``rings`` rings of faces round them."""
        t = self.topology
        verts = np.unique(t.faces[channel])
        for _ in range(rings):
            ptr = t.vertex_faces_ptr
            counts = ptr[verts + 1] - ptr[verts]
            idx = np.repeat(ptr[verts] - np.cumsum(counts) + counts, counts) + \
                np.arange(int(counts.sum()))
            verts = np.unique(t.faces[t.vertex_faces[idx]])
        band[verts] = True

    def _try_seed(self, nodes: list[int], fa: int, fb: int, a: NDArray[np.float64],
                  b: NDArray[np.float64], tried: list[_Route],
                  covered: NDArray[np.bool_]) -> None:
        """Refine the channel of one seed path and remember it."""
        t = self.topology
        channel = channel_from_nodes(t, t.vertices.shape[0], self.steiner_points, nodes, fa, fb,
                                     self._scratch())
        if channel is None:
            return
        final, length = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                               t.corner_angles, t.vertex_angle, channel, a, b, self._scratch())
        covered[t.faces[final].reshape(-1)] = True
        covered[t.faces[channel].reshape(-1)] = True
        tried.append(_Route(float(length), final))

    def _improve(self, tried: list[_Route], a: NDArray[np.float64],
                 b: NDArray[np.float64]) -> _Route | None:
        """Side flips on the best few distinct refined channels; the shortest wins."""
        t = self.topology
        tried.sort(key=lambda r: r.length)
        best: _Route | None = None
        seen: list[NDArray[np.int64]] = []
        for route in tried:
            if len(seen) >= self.n_improve:
                break
            if any(len(c) == len(route.channel) and np.array_equal(c, route.channel)
                   for c in seen):
                continue
            seen.append(route.channel)
            final, length = improve_sides(t.vertices, t.faces, t.face_edges, t.edge_faces,
                                          t.edges, t.corner_angles, t.vertex_angle,
                                          t.rim_vertex, route.channel, a, b, self._scratch(),
                                          max_tries=self.max_flips)
            if best is None or length < best.length:
                best = _Route(float(length), final)
        return best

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
