"""Seeded surface paths: Steiner-graph seeds, unfolded, funnelled and corrected at bends.

What ``effort="fast"`` matrices answer, and the fallback of an exact search past its
window cap (bounded memory on huge maps): a true surface path, never shorter than the
geodesic and usually equal to it.  A :class:`SeededRefiner` keeps the Steiner graph
(built on first use: most of the memory per vertex) and per-thread scratch.

Method: seeds from a Dijkstra over the Steiner graph (:mod:`planner.geodesic.steiner`),
their channels (:mod:`planner.geodesic.channel`) refined by the funnel and the bend rule
(:mod:`planner.geodesic.refine`); via-vertex alternatives like the via-node routes of
road routers; side flips at saddles.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.refine import improve_sides, refine
from planner.geodesic.steiner import SearchGraph, steiner_graph
from planner.terrain import MeshTopology

__all__ = ["Route", "SeededRefiner"]


@dataclass(frozen=True)
class Route:
    """A refined channel and its length."""

    length: float
    channel: NDArray[np.int64]



class SeededRefiner:
    """Seeded, refined surface paths on one mesh.

    Parameters
    ----------
    topology : MeshTopology
        Of the passable faces.
    steiner_points, max_via, via_slack, via_rings, n_improve, max_flips
        As :class:`planner.geodesic.SurfaceSolver` documents them.
    """

    def __init__(self, topology: MeshTopology, *, steiner_points: int, max_via: int,
                 via_slack: float, via_rings: int, n_improve: int, max_flips: int) -> None:
        self.topology = topology
        self.steiner_points = steiner_points
        self.max_via = max_via
        self.via_slack = via_slack
        self.via_rings = via_rings
        self.n_improve = n_improve
        self.max_flips = max_flips
        self.built: SearchGraph | None = None
        self._lock = threading.Lock()
        self._local = threading.local()

    @property
    def graph(self) -> SearchGraph:
        """The Steiner graph, built on first use (thread-safe)."""
        graph = self.built
        if graph is None:
            with self._lock:
                if self.built is None:
                    self.built = steiner_graph(self.topology, self.steiner_points)
                graph = self.built
        return graph

    def scratch(self) -> NDArray[np.int64]:
        """This thread's face-mark array for the channel kernels."""
        mark = getattr(self._local, "mark", None)
        if mark is None:
            mark = np.full(max(len(self.topology.faces), 1), -1, dtype=np.int64)
            self._local.mark = mark
        return mark

    def pair(self, fa: int, a: NDArray[np.float64], fb: int, b: NDArray[np.float64]
             ) -> tuple[float, NDArray[np.int64] | None]:
        """Length and channel from the Steiner seeds (bounded memory, usually exact)."""
        faces, xyz = np.array([fa, fb]), np.stack([a, b])
        dist, pred = self.graph.search(faces, xyz)
        assert pred is not None
        route = self.refine_pair(dist, pred, faces, xyz, 0, 1)
        return (np.inf, None) if route is None else (route.length, route.channel)

    def _tree_nodes(self, pred: NDArray[np.int32], row: int, node: int) -> list[int]:
        """Graph nodes from the query of ``row`` to ``node`` (query excluded)."""
        graph_n = self.graph.n_nodes
        out: list[int] = []
        cur = int(node)
        while cur >= 0 and cur < graph_n:
            out.append(cur)
            cur = int(pred[row, cur])
        out.reverse()
        return out

    def refine_pair(self, dist: NDArray[np.float64], pred: NDArray[np.int32],
                    faces: NDArray[np.int64], xyz: NDArray[np.float64], qa: int, qb: int,
                    full: bool = True) -> Route | None:
        """Refined route from query ``qa`` to query ``qb``.

        ``dist``, ``pred``: the graph's search from every query point (rows), whose
        faces and points are ``faces`` and ``xyz``.  ``full``: also via seeds and side
        flips (else the better of the two seeds, refined).
        """
        fa, fb = int(faces[qa]), int(faces[qb])
        a, b = xyz[qa], xyz[qb]
        rows = np.array([qa, qb])
        d, via = self.graph.gather(dist[rows], faces[[qb, qa]], xyz[[qb, qa]])
        if not np.isfinite(d[0, 0]) and not np.isfinite(d[1, 1]):
            return None
        if fa == fb:
            return Route(float(np.linalg.norm(b - a)), np.array([fa], dtype=np.int64))
        n = self.topology.vertices.shape[0]
        seeds: list[list[int]] = []
        if np.isfinite(d[0, 0]):
            seeds.append(self._tree_nodes(pred, qa, int(via[0, 0])))
        if np.isfinite(d[1, 1]):
            seeds.append(self._tree_nodes(pred, qb, int(via[1, 1]))[::-1])
        tried: list[Route] = []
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
                  b: NDArray[np.float64], tried: list[Route],
                  covered: NDArray[np.bool_]) -> None:
        """Refine the channel of one seed path and remember it."""
        t = self.topology
        channel = channel_from_nodes(t, t.vertices.shape[0], self.steiner_points, nodes, fa, fb,
                                     self.scratch())
        if channel is None:
            return
        final, length = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                               t.corner_angles, t.vertex_angle, channel, a, b, self.scratch())
        covered[t.faces[final].reshape(-1)] = True
        covered[t.faces[channel].reshape(-1)] = True
        tried.append(Route(float(length), final))

    def _improve(self, tried: list[Route], a: NDArray[np.float64],
                 b: NDArray[np.float64]) -> Route | None:
        """Side flips on the best few distinct refined channels; the shortest wins."""
        t = self.topology
        tried.sort(key=lambda r: r.length)
        best: Route | None = None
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
                                          t.rim_vertex, route.channel, a, b, self.scratch(),
                                          max_tries=self.max_flips)
            if best is None or length < best.length:
                best = Route(float(length), final)
        return best

