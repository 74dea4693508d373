"""Start the real ``surfplan serve`` console script on a free port and a temporary store."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import playwright.sync_api as playwright_sync
import pytest
from server_process import Server

CHROMIUM = Path("/usr/bin/chromium")  # Debian's; Playwright's own download is not reachable
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-default-apps",
                 "--disable-extensions", "--metrics-recording-only", "--mute-audio"]


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Debian's Chromium, headless, driven by Playwright (one per test module)."""
    assert CHROMIUM.exists(), "Debian's chromium is missing: apt-get install -y chromium"
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    srv = Server(tmp_path / "data", tmp_path)
    srv.start()
    yield srv
    if srv.proc is not None and srv.proc.poll() is None:
        srv.kill()


@pytest.fixture(scope="module")
def module_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One server shared by the tests of a module (for tests that leave no state behind
    that another could trip on)."""
    root = tmp_path_factory.mktemp("server")
    srv = Server(root / "data", root)
    srv.start()
    yield srv
    if srv.proc is not None and srv.proc.poll() is None:
        srv.kill()


def heightmap(size: int, *, seed: int = 0) -> list[list[float]]:
    """A smooth terrain of ``size x size`` heights."""
    x = np.arange(size, dtype=float)
    phase = 0.1 * seed
    z = 0.8 * np.sin(x[None, :] / 3.0 + phase) * np.cos(x[:, None] / 4.0)
    return [[round(float(v), 6) for v in row] for row in z]


@pytest.fixture
def big_terrain() -> dict:
    """A 160x160 heightmap (about 270 kB of JSON) with an obstacle: about 1 s to mesh."""
    return {"name": "big", "heightmap": {"z": heightmap(160, seed=3), "spacing": 0.5},
            "obstacles": [{"polygon": [[20, 20], [60, 20], [60, 60], [20, 60]]}]}


@pytest.fixture
def terrain() -> dict:
    """A 20x20 heightmap with a square rock in the middle."""
    return {
        "name": "e2e-wave",
        "heightmap": {"z": heightmap(20), "spacing": 1.0, "origin": [0.0, 0.0]},
        "obstacles": [{"id": "rock", "polygon": [[8, 8], [11, 8], [11, 11], [8, 11]]}],
    }


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Compile the planner's numba kernels into numba's on-disk cache before any server
    starts, so the servers load them instead of each compiling them again."""
    from service.compute.kernels import load_kernels

    load_kernels()
