"""What preparing a :class:`planner.geodesic.SurfaceSolver` computes, built or restored.

The point locator, the passable surface's topology, the graph of mesh vertices and
edges, and the passable pieces.  :func:`prepared_arrays` turns them into plain arrays a
caller keeps beside the map; :func:`restore_prepared` takes them back, so a map is
prepared again by loading instead of rebuilding.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from planner.geodesic.steiner import SearchGraph, edge_graph
from planner.terrain import FaceLocator, MeshTopology, TerrainMesh, build_topology

__all__ = ["PREPARED_FORMAT", "TOPOLOGY_ARRAYS", "Prepared", "build_prepared",
           "distinct_nbytes", "prepared_arrays", "restore_prepared"]

PREPARED_FORMAT = 2  # bump when prepared_arrays changes what it holds
TOPOLOGY_ARRAYS = ("edges", "face_edges", "edge_faces", "corner_angles", "vertex_angle",
                   "rim_vertex", "vertex_faces_ptr", "vertex_faces")


@dataclass(frozen=True)
class Prepared:
    """A solver's preparation.

    Attributes
    ----------
    locator : FaceLocator
        Point location over the terrain's faces.
    topology : MeshTopology
        The passable surface.
    vertex_graph : SearchGraph
        Mesh vertices joined by their edges (3-D lengths).
    piece : (N,) ndarray of int
        The passable piece of each vertex (joined through shared vertices too).
    """

    locator: FaceLocator
    topology: MeshTopology
    vertex_graph: SearchGraph
    piece: NDArray[np.int64]


def build_prepared(terrain: TerrainMesh, pfaces: NDArray[np.int64]) -> Prepared:
    """Prepare ``terrain`` whose passable faces are ``pfaces``."""
    verts = terrain.vertices
    # the locator's bucket grid and the topology are independent and numpy
    # releases the GIL in their sorts: built side by side
    with ThreadPoolExecutor(max_workers=1) as side:
        pending = side.submit(FaceLocator, verts, terrain.faces, terrain.passable)
        topology = build_topology(verts, pfaces)
        locator = pending.result()
    graph = edge_graph(topology)
    # passable pieces (joined through shared vertices too): a pair in two pieces
    # is unreachable without a search over the whole of its piece
    n_v = len(verts)
    adjacency = csr_matrix((np.ones(len(graph.indices)), graph.indices, graph.indptr),
                           shape=(n_v, n_v))
    piece = connected_components(adjacency, directed=False)[1].astype(np.int64)
    return Prepared(locator, topology, graph, piece)


def distinct_nbytes(arrays: Sequence[NDArray[Any]]) -> int:
    """Bytes held by ``arrays``, an array shared by two of them (the same memory: the
    terrain's faces as the topology's, the topology's as the edge graph's) counted once."""
    seen: dict[tuple[int, int], int] = {}
    for a in arrays:
        a = np.asarray(a)
        seen[(a.__array_interface__["data"][0], a.nbytes)] = a.nbytes
    return int(sum(seen.values()))


def prepared_arrays(prepared: Prepared) -> dict[str, NDArray[Any]]:
    """The preparation as plain arrays (:func:`restore_prepared` takes them)."""
    t, graph = prepared.topology, prepared.vertex_graph
    out: dict[str, NDArray[Any]] = {
        "format": np.array([PREPARED_FORMAT]),
        "piece": prepared.piece,
        "edges_indptr": graph.indptr, "edges_indices": graph.indices,
        "edges_weights": graph.weights,
    }
    out |= {f"locator{name}": value for name, value in prepared.locator.arrays().items()}
    out |= {f"topology_{name}": getattr(t, name) for name in TOPOLOGY_ARRAYS}
    return out


def restore_prepared(terrain: TerrainMesh, pfaces: NDArray[np.int64],
                     prepared: Mapping[str, NDArray[Any]]) -> Prepared:
    """Take :func:`prepared_arrays` of the same terrain; ValueError when they do not fit."""
    verts = terrain.vertices
    try:
        if int(np.asarray(prepared["format"]).reshape(-1)[0]) != PREPARED_FORMAT:
            raise ValueError("prepared arrays of another format")
        locator = FaceLocator.from_arrays(
            verts, terrain.faces, terrain.passable,
            {k.removeprefix("locator"): v for k, v in prepared.items()
             if k.startswith("locator")})
        topology = MeshTopology(
            vertices=verts, faces=pfaces,
            **{name: np.asarray(prepared[f"topology_{name}"]) for name in TOPOLOGY_ARRAYS})
        graph = SearchGraph(
            n_nodes=len(verts), positions=verts, indptr=prepared["edges_indptr"],
            indices=prepared["edges_indices"], weights=prepared["edges_weights"],
            face_nodes=np.asarray(topology.faces, dtype=np.int64))
        piece = np.asarray(prepared["piece"])
    except KeyError as exc:
        raise ValueError(f"prepared arrays lack {exc}") from None
    except (TypeError, IndexError, AttributeError) as exc:
        raise ValueError(f"prepared arrays of the wrong kind: {exc}") from None
    t, n, m = topology, len(verts), len(pfaces)
    if (t.face_edges.shape != (m, 3) or t.vertex_angle.shape != (n,) or
            t.edge_faces.shape != (len(t.edges), 2) or piece.shape != (n,) or
            graph.indptr.shape != (n + 1,) or
            t.vertex_faces_ptr.shape != (n + 1,) or
            (len(t.edges) and int(t.edges.max()) >= n)):
        raise ValueError("the prepared arrays do not fit the terrain")
    return Prepared(locator, topology, graph, piece)
