"""The records of the solver: its answers (a path, a bounded matrix) and what a route or a
matrix passes between the solver and its searches."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.terrain.topology import MeshTopology

__all__ = ["ON_CORNER_TOL", "BoundedMatrix", "End", "Leg", "Snapped", "SurfacePath", "barycentric",
           "surface_end"]

# a barycentric coordinate this near 1 puts a point on the vertex, this near 0 on the
# opposite edge
ON_CORNER_TOL = 1e-9


@dataclass(frozen=True)
class Leg:
    """One straight leg of a route that passes pinch vertices: its channel and ends."""

    channel: NDArray[np.int64]
    start: NDArray[np.float64]
    end: NDArray[np.float64]


@dataclass(frozen=True)
class End:
    """A surface point as either end of an exact search: as the source, the faces
    holding it (its fan at a vertex) and the vertex it sits on (-1: none); as the
    target, its face (1,), barycentric coordinates (1, 3) and vertex (1,)."""

    faces: NDArray[np.int64]
    vertex: int
    face: NDArray[np.int64]
    bary: NDArray[np.float64]
    vertices: NDArray[np.int64]


@dataclass(frozen=True)
class Snapped:
    """Points located on the passable surface."""

    face: NDArray[np.int64]  # (K,) index into the passable faces
    xyz: NDArray[np.float64]  # (K, 3)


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
    """Certified upper bounds of pairwise surface distances
    (:meth:`planner.geodesic.SurfaceSolver.bounded_matrix`).

    Attributes
    ----------
    upper : (P, P) float64
        Never below the surface distance; ``np.inf`` only where no path exists.
    exact : (P, P) bool
        Where ``upper`` is the exact surface distance.
    """

    upper: NDArray[np.float64]
    exact: NDArray[np.bool_]


def surface_end(t: MeshTopology, face: int, p: NDArray[np.float64]) -> End:
    """How surface point ``p`` of ``face`` (of ``t``) enters an exact search, at either end."""
    bary = barycentric(t.vertices[t.faces[face]], p)
    k = int(np.argmax(bary))
    if bary[k] >= 1.0 - ON_CORNER_TOL:
        v = int(t.faces[face, k])
        fan = t.vertex_faces[t.vertex_faces_ptr[v]:t.vertex_faces_ptr[v + 1]]
        return End(fan, v, np.array([face]), bary[None, :], np.array([v]))
    k = int(np.argmin(bary))
    if bary[k] <= ON_CORNER_TOL:
        e = t.face_edges[face, (k + 1) % 3]  # the edge opposite corner k
        other = t.edge_faces[e]
        holding = other[other >= 0].astype(np.int64)
        return End(holding, -1, np.array([face]), bary[None, :], np.array([-1]))
    return End(np.array([face]), -1, np.array([face]), bary[None, :], np.array([-1]))


def barycentric(tri: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Barycentric coordinates of ``p`` in triangle ``tri`` (3, 3), clipped to the face."""
    e1, e2, r = tri[1] - tri[0], tri[2] - tri[0], p - tri[0]
    a11, a12, a22 = e1 @ e1, e1 @ e2, e2 @ e2
    b1, b2 = r @ e1, r @ e2
    det = a11 * a22 - a12 * a12
    u = (b1 * a22 - b2 * a12) / det
    w = (a11 * b2 - a12 * b1) / det
    out = np.clip(np.array([1.0 - u - w, u, w]), 0.0, 1.0)
    return out / out.sum()
