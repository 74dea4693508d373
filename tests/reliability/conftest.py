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
    from service.compute.kernels import load_kernels

    load_kernels()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    srv = Server(tmp_path / "data", tmp_path)
    srv.start()
    yield srv
    srv.kill()
