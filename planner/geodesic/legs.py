"""A geodesic split at the vertices it bends at: one refined channel per straight leg."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.ends import Leg
from planner.geodesic.refine import refine
from planner.terrain import MeshTopology

__all__ = ["leg_face", "split_legs"]


def split_legs(t: MeshTopology, scratch: Callable[[], NDArray[np.int64]], nodes: list[int],
               fa: int, a: NDArray[np.float64], va: int, fb: int, b: NDArray[np.float64],
               vb: int) -> list[Leg] | None:
    """Split an exact search's path at the vertices it bends at, one refined
    channel per leg; None if a leg has none.

    ``nodes`` are the path's vertex and ``n + edge`` nodes strictly between ``a``
    (in face ``fa``, on vertex ``va`` or -1) and ``b`` (``fb``, ``vb``).  A geodesic
    is straight between its bend vertices, so the legs' lengths add up to the
    searched distance.
    """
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
    legs: list[Leg] = []
    for k, edges in enumerate(between):
        (p, pf, pv), (q, qf, qv) = stops[k], stops[k + 1]
        first = leg_face(t, pf, pv, edges[0] - n if edges else -1, qf, qv)
        last = leg_face(t, qf, qv, edges[-1] - n if edges else -1, pf, pv)
        if first < 0 or last < 0:
            return None
        if not edges and first != last:
            last = first
        channel = channel_from_nodes(t, n, 1, edges, first, last, scratch())
        if channel is None:
            return None
        final, _ = refine(t.vertices, t.faces, t.face_edges, t.edge_faces, t.edges,
                          t.corner_angles, t.vertex_angle, channel, p, q, scratch())
        legs.append(Leg(final, p, q))
    return legs

def leg_face(t: MeshTopology, face: int, vertex: int, edge: int, other_face: int,
         other_vertex: int) -> int:
    """The face a leg starts in at a stop (a point in ``face``, on ``vertex`` or -1):
    the face holding ``vertex`` beside the leg's first crossed ``edge``, or, with no
    edge crossed, one holding both stops; -1 when there is none."""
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
