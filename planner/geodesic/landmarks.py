"""Landmarks: exact distances from a few vertices, for the search's ALT bounds.

A landmark's distances are one full exact propagation (:func:`run_exact_search` in
distance order, no target), so every vertex's distance is exact; the kernels of
:mod:`planner.geodesic.alt` turn them into lower bounds of the rest of a path.  The
landmarks are spread by farthest-point selection over the mesh's edge graph inside
the largest passable piece (vertices of other pieces get inf: no bound there).

:func:`landmark_arrays` and :func:`restore_landmarks` keep them beside a map's
other prepared arrays (the store checksums them with the rest); arrays that do not fit
the terrain are refused, and the caller builds them again.
"""

from __future__ import annotations

from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.geodesic.alt import Landmarks
from planner.geodesic.ends import End
from planner.geodesic.exact import NO_GOALS, SearchStore, run_exact_search
from planner.geodesic.steiner import SearchGraph
from planner.terrain import MeshTopology

__all__ = ["LANDMARK_FORMAT", "Landmarks", "build_landmarks", "choose_landmarks",
           "landmark_arrays", "restore_landmarks", "with_landmarks"]

LANDMARK_FORMAT = 1  # bump when landmark_arrays changes what it holds
_NO_TARGET = np.zeros(0, dtype=np.int64)


def choose_landmarks(graph: SearchGraph, piece: NDArray[np.int64], count: int
                     ) -> NDArray[np.int64]:
    """``count`` vertices of the largest piece, each the farthest (over mesh edges) from
    those chosen before; the first is the farthest from the piece's first vertex."""
    n = graph.n_nodes
    if n == 0 or count <= 0:
        return np.zeros(0, dtype=np.int64)
    big = int(np.bincount(piece).argmax())
    adjacency = csr_matrix((graph.weights, graph.indices, graph.indptr), shape=(n, n))
    inside = piece == big
    near = dijkstra(adjacency, directed=False, indices=int(np.flatnonzero(inside)[0]))
    chosen: list[int] = []
    reach = np.where(inside, near, -np.inf)
    for _ in range(min(count, int(inside.sum()))):
        v = int(np.argmax(reach))
        chosen.append(v)
        d = dijkstra(adjacency, directed=False, indices=v)
        # the least distance to a chosen landmark, the first from the start vertex
        reach = np.where(inside, d if len(chosen) == 1 else np.minimum(reach, d), -np.inf)
        reach[chosen] = -np.inf
    return np.array(chosen, dtype=np.int64)


def _propagate(topology: MeshTopology, v: int, max_windows: int, stop: NDArray[np.int8]
               ) -> NDArray[np.float64] | None:
    """Exact distances of every vertex from vertex ``v``; None past the window cap."""
    t = topology
    fan = t.vertex_faces[t.vertex_faces_ptr[v]:t.vertex_faces_ptr[v + 1]].astype(np.int64)
    source = End(faces=fan, vertex=v, face=fan[:1], bary=np.zeros((1, 3)),
                 vertices=np.array([v], dtype=np.int64))
    res = run_exact_search(t, source, t.vertices[v], _NO_TARGET,
                           np.zeros((0, 3)), _NO_TARGET, goals=NO_GOALS,
                           max_windows=max_windows, stop=stop, store=SearchStore())
    if stop[0] != 0 or len(res.win_edge) > max_windows:
        return None
    return res.v_dist


def build_landmarks(topology: MeshTopology, graph: SearchGraph, piece: NDArray[np.int64],
                    count: int, *, max_windows: int, threads: int = 1,
                    stop: NDArray[np.int8] | None = None) -> Landmarks | None:
    """``count`` landmarks and their exact distances (one full propagation each, on
    ``threads`` threads); None when a propagation passes ``max_windows`` windows or
    ``stop`` is set."""
    flag = np.zeros(1, dtype=np.int8) if stop is None else stop
    vertices = choose_landmarks(graph, piece, count)
    if len(vertices) == 0:
        return None
    with ThreadPoolExecutor(max_workers=max(1, min(threads, len(vertices)))) as pool:
        rows = list(pool.map(lambda v: _propagate(topology, int(v), max_windows, flag),
                             vertices))
    done = [r for r in rows if r is not None]
    if len(done) < len(rows):
        return None
    return Landmarks(vertices, np.ascontiguousarray(np.stack(done, axis=1)))


def with_landmarks(arrays: dict[str, NDArray[Any]], landmarks: Landmarks | None
                   ) -> dict[str, NDArray[Any]]:
    """``arrays`` (a solver's prepared arrays) with ``landmarks`` among them, if any."""
    return arrays if landmarks is None else arrays | landmark_arrays(landmarks)


def landmark_arrays(landmarks: Landmarks) -> dict[str, NDArray[Any]]:
    """The landmarks as plain arrays, to keep beside a map's prepared arrays."""
    return {"landmarks_format": np.array([LANDMARK_FORMAT]),
            "landmarks_vertices": landmarks.vertices,
            "landmarks_distances": landmarks.distances}


def restore_landmarks(arrays: Mapping[str, NDArray[Any]], n_vertices: int
                      ) -> Landmarks | None:
    """:func:`landmark_arrays` back; None when there are none, ValueError when they do
    not fit a terrain of ``n_vertices``."""
    if "landmarks_distances" not in arrays:
        return None
    try:
        if int(np.asarray(arrays["landmarks_format"]).reshape(-1)[0]) != LANDMARK_FORMAT:
            raise ValueError("landmarks of another format")
        vertices = np.asarray(arrays["landmarks_vertices"], dtype=np.int64)
        distances = np.asarray(arrays["landmarks_distances"])
    except KeyError as exc:
        raise ValueError(f"landmark arrays lack {exc}") from None
    k = len(vertices)
    if (distances.dtype != np.float64 or distances.shape != (n_vertices, k) or
            (k and (vertices.min() < 0 or vertices.max() >= n_vertices)) or
            np.isnan(distances).any() or (distances < 0.0).any() or
            (k and (distances[vertices, np.arange(k)] != 0.0).any())):
        raise ValueError("the landmark arrays do not fit the terrain")
    return Landmarks(vertices, np.ascontiguousarray(distances))
