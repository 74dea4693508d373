"""Meshes of height grids that keep the grid's own nodes: every node, or an
error-bounded TIN of them.

A grid mesh is given in *index space*: ``nodes`` are flat indices ``row * cols + col``
of the grid nodes kept as vertices, ``faces`` index into ``nodes``.  The caller puts
the nodes where they belong (an affine grid, or cell centres projected from a
geographic CRS), so the same topology serves every frame.

Nodata nodes (``valid`` False) take the height of their nearest data node (the mesh
stays a surface) and every face with a nodata corner is impassable, as on the full
grid.  A TIN never bridges a nodata area: the refinement sees the nodata nodes raised
far above the terrain, so no face joins data nodes across them, and the border is
kept node by node.

Notes
-----
The TIN is the greedy Delaunay refinement of Garland and Heckbert ("Fast polygonal
approximation of terrains and height fields", 1995) as implemented by ``hmm`` and
wrapped by ``pydelatin``: points are inserted where the surface is furthest from the
grid until no grid node is further than ``max_error`` (in height) from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidInput
from planner.terrain.mesh import grid_faces

__all__ = ["GridMesh", "TINTooBig", "fill_nodata", "grid_mesh"]


class TINTooBig(InvalidInput):
    """The TIN needs more vertices than allowed at that ``max_error``."""


@dataclass(frozen=True, eq=False)
class GridMesh:
    """A triangle mesh over some nodes of a height grid.

    Attributes
    ----------
    nodes : (K,) int64
        Flat indices ``row * cols + col`` of the grid nodes used as vertices, ascending.
    faces : (M, 3) int64
        Indices into ``nodes``, counter-clockwise in (col, row) index space.
    passable : (M,) bool
        False for a face with a nodata corner.
    heights : (K,) float64
        The height of each node (a nodata node's: its nearest data node's).
    max_error : float or None
        The largest height difference between a grid node with data and the surface
        (None: every node is a vertex, the error is 0).
    """

    nodes: NDArray[np.int64]
    faces: NDArray[np.int64]
    passable: NDArray[np.bool_]
    heights: NDArray[np.float64]
    max_error: float | None = None

    def rows_cols(self, cols: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(row, col)`` of each node, each ``(K,) int64``."""
        return self.nodes // cols, self.nodes % cols


def _heights(z: ArrayLike) -> NDArray[np.floating[Any]]:
    """``z`` as float32 or float64 (float32 kept: a survey grid is not copied)."""
    grid = np.asarray(z)
    if grid.dtype not in (np.float32, np.float64):
        grid = grid.astype(np.float64)
    return grid


def fill_nodata(z: ArrayLike, valid: ArrayLike | None) -> NDArray[np.floating[Any]]:
    """Heights with every nodata node set to its nearest data node's height.

    Returns
    -------
    z : (rows, cols) float32 or float64, as given (``z`` itself when it has no nodata)
    """
    from scipy.ndimage import distance_transform_edt

    grid = _heights(z)
    if valid is None:
        return grid
    mask = np.asarray(valid, dtype=bool)
    if mask.shape != grid.shape:
        raise InvalidInput(f"the nodata mask has shape {list(mask.shape)}, the heights "
                           f"{list(grid.shape)}", {"field": "heightmap.valid"})
    if not mask.any():
        raise InvalidInput("the height grid has no cell with data", {"field": "heightmap.z"})
    if mask.all():
        return grid
    nearest = distance_transform_edt(~mask, return_distances=False, return_indices=True)
    return grid[nearest[0], nearest[1]]


def grid_mesh(z: ArrayLike, *, spacing: tuple[float, float] = (1.0, 1.0),
              valid: ArrayLike | None = None, max_error: float | None = None,
              max_vertices: int | None = None) -> GridMesh:
    """Mesh a height grid in index space: every node, or an error-bounded TIN.

    Parameters
    ----------
    z : (rows, cols) array_like
        Heights (nodata nodes may hold anything when ``valid`` marks them).
    spacing : (dx, dy)
        Approximate node spacing in metres: it picks each cell's shorter 3-D diagonal
        on the full grid (the TIN is measured in height only).
    valid : (rows, cols) bool array_like, optional
        False marks a nodata node.
    max_error : float, optional
        Mesh an error-bounded TIN: no data node's height is further than this from the
        surface.  None: every node is a vertex (two triangles per cell).
    max_vertices : int, optional
        Stop refining past this many vertices and raise :class:`TINTooBig`.

    Returns
    -------
    GridMesh

    Examples
    --------
    >>> import numpy as np
    >>> plane = np.add.outer(np.arange(5.0), np.arange(6.0))  # a plane: 4 corners suffice
    >>> tin = grid_mesh(plane, max_error=0.01)
    >>> tin.nodes.tolist(), len(tin.faces)
    ([0, 5, 24, 29], 2)
    >>> full = grid_mesh(plane)
    >>> len(full.nodes), len(full.faces)
    (30, 40)
    """
    grid = _heights(z)
    if grid.ndim != 2 or grid.shape[0] < 2 or grid.shape[1] < 2:
        raise InvalidInput("the height grid must be at least 2x2", {"field": "heightmap.z"})
    rows, cols = grid.shape
    mask = None if valid is None else np.asarray(valid, dtype=bool)
    if mask is not None and mask.all():
        mask = None
    filled = fill_nodata(grid, mask)
    if mask is None and not np.isfinite(filled).all():
        raise InvalidInput("the height grid holds a value that is not finite",
                           {"field": "heightmap.z"})
    if max_error is None:
        faces = grid_faces(rows, cols, np.asarray(filled, dtype=np.float64), float(spacing[0]),
                           float(spacing[1]))
        nodes = np.arange(rows * cols, dtype=np.int64)
        error: float | None = None
    else:
        nodes, faces, error = _tin(filled, mask, float(max_error), max_vertices)
    passable: NDArray[np.bool_] = np.ones(len(faces), dtype=bool)
    if mask is not None:
        passable = np.asarray(mask.reshape(-1)[nodes[faces]].all(axis=1), dtype=bool)
        if not passable.any():
            raise InvalidInput("the height grid has no cell with data on all its corners",
                               {"field": "heightmap.z"})
    heights = np.asarray(filled.reshape(-1)[nodes], dtype=np.float64)
    return GridMesh(nodes=nodes, faces=faces, passable=passable, heights=heights,
                    max_error=error)


def _tin(filled: NDArray[np.floating[Any]], mask: NDArray[np.bool_] | None, max_error: float,
         max_vertices: int | None) -> tuple[NDArray[np.int64], NDArray[np.int64], float]:
    """Nodes, faces (counter-clockwise in (col, row)) and the achieved error of the TIN."""
    from pydelatin import Delatin

    if not np.isfinite(max_error) or max_error <= 0:
        raise InvalidInput("max_error must be > 0", {"field": "max_error"})
    rows, cols = filled.shape
    heights = np.asarray(filled, dtype=np.float32)
    if mask is not None:
        heights = heights.copy()
        # the nodata plateau far above the terrain: a face joining data nodes across
        # it would miss it by more than max_error, so the refinement keeps its border
        span = float(filled.max() - filled.min())
        heights[~mask] += np.float32(2.0 * span + 10.0 * max_error + 1.0)
    if max_vertices is None:
        tin = Delatin(heights, max_error=max_error)
    else:
        tin = Delatin(heights, max_error=max_error, max_points=int(max_vertices) + 1)
    points = np.rint(np.asarray(tin.vertices)[:, :2]).astype(np.int64)
    if max_vertices is not None and len(points) > max_vertices:
        raise TINTooBig(f"the TIN at max_error {max_error:g} needs more than {max_vertices} "
                        f"vertices", {"field": "max_error", "max": int(max_vertices)})
    del heights
    # pydelatin's y counts rows from the last one
    flat = (rows - 1 - points[:, 1]) * cols + points[:, 0]
    order = np.argsort(flat, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[np.asarray(tin.triangles, dtype=np.int64)]
    nodes = flat[order]
    r, c = nodes // cols, nodes % cols
    p = np.stack([c[faces], r[faces]], axis=-1)  # (M, 3, 2) in (col, row)
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - \
        (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    faces = np.where((cross < 0)[:, None], faces[:, [0, 2, 1]], faces)
    faces = faces[cross != 0]
    return nodes.astype(np.int64), np.ascontiguousarray(faces, dtype=np.int64), \
        float(tin.error)
