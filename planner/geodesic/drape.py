"""Draped paths: certified upper bounds of surface distances, in microseconds a pair.

The draped path of two surface points follows the vertical plane through them: from the
first point's face it crosses, face by face, the edges that the straight xy segment
crosses, each piece a straight segment inside one face (between two points on that
face's boundary), until it reaches the second point's face.  Every piece lies on the
surface, so the path is a surface path and its length is never below the geodesic.  It
costs one step a face crossed (a 1 km pair on a 0.5 m grid: about 6,000 steps), where
the traditional Dijkstra's upper bound costs a search over a disc of the map.

The walk gives up (no bound, ``np.inf``) where a bound would need care: the segment
passes within a rounding tolerance of a vertex, leaves the passable surface (the rim,
an obstacle, closed ground), or takes more steps than allowed.  A caller then falls back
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
_VERTEX_TOL = 1e-9  # of an edge: a crossing this near a corner gives up


@njit(cache=True, nogil=True)
def drape_length(verts: NDArray[np.float64], faces: NDArray[np.int64],
                 face_edges: NDArray[np.int64], edge_faces: NDArray[np.int64],
                 p: NDArray[np.float64], fp: int, q: NDArray[np.float64], fq: int,
                 max_steps: int) -> float:
    """Length of the draped path from ``p`` (in face ``fp``) to ``q`` (in ``fq``), or
    ``np.inf`` where the walk gives up (see the module's notes)."""
    dx = q[0] - p[0]
    dy = q[1] - p[1]
    cx, cy, cz = p[0], p[1], p[2]
    f = fp
    came = -1  # the edge the walk entered f through
    total = 0.0
    for _ in range(max_steps):
        if f == fq:
            total += np.sqrt((q[0] - cx) ** 2 + (q[1] - cy) ** 2 + (q[2] - cz) ** 2)
            return total * ROUND_UP
        # the exit: the edge of f (not the entry) that the line crosses farthest along
        best_t = -np.inf
        best_k = -1
        best_s = 0.0
        for k in range(3):
            e = face_edges[f, k]
            if e == came:
                continue
            a = faces[f, k]
            b = faces[f, (k + 1) % 3]
            ex = verts[b, 0] - verts[a, 0]
            ey = verts[b, 1] - verts[a, 1]
            denom = dx * ey - dy * ex
            if denom == 0.0:
                continue
            rx = verts[a, 0] - p[0]
            ry = verts[a, 1] - p[1]
            t = (rx * ey - ry * ex) / denom
            s = (rx * dy - ry * dx) / denom
            if s < -_VERTEX_TOL or s > 1.0 + _VERTEX_TOL:
                continue
            if t > best_t:
                best_t, best_k, best_s = t, k, s
        if best_k < 0 or best_s < _VERTEX_TOL or best_s > 1.0 - _VERTEX_TOL:
            return np.inf  # no exit, or through a corner
        if best_t > 1.0 + _VERTEX_TOL:
            return np.inf  # past the second point without meeting its face
        a = faces[f, best_k]
        b = faces[f, (best_k + 1) % 3]
        xx = verts[a, 0] + best_s * (verts[b, 0] - verts[a, 0])
        xy = verts[a, 1] + best_s * (verts[b, 1] - verts[a, 1])
        xz = verts[a, 2] + best_s * (verts[b, 2] - verts[a, 2])
        total += np.sqrt((xx - cx) ** 2 + (xy - cy) ** 2 + (xz - cz) ** 2)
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
           xyz: NDArray[np.float64], face: NDArray[np.int64], pairs: NDArray[np.int64],
           max_steps: int) -> NDArray[np.float64]:
    out = np.empty(pairs.shape[0])
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        out[k] = drape_length(verts, faces, face_edges, edge_faces, xyz[i], face[i], xyz[j],
                              face[j], max_steps)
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
    # one step a face crossed: a straight walk crosses each face at most once
    max_steps = len(t.faces) + 2
    return _pairs(t.vertices, t.faces, t.face_edges, t.edge_faces,
                  np.ascontiguousarray(xyz, dtype=np.float64),
                  np.ascontiguousarray(face, dtype=np.int64), pairs, max_steps)
