"""Test-session set-up shared by every test directory."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# shared test helpers (tests/server_process.py) importable under --import-mode=importlib
sys.path.insert(0, str(Path(__file__).parent / "tests"))


def pytest_configure(config: pytest.Config) -> None:
    # Compile the numba kernels once in the controlling process, before xdist
    # starts its workers and the end-to-end tests start servers: they then all
    # load the kernels from numba's on-disk cache instead of compiling each.
    if not hasattr(config, "workerinput"):
        from planner.warmup import warmup

        warmup()
