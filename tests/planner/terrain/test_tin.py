"""Error-bounded TINs of height grids (:func:`planner.terrain.tin.grid_mesh`).

The bound is checked against the grid with an independent interpolator
(matplotlib's linear interpolation on the TIN's own triangles): no data node is
further than ``max_error`` from the surface.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.tri import LinearTriInterpolator, Triangulation

from planner.errors import InvalidInput
from planner.terrain.tin import GridMesh, TINTooBig, grid_mesh


def survey(rows: int = 120, cols: int = 150, seed: int = 3) -> np.ndarray:
    """Smooth relief plus 3 cm noise, 0.2 m cells (heights in metres)."""
    r, c = np.meshgrid(np.arange(rows) * 0.2, np.arange(cols) * 0.2, indexing="ij")
    rng = np.random.default_rng(seed)
    return 2.0 * np.sin(c / 4.0) * np.cos(r / 5.0) + 0.05 * c + rng.normal(0, 0.03, (rows, cols))


def interpolate(mesh: GridMesh, z: np.ndarray) -> np.ndarray:
    """Heights of the TIN (vertex heights taken from ``z``) at every grid node."""
    rows, cols = z.shape
    r, c = mesh.rows_cols(cols)
    tri = Triangulation(c.astype(float), r.astype(float), mesh.faces)
    rr, cc = np.meshgrid(np.arange(rows, dtype=float), np.arange(cols, dtype=float),
                         indexing="ij")
    values = LinearTriInterpolator(tri, z.reshape(-1)[mesh.nodes])(cc, rr)
    return np.ma.filled(values, np.nan)


@pytest.mark.parametrize("max_error", [0.05, 0.1, 0.25])
def test_no_node_is_further_than_max_error(max_error: float) -> None:
    z = survey()
    mesh = grid_mesh(z, max_error=max_error)
    assert len(mesh.nodes) < z.size / 2
    assert mesh.max_error is not None and mesh.max_error <= max_error
    surface = interpolate(mesh, z)
    assert np.isfinite(surface).all()  # the TIN covers the whole grid
    worst = float(np.abs(surface - z).max())
    assert worst <= max_error * (1 + 1e-6) + 1e-6
    # a tighter bound keeps more nodes
    assert len(grid_mesh(z, max_error=max_error / 2).nodes) > len(mesh.nodes)


def test_faces_are_counter_clockwise_and_the_corners_kept() -> None:
    z = survey(40, 50)
    mesh = grid_mesh(z, max_error=0.1)
    r, c = mesh.rows_cols(50)
    p = np.stack([c[mesh.faces], r[mesh.faces]], axis=-1).astype(float)
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - \
        (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    assert (cross > 0).all()
    assert {0, 49, 39 * 50, 40 * 50 - 1} <= set(mesh.nodes.tolist())
    # the faces tile the grid's rectangle exactly
    np.testing.assert_allclose(cross.sum() / 2, 39 * 49)


def test_a_plane_needs_its_corners_only() -> None:
    z = np.add.outer(np.arange(30.0) * 0.5, np.arange(20.0) * 0.25)
    mesh = grid_mesh(z, max_error=1e-3)
    assert len(mesh.nodes) == 4 and len(mesh.faces) == 2
    assert mesh.passable.all()


def test_nodata_is_not_bridged() -> None:
    """A nodata hole in the middle: no face with data corners only crosses it, faces
    touching it are impassable, and the data nodes keep the bound."""
    z = survey(80, 90)
    valid = np.ones(z.shape, dtype=bool)
    valid[30:50, 20:60] = False
    z[~valid] = -9999.0  # the nodata value itself must not matter
    mesh = grid_mesh(z, max_error=0.1, valid=valid)
    rows, cols = z.shape
    r, c = mesh.rows_cols(cols)
    tri = Triangulation(c.astype(float), r.astype(float), mesh.faces)
    finder = tri.get_trifinder()
    rr, cc = np.nonzero(~valid)
    face_of_hole = finder(cc.astype(float), rr.astype(float))
    assert (face_of_hole >= 0).all()
    # every nodata node lies in (or on) impassable faces only
    assert not mesh.passable[face_of_hole].any()
    data_corner = valid.reshape(-1)[mesh.nodes]
    assert (mesh.passable == data_corner[mesh.faces].all(axis=1)).all()
    # the border is kept node by node: the impassable faces stay within one cell
    near = np.zeros_like(valid)
    near[29:51, 19:61] = True
    centroid_r = r[mesh.faces].mean(axis=1)
    centroid_c = c[mesh.faces].mean(axis=1)
    blocked = ~mesh.passable
    assert near[np.floor(centroid_r[blocked]).astype(int),
                np.floor(centroid_c[blocked]).astype(int)].all()
    # data nodes under passable faces keep the bound
    filled = np.where(valid, z, 0.0)
    surface = interpolate(mesh, filled)
    under = finder(np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")[1].astype(float),
                   np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")[0].astype(float))
    ok = valid & mesh.passable[under]
    assert float(np.abs(surface - z)[ok].max()) <= 0.1 + 1e-6


def test_too_many_vertices_stops_early() -> None:
    z = survey()
    with pytest.raises(TINTooBig):
        grid_mesh(z, max_error=0.01, max_vertices=500)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_max_error_must_be_positive(bad: float) -> None:
    with pytest.raises(InvalidInput, match="max_error"):
        grid_mesh(survey(10, 10), max_error=bad)


def test_full_grid_matches_the_grid_topology() -> None:
    z = survey(6, 7)
    mesh = grid_mesh(z, spacing=(0.2, 0.2))
    assert len(mesh.nodes) == 42 and len(mesh.faces) == 2 * 5 * 6
    assert mesh.max_error is None
