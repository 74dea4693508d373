"""Draped paths: certified upper bounds of surface distances, in microseconds a pair.

The draped path of two surface points follows the vertical plane through them: from the
first point's face it crosses, face by face, the edges that the straight xy segment
crosses, each piece a straight segment inside one face (between two points on that
face's boundary), until it reaches the second point's face.  Every piece lies on the
surface, so the path is a surface path and its length is never below the geodesic.  It
costs one step a face crossed (a 1 km pair on a 0.5 m grid: about 6,000 steps), where
the traditional Dijkstra's upper bound costs a search over a disc of the map.

Where the segment passes through a vertex (within a rounding tolerance: integer
coordinates on a grid do), the path goes through the vertex itself and on into the face
round it that holds the segment's direction, or along an edge to the next vertex.  The
walk gives up (no bound, ``np.inf``) where it leaves the passable surface (the rim, an
obstacle, closed ground) or takes more steps than allowed.  A caller then falls back
to other bounds.  Lengths are rounded up by a relative 1e-12, so a bound stays above
the exact distance where the draped path is the geodesic itself (a plane).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planner.terrain import MeshTopology

__all__ = ["ROUND_UP", "drape_length", "draped_bounds"]

ROUND_UP = 1.0 + 1e-12  # relative margin over the summed pieces (their rounding)
_VERTEX_TOL = 1e-9  # of an edge: a crossing this near a corner goes through the corner
_WEDGE_TOL = 1e-12  # relative: a direction this near a face's side at a corner is inside


@njit(cache=True, nogil=True)
def _length(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float) -> float:
    return float(np.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2 + (z1 - z0) ** 2))


@njit(cache=True, nogil=True)
def _along(verts: NDArray[np.float64], p: NDArray[np.float64], dx: float, dy: float,
           a: int, b: int) -> tuple[float, float]:
    """Where the line ``p + t (dx, dy)`` crosses the line of edge ``a -> b`` in xy:
    ``(t, s)`` with ``s`` the fraction along the edge (nan when parallel)."""
    ex = verts[b, 0] - verts[a, 0]
    ey = verts[b, 1] - verts[a, 1]
    denom = dx * ey - dy * ex
    if denom == 0.0:
        return np.nan, np.nan
    rx = verts[a, 0] - p[0]
    ry = verts[a, 1] - p[1]
    return (rx * ey - ry * ex) / denom, (rx * dy - ry * dx) / denom


@njit(cache=True, nogil=True)
def _on_edge(verts: NDArray[np.float64], a: int, b: int,
             s: float) -> tuple[float, float, float]:
    """The point at fraction ``s`` of edge (a, b)."""
    return (verts[a, 0] + s * (verts[b, 0] - verts[a, 0]),
            verts[a, 1] + s * (verts[b, 1] - verts[a, 1]),
            verts[a, 2] + s * (verts[b, 2] - verts[a, 2]))


@njit(cache=True, nogil=True)
def drape_length(verts: NDArray[np.float64], faces: NDArray[np.int64],
                 face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                 vertex_faces_ptr: NDArray[np.int64], vertex_faces: NDArray[np.int64],
                 p: NDArray[np.float64], fp: int, q: NDArray[np.float64], fq: int,
                 max_steps: int) -> float:
    """Length of the draped path from ``p`` (in face ``fp``) to ``q`` (in ``fq``), or
    ``np.inf`` where the walk gives up (see the module's notes)."""
    dx = q[0] - p[0]
    dy = q[1] - p[1]
    dd = np.sqrt(dx * dx + dy * dy)
    cx, cy, cz = p[0], p[1], p[2]
    f = fp
    vtx = -1  # the vertex the walk stands on (it passed through a corner), or -1
    came = -1  # the edge the walk entered f through
    total = 0.0
    for _ in range(max_steps):
        if vtx >= 0:
            # on a vertex: done if it is a corner of the second point's face, else on
            # into the face round it whose corner holds the line's direction
            g = -1
            k = -1
            for m in range(vertex_faces_ptr[vtx], vertex_faces_ptr[vtx + 1]):
                h = vertex_faces[m]
                if h == fq:
                    total += _length(cx, cy, cz, q[0], q[1], q[2])
                    return total * ROUND_UP
                kk = 0 if faces[h, 0] == vtx else (1 if faces[h, 1] == vtx else 2)
                b, c = faces[h, (kk + 1) % 3], faces[h, (kk + 2) % 3]
                ubx, uby = verts[b, 0] - cx, verts[b, 1] - cy
                ucx, ucy = verts[c, 0] - cx, verts[c, 1] - cy
                turn = ubx * ucy - uby * ucx
                if turn == 0.0:
                    continue
                sign = 1.0 if turn > 0.0 else -1.0
                tol_b = -_WEDGE_TOL * np.sqrt(ubx * ubx + uby * uby) * dd
                tol_c = -_WEDGE_TOL * np.sqrt(ucx * ucx + ucy * ucy) * dd
                if sign * (ubx * dy - uby * dx) >= tol_b and \
                        sign * (dx * ucy - dy * ucx) >= tol_c:
                    g, k = h, kk
                    break
            if g < 0:
                return np.inf  # the passable surface ends at this vertex
            b, c = faces[g, (k + 1) % 3], faces[g, (k + 2) % 3]
            t, s = _along(verts, p, dx, dy, b, c)
            if np.isnan(t) or t > 1.0 + _VERTEX_TOL:
                return np.inf
            if s <= _VERTEX_TOL or s >= 1.0 - _VERTEX_TOL:  # along an edge to a corner
                w = b if s <= _VERTEX_TOL else c
                total += _length(cx, cy, cz, verts[w, 0], verts[w, 1], verts[w, 2])
                cx, cy, cz = verts[w, 0], verts[w, 1], verts[w, 2]
                vtx = w
                continue
            xx, xy, xz = _on_edge(verts, b, c, s)
            total += _length(cx, cy, cz, xx, xy, xz)
            cx, cy, cz = xx, xy, xz
            e = face_edges[g, (k + 1) % 3]  # joins corners k + 1 and k + 2
            f = edge_faces[e, 0] if edge_faces[e, 0] != g else edge_faces[e, 1]
            if f < 0:
                return np.inf
            came = e
            vtx = -1
            continue
        if f == fq:
            total += _length(cx, cy, cz, q[0], q[1], q[2])
            return total * ROUND_UP
        # the exit: the edge of f (not the entry) that the line crosses farthest along
        best_t = -np.inf
        best_k = -1
        best_s = 0.0
        for k in range(3):
            if face_edges[f, k] == came:
                continue
            t, s = _along(verts, p, dx, dy, faces[f, k], faces[f, (k + 1) % 3])
            if np.isnan(t) or s < -_VERTEX_TOL or s > 1.0 + _VERTEX_TOL:
                continue
            if t > best_t:
                best_t, best_k, best_s = t, k, s
        if best_k < 0 or best_t > 1.0 + _VERTEX_TOL:
            return np.inf  # no exit, or past the second point without meeting its face
        a = faces[f, best_k]
        b = faces[f, (best_k + 1) % 3]
        if best_s < _VERTEX_TOL or best_s > 1.0 - _VERTEX_TOL:  # through a corner of f
            w = a if best_s < _VERTEX_TOL else b
            total += _length(cx, cy, cz, verts[w, 0], verts[w, 1], verts[w, 2])
            cx, cy, cz = verts[w, 0], verts[w, 1], verts[w, 2]
            vtx = w
            continue
        xx, xy, xz = _on_edge(verts, a, b, best_s)
        total += _length(cx, cy, cz, xx, xy, xz)
        cx, cy, cz = xx, xy, xz
        e = face_edges[f, best_k]
        g = edge_faces[e, 0] if edge_faces[e, 0] != f else edge_faces[e, 1]
        if g < 0:
            return np.inf  # the passable surface ends here
        f = g
        came = e
    return np.inf


@njit(cache=True, nogil=True)
def _pairs(verts: NDArray[np.float64], faces: NDArray[np.int64],
           face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
           vertex_faces_ptr: NDArray[np.int64], vertex_faces: NDArray[np.int64],
           xyz: NDArray[np.float64], face: NDArray[np.int64], pairs: NDArray[np.int64],
           max_steps: int) -> NDArray[np.float64]:
    out = np.empty(pairs.shape[0])
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        out[k] = drape_length(verts, faces, face_edges, edge_faces, vertex_faces_ptr,
                              vertex_faces, xyz[i], face[i], xyz[j], face[j], max_steps)
    return out


def draped_bounds(topology: MeshTopology, xyz: NDArray[np.float64], face: NDArray[np.int64],
                  pairs: NDArray[np.int64]) -> NDArray[np.float64]:
    """Draped-path upper bounds of the surface distance of each pair of points
    (``xyz[i]`` in passable face ``face[i]``), ``np.inf`` where the walk gives up.

    Parameters
    ----------
    topology : MeshTopology
        The passable surface.
    xyz : (P, 3) ndarray of float
    face : (P,) ndarray of int
    pairs : (K, 2) ndarray of int
    """
    t = topology
    pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0)
    # a step a face or a vertex crossed: a straight walk crosses each at most once
    max_steps = 2 * len(t.faces) + len(t.vertices) + 2
    return _pairs(t.vertices, t.faces, t.face_edges, t.edge_faces, t.vertex_faces_ptr,
                  t.vertex_faces, np.ascontiguousarray(xyz, dtype=np.float64),
                  np.ascontiguousarray(face, dtype=np.int64), pairs, max_steps)
