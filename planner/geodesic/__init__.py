"""Surface-optimal paths on a terrain mesh: the exact window search and the solver.

:class:`SurfaceSolver` (in :mod:`planner.geodesic.solver`) is the entry point; the
modules below it are its pieces: the exact search (``exact``: the kernel and its one
typed wrapper, over ``windows``, ``pivots``, ``heap`` and ``planar``), the records it
passes (``ends``), its preparation (``preparation``), the matrices (``matrix``, which
takes a ``MatrixContext`` the solver provides) and their window-density model
(``density``), Steiner-graph seeding (``steiner``, ``seeded``), channels from seeds
(``channel``), unfolding and the funnel (``funnel``), legs at bend vertices (``legs``)
and the local refinement at bends (``refine``).
"""

from planner.geodesic.channel import channel_from_nodes
from planner.geodesic.exact import exact_search
from planner.geodesic.funnel import funnel, unfold
from planner.geodesic.refine import improve_sides, refine, route_length
from planner.geodesic.solver import (
    METHODS,
    SurfacePath,
    SurfaceSolver,
    distance_matrix,
    shortest_path,
)
from planner.geodesic.steiner import SearchGraph, edge_graph, steiner_graph

__all__ = [
    "METHODS",
    "SearchGraph",
    "SurfacePath",
    "SurfaceSolver",
    "channel_from_nodes",
    "distance_matrix",
    "edge_graph",
    "exact_search",
    "funnel",
    "improve_sides",
    "refine",
    "route_length",
    "shortest_path",
    "steiner_graph",
    "unfold",
]
