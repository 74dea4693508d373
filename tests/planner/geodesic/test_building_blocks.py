"""The public building blocks of planner.geodesic, called directly: ``unfold``, ``funnel``,
``route_length``, ``refine``, ``improve_sides``, ``channel_from_nodes``, ``steiner_graph``
and ``edge_graph``.

Each is checked against a closed form (planes, a roof, a wall's corners, a peak in a
plane), an independent computation (networkx over the mesh edges, random polylines
through the same portals) or the exact MMP geodesic of pygeodesic.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import networkx as nx
import numpy as np
import pytest
from numpy.testing import assert_allclose
from numpy.typing import NDArray

from planner.geodesic import (
    SearchGraph,
    channel_from_nodes,
    edge_graph,
    funnel,
    improve_sides,
    refine,
    route_length,
    steiner_graph,
    unfold,
)
from planner.terrain import MeshTopology, TerrainMesh, build_topology, terrain_from_heightmap

try:
    from pygeodesic import geodesic as exact_geodesic
except ImportError:  # a declared test dependency: its absence fails the run
    exact_geodesic = None

RTOL = 1e-9

# The first test of this module (whichever of them a worker runs first) compiles the
# kernels it calls with the argument types used here: the session's warm-up
# (planner.warmup) compiles only the calls the solver's queries make, not e.g.
# ``improve_sides`` without ``max_tries``. That takes minutes on two busy cores, more
# than the default per-test limit; a hang still fails, later.
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def oracle() -> object:
    if exact_geodesic is None:
        pytest.fail("pygeodesic (the exact oracle) is missing: pip install -e '.[test]'")
    return exact_geodesic


# ------------------------------------------------------------------- helpers


@dataclass(frozen=True)
class Surface:
    """The passable part of a terrain as the kernels see it."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    topo: MeshTopology

    @classmethod
    def of(cls, terrain: TerrainMesh) -> Surface:
        faces = np.ascontiguousarray(terrain.faces[terrain.passable])
        return cls(terrain.vertices, faces, build_topology(terrain.vertices, faces))

    def scratch(self) -> NDArray[np.int64]:
        return np.full(len(self.faces), -1, dtype=np.int64)

    def point(self, x: float, y: float) -> tuple[int, NDArray[np.float64]]:
        """The face strictly holding ``(x, y)`` and the surface point above it."""
        p = self.vertices[self.faces]  # (M, 3, 3)
        e1, e2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
        d = np.array([x, y]) - p[:, 0, :2]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        u = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
        v = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
        inside = np.flatnonzero((u > 1e-9) & (v > 1e-9) & (u + v < 1 - 1e-9))
        assert len(inside) == 1, f"({x}, {y}) is not strictly inside one face"
        f = int(inside[0])
        z = p[f, 0, 2] + u[f] * (p[f, 1, 2] - p[f, 0, 2]) + v[f] * (p[f, 2, 2] - p[f, 0, 2])
        return f, np.array([x, y, z])

    def walk(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.int64]:
        """The faces the xy segment ``a -> b`` crosses, in order (it must miss vertices)."""
        fa, _ = self.point(*a[:2])
        fb, _ = self.point(*b[:2])
        channel, came = [fa], -1
        while channel[-1] != fb:
            f = channel[-1]
            for k in range(3):
                e = int(self.topo.face_edges[f, k])
                p, q = self.vertices[self.topo.edges[e], :2]
                if e != came and segments_cross(a[:2], b[:2], p, q):
                    break
            else:
                raise AssertionError("the segment leaves the surface")
            nxt = [int(g) for g in self.topo.edge_faces[e] if g != f]
            assert nxt and nxt[0] >= 0, "the segment leaves the surface"
            channel.append(nxt[0])
            came = e
        return np.array(channel, dtype=np.int64)

    def lengths(self, channel: NDArray[np.int64], a: NDArray[np.float64],
                b: NDArray[np.float64]) -> tuple[float, float, float]:
        """route_length, refine and improve_sides of one channel."""
        t = self.topo
        plain = route_length(self.vertices, self.faces, channel, a, b)[0]
        refined = refine(self.vertices, self.faces, t.face_edges, t.edge_faces, t.edges,
                         t.corner_angles, t.vertex_angle, channel, a, b, self.scratch())[1]
        sides = improve_sides(self.vertices, self.faces, t.face_edges, t.edge_faces, t.edges,
                              t.corner_angles, t.vertex_angle, t.rim_vertex, channel, a, b,
                              self.scratch())[1]
        return float(plain), float(refined), float(sides)


def segments_cross(a: NDArray[np.float64], b: NDArray[np.float64], p: NDArray[np.float64],
                   q: NDArray[np.float64]) -> bool:
    def side(o: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]) -> float:
        return float((u[0] - o[0]) * (w[1] - o[1]) - (u[1] - o[1]) * (w[0] - o[0]))

    return side(a, b, p) * side(a, b, q) < 0 and side(p, q, a) * side(p, q, b) < 0


def graph_path(graph: SearchGraph, fa: int, a: NDArray[np.float64], fb: int,
               b: NDArray[np.float64]) -> tuple[list[int], float]:
    """The graph nodes of the shortest graph path from ``a`` (in face ``fa``) to ``b``."""
    dist, pred = graph.search(np.array([fa]), a[None])
    assert pred is not None
    d, via = graph.gather(dist, np.array([fb]), b[None])
    nodes, cur = [], int(via[0, 0])
    while 0 <= cur < graph.n_nodes:
        nodes.append(cur)
        cur = int(pred[0, cur])
    return nodes[::-1], float(d[0, 0])


def assert_channel(surface: Surface, channel: NDArray[np.int64], first: int, last: int) -> None:
    """Consecutive faces share an edge, no face twice, from ``first`` to ``last``."""
    assert channel[0] == first and channel[-1] == last, channel
    assert len(set(channel.tolist())) == len(channel), channel
    fe = surface.topo.face_edges
    for f, g in itertools.pairwise(channel.tolist()):
        assert set(fe[f].tolist()) & set(fe[g].tolist()), f"faces {f} and {g} share no edge"


def polyline(points: NDArray[np.float64]) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def on_segment_points(left: NDArray[np.float64], right: NDArray[np.float64],
                      lam: NDArray[np.float64]) -> NDArray[np.float64]:
    """The route's crossing of every portal (rows 0 and m are the end points)."""
    t = np.nan_to_num(lam, nan=0.0)[:, None]
    return left + t * (right - left)


def flat(size: int, spacing: float = 1.0, **kw: object) -> TerrainMesh:
    return terrain_from_heightmap(np.zeros((size, size)), spacing, **kw)  # type: ignore[arg-type]


# ------------------------------------------------------------------- funnel


def test_funnel_of_a_straight_corridor_does_not_bend() -> None:
    m = 4
    x = np.arange(m + 1, dtype=float)
    left = np.column_stack([x, np.where((x > 0) & (x < m), 1.0, 0.0)])
    right = np.column_stack([x, np.where((x > 0) & (x < m), -1.0, 0.0)])
    bends, sides, lam = funnel(left, right)
    assert bends.tolist() == [0, m] and sides.tolist() == [0, 0]
    assert np.isnan(lam[0]) and np.isnan(lam[m])
    assert_allclose(lam[1:m], 0.5)


@pytest.mark.parametrize("mirror", [1.0, -1.0])
def test_funnel_bends_at_the_portal_end_that_blocks_the_line(mirror: float) -> None:
    """Start (0, 0), end (3, 4); the portal at x = 1 spans y in [-1, 1], so the line
    (y = 4/3 there) is blocked and the route bends at (1, 1): length sqrt 2 + sqrt 13."""
    left = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 3.0], [3.0, 4.0]])
    right = np.array([[0.0, 0.0], [1.0, -1.0], [2.0, 1.0], [3.0, 4.0]])
    if mirror < 0:  # the mirror image: left and right swap
        left, right = right * [1, -1], left * [1, -1]
    bends, sides, lam = funnel(left, right)
    assert bends.tolist() == [0, 1, 3]
    assert sides.tolist() == ([0, 0, 0] if mirror > 0 else [0, 1, 0])
    assert lam[1] == (0.0 if mirror > 0 else 1.0)
    # from (1, 1) to (3, 4) the route crosses x = 2 at y = 2.5: a quarter from y = 3
    assert_allclose(lam[2], 0.25 if mirror > 0 else 0.75, rtol=RTOL)
    route = on_segment_points(left, right, lam)
    assert_allclose(polyline(route), np.sqrt(2) + np.sqrt(13), rtol=RTOL)


def test_unfolded_funnel_is_no_longer_than_any_polyline_through_the_portals(
        rough_grid: TerrainMesh) -> None:
    """On unfolded channels of a rough terrain, the funnel's route crosses every portal
    inside it and no polyline through the same portals (2000 random ones) is shorter."""
    s = Surface.of(rough_grid)
    rng = np.random.default_rng(5)
    graph = edge_graph(s.topo)
    checked = 0
    for xa, ya, xb, yb in rng.uniform(0.3, 7.7, (40, 4)):
        try:
            (fa, a), (fb, b) = s.point(xa, ya), s.point(xb, yb)
        except AssertionError:
            continue  # on an edge or in the obstacle
        nodes, _ = graph_path(graph, fa, a, fb, b)
        channel = channel_from_nodes(s.topo, len(s.vertices), 1, nodes, fa, fb, s.scratch())
        if channel is None or len(channel) < 3:
            continue
        left, right, _, _ = unfold(s.vertices, s.faces, channel, a, b)
        bends, _, lam = funnel(left, right)
        inner = lam[1:-1]
        assert ((inner >= 0) & (inner <= 1)).all()
        best = polyline(on_segment_points(left, right, lam))
        tries = rng.uniform(0, 1, (2000, len(lam)))
        crossings = left[None] + tries[..., None] * (right - left)[None]
        others = np.linalg.norm(np.diff(crossings, axis=1), axis=2).sum(axis=1)
        assert others.min() >= best * (1 - RTOL)
        assert bends[0] == 0 and bends[-1] == len(channel)
        checked += 1
    assert checked >= 15


# ------------------------------------------------------------------- unfold


def test_unfold_keeps_every_length_of_every_face(rough_grid: TerrainMesh) -> None:
    """Each face of a channel, unfolded, is congruent to the face in space; the start
    and end keep their distances to the corners of their faces; the portal ids are the
    edges the consecutive faces share."""
    s = Surface.of(rough_grid)
    a, b = np.array([0.4, 0.7]), np.array([7.3, 7.6])
    fa, pa = s.point(*a)
    fb, pb = s.point(*b)
    nodes, _ = graph_path(edge_graph(s.topo), fa, pa, fb, pb)
    channel = channel_from_nodes(s.topo, len(s.vertices), 1, nodes, fa, fb, s.scratch())
    assert channel is not None and len(channel) > 20
    left, right, left_id, right_id = unfold(s.vertices, s.faces, channel, pa, pb)
    m = len(channel)
    assert left_id[0] == right_id[0] == left_id[m] == right_id[m] == -1
    assert_allclose(left[0], right[0])
    assert_allclose(left[m], right[m])
    for i in range(1, m):
        shared = set(s.faces[channel[i - 1]].tolist()) & set(s.faces[channel[i]].tolist())
        assert {int(left_id[i]), int(right_id[i])} == shared
    # every face's corners: 3-D distances kept in the plane
    for i in range(1, m - 1):  # face channel[i] has portals i and i + 1
        pts = {int(left_id[i]): left[i], int(right_id[i]): right[i],
               int(left_id[i + 1]): left[i + 1], int(right_id[i + 1]): right[i + 1]}
        assert set(pts) == set(s.faces[channel[i]].tolist())
        for u, w in itertools.combinations(pts, 2):
            assert_allclose(np.linalg.norm(pts[u] - pts[w]),
                            np.linalg.norm(s.vertices[u] - s.vertices[w]), rtol=RTOL)
    for row, point, face_portal in ((0, pa, 1), (m, pb, m - 1)):
        for vid, pos in ((int(left_id[face_portal]), left[face_portal]),
                         (int(right_id[face_portal]), right[face_portal])):
            assert_allclose(np.linalg.norm(left[row] - pos),
                            np.linalg.norm(point - s.vertices[vid]), rtol=RTOL, atol=1e-12)


def test_unfold_of_a_tilted_plane_is_a_rigid_motion() -> None:
    """On a plane the whole unfolded channel is congruent to the channel in space."""
    x = np.arange(9.0)
    terrain = terrain_from_heightmap(0.3 * x[None, :] - 0.2 * x[:, None] + 1.0, 1.0)
    s = Surface.of(terrain)
    fa, a = s.point(0.3, 0.6)
    fb, b = s.point(7.6, 5.2)
    channel = s.walk(a, b)
    left, right, left_id, right_id = unfold(s.vertices, s.faces, channel, a, b)
    ids = np.concatenate([left_id[1:-1], right_id[1:-1]])
    flat2 = np.concatenate([left[1:-1], right[1:-1], left[:1], left[-1:]])
    space = np.concatenate([s.vertices[ids], a[None], b[None]])
    d2 = np.linalg.norm(flat2[:, None] - flat2[None], axis=2)
    d3 = np.linalg.norm(space[:, None] - space[None], axis=2)
    assert_allclose(d2, d3, rtol=1e-9, atol=1e-9)
    assert channel[0] == fa and channel[-1] == fb


# ------------------------------------------------------------------- route_length


def roof(slope: float) -> TerrainMesh:
    """Two planes z = slope * (4 - |x - 4|) meeting at the ridge x = 4 (grid 9 x 7)."""
    x = np.arange(9.0)
    z = np.repeat((slope * (4 - np.abs(x - 4)))[None, :], 7, axis=0)
    return terrain_from_heightmap(z, 1.0)


@pytest.mark.parametrize("slope", [0.0, 0.5, 2.0])
def test_route_length_across_a_roof_is_the_unrolled_line(slope: float) -> None:
    """Both sides stretch x by sqrt(1 + slope^2): the unrolled roof is a rectangle and
    the route between (x1, y1) and (x2, y2) is sqrt((dx * sqrt(1 + slope^2))^2 + dy^2);
    it crosses the faces under the straight xy segment."""
    s = Surface.of(roof(slope))
    for (x1, y1), (x2, y2) in [((0.7, 0.4), (7.2, 5.3)), ((1.3, 5.6), (6.6, 0.9)),
                               ((3.2, 2.3), (4.9, 3.4))]:
        _, a = s.point(x1, y1)
        _, b = s.point(x2, y2)
        channel = s.walk(a, b)
        length, pts, bend_vertex, bend_portal, left_id, right_id, lam = route_length(
            s.vertices, s.faces, channel, a, b)
        want = np.hypot((x2 - x1) * np.sqrt(1 + slope ** 2), y2 - y1)
        assert_allclose(length, want, rtol=RTOL)
        assert len(bend_vertex) == 0 and len(bend_portal) == 0  # straight once unrolled
        assert_allclose(pts[0], a)
        assert_allclose(pts[-1], b)
        assert_allclose(polyline(pts), length, rtol=RTOL)
        assert len(left_id) == len(right_id) == len(lam) == len(channel) + 1
        # the route is straight in xy too (the stretch is the same on both sides)
        t = (pts[:, 0] - x1) / (x2 - x1)
        assert_allclose(pts[:, 1], y1 + t * (y2 - y1), rtol=1e-9, atol=1e-9)


def test_route_length_in_one_face_is_the_straight_segment() -> None:
    s = Surface.of(roof(1.0))
    f, a = s.point(2.7, 1.2)
    g, b = s.point(2.9, 1.6)
    assert f == g
    length, pts, *_ = route_length(s.vertices, s.faces, np.array([f]), a, b)
    assert_allclose(length, np.linalg.norm(b - a), rtol=RTOL)
    assert_allclose(pts, np.stack([a, b]))


WALL = [[1.5, 1.0], [2.5, 1.0], [2.5, 4.5], [1.5, 4.5]]  # from y = 1 past the map's top


def test_route_length_and_refine_bend_at_the_corners_of_a_wall() -> None:
    """A wall across the top of a flat 4 x 4 map: the route from (0.6, 3.2) to
    (3.4, 2.7) goes round the wall's two lower corners, |a c1| + 1 + |c2 b|."""
    s = Surface.of(flat(9, 0.5, obstacles=[WALL]))
    fa, a = s.point(0.6, 3.2)
    fb, b = s.point(3.4, 2.7)
    want = np.hypot(0.9, 2.2) + 1.0 + np.hypot(0.9, 1.7)
    corners = {int(np.flatnonzero((np.abs(s.vertices[:, :2] - c) < 1e-12).all(1))[0])
               for c in ([1.5, 1.0], [2.5, 1.0])}
    for graph, k in ((edge_graph(s.topo), 1), (steiner_graph(s.topo, 1), 1),
                     (steiner_graph(s.topo, 3), 3)):
        nodes, seeded = graph_path(graph, fa, a, fb, b)
        channel = channel_from_nodes(s.topo, len(s.vertices), k, nodes, fa, fb, s.scratch())
        assert channel is not None
        assert_channel(s, channel, fa, fb)
        plain, refined, sides = s.lengths(channel, a, b)
        assert seeded >= plain * (1 - RTOL)  # the funnel never lengthens the seed
        assert plain >= want * (1 - RTOL)
        assert_allclose([refined, sides], want, rtol=RTOL)
        t = s.topo
        final, length = refine(s.vertices, s.faces, t.face_edges, t.edge_faces, t.edges,
                               t.corner_angles, t.vertex_angle, channel, a, b, s.scratch())
        out = route_length(s.vertices, s.faces, final, a, b)
        assert_allclose(out[0], length, rtol=RTOL)
        # it bends at the two corners and nowhere else but along the wall between them
        assert {out[2][0], out[2][-1]} == corners
        assert_allclose(s.vertices[out[2], 1], 1.0)


# ------------------------------------------------------------------- refine, improve_sides


def detour_channel(s: Surface, fa: int, a: NDArray[np.float64], fb: int,
                   b: NDArray[np.float64], via: tuple[float, float]) -> NDArray[np.int64]:
    """The channel of the edge-graph path a -> via -> b (a seed on a chosen side)."""
    graph = edge_graph(s.topo)
    fv, v = s.point(*via)
    first, _ = graph_path(graph, fa, a, fv, v)
    second, _ = graph_path(graph, fv, v, fb, b)
    nodes = first + [n for n in second if n != first[-1]]
    channel = channel_from_nodes(s.topo, len(s.vertices), 1, nodes, fa, fb, s.scratch())
    assert channel is not None
    return channel


def test_refine_straightens_a_detour_on_a_plane() -> None:
    """On a plane every vertex has the angle 2 pi: any bend can go, the route is the
    straight segment, whatever side the seed went."""
    s = Surface.of(flat(9))
    fa, a = s.point(0.3, 4.6)
    fb, b = s.point(7.7, 3.3)
    for via in [(4.3, 7.4), (3.6, 0.8), (6.2, 6.9)]:
        channel = detour_channel(s, fa, a, fb, b, via)
        mark = s.scratch()
        t = s.topo
        final, length = refine(s.vertices, s.faces, t.face_edges, t.edge_faces, t.edges,
                               t.corner_angles, t.vertex_angle, channel, a, b, mark)
        assert (mark == -1).all()  # the scratch is left as found
        assert route_length(s.vertices, s.faces, channel, a, b)[0] > np.linalg.norm(b - a)
        assert_allclose(length, np.linalg.norm(b - a), rtol=RTOL)
        assert_channel(s, final, fa, fb)
        assert_allclose(route_length(s.vertices, s.faces, final, a, b)[0], length, rtol=RTOL)


def test_improve_sides_takes_the_other_side_of_a_peak(oracle: object) -> None:
    """A flat 8 x 8 plane with one vertex, (4, 4), raised by 1: the peak's angle is
    4/3 pi and its four grid neighbours become saddles (13/6 pi).  From (3, 0) to
    (4, 8) the shortest route passes west of the peak through the saddle (3, 4):
    4 + sqrt 17 (the exact oracle agrees).  A seed east of the peak refines to a longer
    route held on that side (refine only drops bends); improve_sides flips it west."""
    n = 9
    z = np.zeros((n, n))
    z[4, 4] = 1.0
    terrain = terrain_from_heightmap(z, 1.0)
    s = Surface.of(terrain)
    assert_allclose(s.topo.vertex_angle[[4 * n + 4, 4 * n + 3]], [4 / 3 * np.pi, 13 / 6 * np.pi])
    i, j = 0 * n + 3, 8 * n + 4  # vertices (x 3, y 0) and (x 4, y 8)
    a, b = s.vertices[i], s.vertices[j]
    want = 4 + np.sqrt(17)
    exact = oracle.PyGeodesicAlgorithmExact(s.vertices, s.faces)  # type: ignore[attr-defined]
    assert_allclose(exact.geodesicDistance(i, j)[0], want, rtol=1e-9)
    graph = edge_graph(s.topo)
    for via in [(5.3, 4.6), (6.4, 4.2), (5.2, 3.7)]:
        fv, v = s.point(*via)
        east = graph_path(graph, face_at(s, i, toward=v), a, fv, v)[0]
        back = graph_path(graph, fv, v, face_at(s, j, toward=v), b)[0]
        nodes = [k for k in east + back if k not in (i, j)]
        nodes = [k for q, k in enumerate(nodes) if q == 0 or nodes[q - 1] != k]
        fa = next(f for f in faces_round(s, i) if nodes[0] in s.faces[f])
        fb = next(f for f in faces_round(s, j) if nodes[-1] in s.faces[f])
        channel = channel_from_nodes(s.topo, len(s.vertices), 1, nodes, fa, fb, s.scratch())
        assert channel is not None
        _, refined, sides = s.lengths(channel, a, b)
        assert refined > want * (1 + 1e-6), "the seed should be held east of the peak"
        assert_allclose(sides, want, rtol=RTOL)


def faces_round(s: Surface, vertex: int) -> list[int]:
    return np.flatnonzero((s.faces == vertex).any(axis=1)).tolist()


def face_at(s: Surface, vertex: int, toward: NDArray[np.float64]) -> int:
    """The face round ``vertex`` whose centroid is nearest ``toward``."""
    around = faces_round(s, vertex)
    centroids = s.vertices[s.faces[around]].mean(axis=1)
    return around[int(np.argmin(np.linalg.norm(centroids - toward, axis=1)))]


def test_seeded_refinement_against_the_exact_oracle(rough_grid: TerrainMesh,
                                                    oracle: object) -> None:
    """Steiner seeds between 40 vertex pairs of the rough terrain: the channel is a
    valid chain of faces, every stage is a path on the surface (never shorter than the
    exact geodesic), each stage is no longer than the one before, and after the side
    flips the answer is the exact one."""
    s = Surface.of(rough_grid)
    used = np.unique(s.faces)
    index = np.full(len(s.vertices), -1)
    index[used] = np.arange(len(used))
    exact = oracle.PyGeodesicAlgorithmExact(  # type: ignore[attr-defined]
        s.vertices[used], index[s.faces])
    graph = steiner_graph(s.topo, 2)
    rng = np.random.default_rng(40)
    rows = []
    for i, j in (rng.choice(used, 2, replace=False) for _ in range(40)):
        a, b = s.vertices[i], s.vertices[j]
        fa, fb = faces_round(s, int(i))[0], faces_round(s, int(j))[0]
        nodes, seeded = graph_path(graph, fa, a, fb, b)
        nodes = [k for k in nodes if k not in (i, j)]
        fa = next((f for f in faces_round(s, int(i)) if holds(s, f, nodes[0], 2)), fa)
        fb = next((f for f in faces_round(s, int(j)) if holds(s, f, nodes[-1], 2)), fb)
        channel = channel_from_nodes(s.topo, len(s.vertices), 2, nodes, fa, fb, s.scratch())
        assert channel is not None
        assert_channel(s, channel, fa, fb)
        plain, refined, sides = s.lengths(channel, a, b)
        truth = exact.geodesicDistance(int(index[i]), int(index[j]))[0]
        rows.append((truth, seeded, plain, refined, sides))
    truth, seeded, plain, refined, sides = np.array(rows).T
    floor = truth * (1 - 1e-9)
    assert (seeded >= floor).all() and (plain >= floor).all() and (sides >= floor).all()
    assert (plain <= seeded * (1 + RTOL)).all()
    assert (refined <= plain * (1 + RTOL)).all()
    assert (sides <= refined * (1 + RTOL)).all()
    share = float(np.mean(sides <= truth * (1 + 1e-9)))
    print(f"\nseeded refinement exact on {share:.0%} of 40 pairs; "
          f"seed excess median {np.median(seeded / truth - 1):.2%}")
    assert share >= 0.95


def holds(s: Surface, face: int, node: int, k: int) -> bool:
    """Whether Steiner node ``node`` (``k`` points per edge) lies on ``face``."""
    n = len(s.vertices)
    if node < n:
        return node in s.faces[face]
    return (node - n) // k in s.topo.face_edges[face]


# ------------------------------------------------------------------- channel_from_nodes


def test_channel_from_nodes_fills_the_fan_round_a_vertex() -> None:
    """A path through one vertex joins two faces that share only that vertex: the
    channel gets the faces between them on the narrower side."""
    s = Surface.of(flat(5))
    centre = 2 * 5 + 2  # vertex (2, 2), six faces round it
    around = faces_round(s, centre)
    assert len(around) == 6
    fa, a = s.point(1.3, 1.8)  # west of the centre
    fb, b = s.point(2.8, 2.2)  # east of it
    mark = s.scratch()
    channel = channel_from_nodes(s.topo, len(s.vertices), 1, [centre], fa, fb, mark)
    assert channel is not None and (mark == -1).all()
    assert_channel(s, channel, fa, fb)
    assert set(channel.tolist()) <= set(around)
    assert len(channel) <= 4  # the narrower side of the six
    assert_allclose(s.lengths(channel, a, b)[1], np.linalg.norm(b - a), rtol=RTOL)


def test_channel_from_nodes_gives_none_through_a_pinch() -> None:
    """Two triangles meeting at one vertex: no chain of faces joined by edges."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0], [2, 2, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [2, 3, 4]], dtype=np.int64)
    topo = build_topology(verts, faces)
    mark = np.full(2, -1, dtype=np.int64)
    assert channel_from_nodes(topo, 5, 1, [2], 0, 1, mark) is None
    assert (mark == -1).all()


# ------------------------------------------------------------------- the graphs


def test_edge_graph_equals_networkx_over_the_mesh_edges(rough_grid: TerrainMesh) -> None:
    s = Surface.of(rough_grid)
    graph = edge_graph(s.topo)
    assert graph.n_nodes == len(s.vertices)
    assert_allclose(graph.positions, s.vertices)
    assert (graph.face_nodes == s.faces).all()
    reference = nx.Graph()
    for f in s.faces.tolist():
        for u, w in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            reference.add_edge(u, w, weight=float(np.linalg.norm(s.vertices[u] - s.vertices[w])))
    used = np.unique(s.faces)
    rng = np.random.default_rng(7)
    for source in rng.choice(used, 5, replace=False).tolist():
        want = nx.single_source_dijkstra_path_length(reference, source)
        face = faces_round(s, source)[0]
        dist, _ = graph.search(np.array([face]), s.vertices[source][None], predecessors=False)
        got = dist[0, :graph.n_nodes]
        for v, d in want.items():
            assert_allclose(got[v], d, rtol=RTOL, atol=1e-12)
        unused = np.setdiff1d(np.arange(len(s.vertices)), list(want))
        assert np.isinf(got[unused]).all()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_steiner_graph_nodes_and_lengths(k: int) -> None:
    s = Surface.of(roof(0.7))
    graph = steiner_graph(s.topo, k)
    n, e = len(s.vertices), len(s.topo.edges)
    assert graph.n_nodes == n + e * k
    assert_allclose(graph.positions[:n], s.vertices)
    for j in range(k):  # point j of edge e at (j + 1) / (k + 1) from edges[e, 0]
        t = (j + 1) / (k + 1)
        want = (1 - t) * s.vertices[s.topo.edges[:, 0]] + t * s.vertices[s.topo.edges[:, 1]]
        assert_allclose(graph.positions[n + np.arange(e) * k + j], want, rtol=1e-12)
    rows = np.repeat(np.arange(graph.n_nodes), np.diff(graph.indptr))
    cols = graph.indices
    assert_allclose(graph.weights,
                    np.linalg.norm(graph.positions[rows] - graph.positions[cols], axis=1),
                    rtol=1e-12)
    pairs = set(zip(rows.tolist(), cols.tolist(), strict=True))
    assert all((c, r) in pairs for r, c in pairs)  # symmetric
    assert graph.face_nodes.shape == (len(s.faces), 3 + 3 * k)
    # every node of a face lies on that face's boundary (in its plane, inside it)
    corners = s.vertices[s.faces]
    for f in range(0, len(s.faces), 7):
        tri = corners[f]
        for node in graph.face_nodes[f]:
            p = graph.positions[node]
            area = sum(np.linalg.norm(np.cross(tri[q] - p, tri[(q + 1) % 3] - p))
                       for q in range(3))
            assert_allclose(area, np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0])),
                            rtol=1e-9)


def test_steiner_graph_closed_form_and_nesting(rough_grid: TerrainMesh, oracle: object) -> None:
    """On a flat grid the midpoint node of the edge x = 1 lies on the line from vertex
    (0, 0) to vertex (2, 1): with one point per edge the graph distance is sqrt 5, the
    edge graph's 1 + sqrt 2.  On the rough terrain the graphs with 3 and 7 points hold
    every node and edge of the ones with 1 and 3: no farther, and never shorter than
    the exact geodesic."""
    s = Surface.of(flat(4))
    origin = 0
    target = 1 * 4 + 2  # row 1, column 2: (2, 1)
    face = faces_round(s, origin)[0]
    for graph, want in ((edge_graph(s.topo), 1 + np.sqrt(2)),
                        (steiner_graph(s.topo, 1), np.sqrt(5))):
        dist, _ = graph.search(np.array([face]), s.vertices[origin][None], predecessors=False)
        assert_allclose(dist[0, target], want, rtol=RTOL)

    r = Surface.of(rough_grid)
    used = np.unique(r.faces)
    index = np.full(len(r.vertices), -1)
    index[used] = np.arange(len(used))
    exact = oracle.PyGeodesicAlgorithmExact(  # type: ignore[attr-defined]
        r.vertices[used], index[r.faces])
    graphs = [edge_graph(r.topo)] + [steiner_graph(r.topo, k) for k in (1, 3, 7)]
    rng = np.random.default_rng(11)
    sources = rng.choice(used, 4, replace=False)
    targets = rng.choice(used, 30, replace=False)
    for source in sources.tolist():
        face = faces_round(r, source)[0]
        rows = [g.search(np.array([face]), r.vertices[source][None],
                         predecessors=False)[0][0, targets] for g in graphs]
        truth = exact.geodesicDistances(np.array([index[source]]), index[targets])[0]
        for coarse, fine in itertools.pairwise(rows):
            assert (fine <= coarse * (1 + RTOL)).all()
        assert (rows[-1] >= truth * (1 - 1e-9)).all()
        near = truth > 0
        assert (rows[-1][near] / truth[near] - 1).max() < (rows[1][near] / truth[near] - 1).max()
