"""Accuracy of method="extended" against the exact MMP geodesic (pygeodesic) on seeded
random terrains (GEODESIC.md: the exact answer on the mesh is the reference).

Run ``pytest -s tests/planner/geodesic/test_oracle.py`` to see the measured figures; they are
also recorded as junit properties (``record_property``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pygeodesic import geodesic  # the exact oracle, a [test] dependency: never skipped

from planner.geodesic import SurfaceSolver
from planner.terrain import TerrainMesh, terrain_from_heightmap, terrain_from_points

N_PAIRS = 100
EXACT_RTOL = 1e-6  # a pair counts as exact within this relative error
TARGET_SHARE = 0.99  # of pairs exact
TARGET_WORST = 1e-3  # relative excess of the worst pair
NEVER_SHORTER = 1e-9  # relative: shorter than exact means a path off the surface


def peaks(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """MATLAB's ``peaks`` on [-3, 3]^2: three hills, three pits and saddles between."""
    return (3 * (1 - x) ** 2 * np.exp(-x ** 2 - (y + 1) ** 2)
            - 10 * (x / 5 - x ** 3 - y ** 5) * np.exp(-x ** 2 - y ** 2)
            - np.exp(-(x + 1) ** 2 - y ** 2) / 3)


def peaks_grid() -> TerrainMesh:
    """33x33 heightmap of ``peaks`` plus N(0, 0.02) noise, spacing 6/32."""
    rng = np.random.default_rng(33)
    h = 6.0 / 32
    ax = -3.0 + h * np.arange(33)
    z = peaks(ax[None, :], ax[:, None]) + rng.normal(0.0, 0.02, (33, 33))
    return terrain_from_heightmap(z, h, origin=(-3.0, -3.0))


def peaks_scatter() -> TerrainMesh:
    """1000 uniform samples of ``peaks`` plus N(0, 0.02) noise, Delaunay in xy."""
    rng = np.random.default_rng(1000)
    xy = rng.uniform(-3.0, 3.0, (1000, 2))
    z = peaks(xy[:, 0], xy[:, 1]) + rng.normal(0.0, 0.02, 1000)
    return terrain_from_points(np.column_stack([xy, z]))


def peaks_obstacles() -> TerrainMesh:
    """The 33x33 grid with two obstacles cut in (paths bend round their corners)."""
    rng = np.random.default_rng(34)
    h = 6.0 / 32
    ax = -3.0 + h * np.arange(33)
    z = peaks(ax[None, :], ax[:, None]) + rng.normal(0.0, 0.02, (33, 33))
    return terrain_from_heightmap(z, h, origin=(-3.0, -3.0), obstacles=[
        [[-1.3, -1.1], [0.4, -1.6], [0.9, -0.2], [-0.6, 0.3]],
        [[0.6, 1.2], [2.1, 0.9], [1.7, 2.3]]])


def passable_submesh(terrain: TerrainMesh) -> tuple[np.ndarray, np.ndarray]:
    """The passable faces and the vertices they use (the oracle needs no unused ones)."""
    faces = terrain.faces[terrain.passable]
    used = np.unique(faces)
    index = np.full(terrain.n_vertices, -1)
    index[used] = np.arange(len(used))
    return terrain.vertices[used], index[faces]


TERRAINS: dict[str, tuple[Callable[[], TerrainMesh], int]] = {
    "grid": (peaks_grid, 1),
    "scatter": (peaks_scatter, 2),
    "obstacles": (peaks_obstacles, 3),
}

# The window search is exact: every pair equal to the oracle up to rounding.
FLOOR_SHARE = {"grid": 1.0, "scatter": 1.0, "obstacles": 1.0}
FLOOR_WORST = {"grid": 1e-9, "scatter": 1e-9, "obstacles": 1e-9}


@pytest.fixture(scope="module", params=sorted(TERRAINS))
def comparison(request: pytest.FixtureRequest) -> dict[str, Any]:
    """Exact and extended distances for N_PAIRS seeded vertex pairs."""
    name = request.param
    build, seed = TERRAINS[name]
    terrain = build()
    verts, faces = passable_submesh(terrain)
    rng = np.random.default_rng(seed)
    pairs = np.array([rng.choice(len(verts), 2, replace=False) for _ in range(N_PAIRS)])
    exact_solver = geodesic.PyGeodesicAlgorithmExact(verts, faces)
    exact = np.array([exact_solver.geodesicDistance(int(i), int(j))[0] for i, j in pairs])
    solver = SurfaceSolver(terrain)
    xy = verts[:, :2]
    ours = np.array([solver.route(xy[i], xy[j]).distance for i, j in pairs])
    rel = (ours - exact) / exact
    # a matrix of 12 points, each row against the oracle's one-source run
    points = rng.choice(len(verts), 12, replace=False)
    want = np.array([exact_solver.geodesicDistances(np.array([p]), points)[0] for p in points])
    got = solver.matrix(xy[points])
    figures = {
        "terrain": name,
        "vertices": terrain.n_vertices,
        "pairs": len(pairs),
        "share_exact": float(np.mean(np.abs(rel) <= EXACT_RTOL)),
        "median_excess": float(np.median(rel)),
        "worst_excess": float(rel.max()),
        "most_below_exact": float(rel.min()),
        "worst_pair": pairs[int(np.argmax(rel))].tolist(),
    }
    return {"name": name, "pairs": pairs, "exact": exact, "ours": ours, "rel": rel,
            "figures": figures, "matrix": (want, got)}


def test_figures_and_never_shorter_than_exact(comparison: dict[str, Any],
                                              record_property: Callable[[str, Any], None]
                                              ) -> None:
    f = comparison["figures"]
    for key, value in f.items():
        record_property(key, value)
    print(f"\noracle {f['terrain']} ({f['vertices']} vertices, {f['pairs']} pairs): "
          f"exact to 1e-6: {f['share_exact']:.0%}, median excess {f['median_excess']:.2e}, "
          f"worst {f['worst_excess']:.3%} (vertices {f['worst_pair']}), "
          f"lowest {f['most_below_exact']:.1e}")
    assert np.isfinite(comparison["exact"]).all() and (comparison["exact"] > 0).all()
    rel = comparison["rel"]
    assert rel.min() >= -NEVER_SHORTER, (
        f"shorter than the exact geodesic by {-rel.min():.2e} (pair "
        f"{comparison['pairs'][int(np.argmin(rel))].tolist()})")


def test_no_worse_than_measured_floor(comparison: dict[str, Any]) -> None:
    f = comparison["figures"]
    assert f["share_exact"] >= FLOOR_SHARE[comparison["name"]]
    assert f["worst_excess"] <= FLOOR_WORST[comparison["name"]]


def test_matrix_equals_the_oracle(comparison: dict[str, Any]) -> None:
    want, got = comparison["matrix"]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_accuracy_target(comparison: dict[str, Any]) -> None:
    """At least 99 % of pairs exact to 1e-6 and the worst within 0.1 % (the issue's bar)."""
    f = comparison["figures"]
    assert f["share_exact"] >= TARGET_SHARE, f
    assert f["worst_excess"] <= TARGET_WORST, f
