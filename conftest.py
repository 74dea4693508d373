"""Test-session set-up shared by every test directory."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    # Compile the numba kernels once in the controlling process, before xdist
    # starts its workers and the end-to-end tests start servers: they then all
    # load the kernels from numba's on-disk cache instead of compiling each.
    if not hasattr(config, "workerinput"):
        from planner.warmup import warmup

        warmup()
