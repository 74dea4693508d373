"""Fixtures of the reliability tests."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# --import-mode=importlib: make rel_helpers importable from the test modules
sys.path.insert(0, str(Path(__file__).parent))

from server_process import Server


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Fill numba's on-disk cache once so server processes do not each compile."""
    from planner.geodesic import SurfaceSolver
    from planner.terrain import terrain_from_heightmap

    solver = SurfaceSolver(terrain_from_heightmap([[0.0, 1.0, 0.0]] * 3, 1.0))
    solver.matrix([[0.0, 0.0], [2.0, 2.0]], method="extended")
    solver.route([0.0, 0.0], [2.0, 1.5])


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    srv = Server(tmp_path / "data", tmp_path)
    srv.start()
    yield srv
    srv.kill()
