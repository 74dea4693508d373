"""Start the real ``surfplan serve`` console script on a free port and a temporary store."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest


def console_script() -> str:
    path = Path(sys.executable).parent / "surfplan"
    if not path.exists():
        pytest.fail(f"{path} not found: install the package first (pip install -e .)")
    return str(path)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """One ``surfplan serve`` process; :meth:`start` again after a stop is a restart."""

    def __init__(self, data_dir: Path, log_dir: Path) -> None:
        self.data_dir = data_dir
        self.log_dir = log_dir
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0
        self.starts = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.log_dir / f"server-{self.starts}.log"

    def start(self, timeout_s: float = 60.0) -> None:
        self.starts += 1
        self.port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [console_script(), "serve", "--host", "127.0.0.1", "--port", str(self.port),
                 "--data-dir", str(self.data_dir), "--workers", "2"],
                stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log_path.read_text()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"server did not come up: {self.log_path.read_text()}")

    def stop(self) -> None:
        """Graceful stop (SIGTERM)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)

    def kill(self) -> None:
        """Abrupt stop (SIGKILL): no cleanup code runs."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=60.0)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    srv = Server(tmp_path / "data", tmp_path)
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
    from planner.geodesic import SurfaceSolver
    from planner.mesh import terrain_from_heightmap

    solver = SurfaceSolver(terrain_from_heightmap([[0.0, 1.0, 0.0]] * 3, 1.0))
    solver.matrix([[0.0, 0.0], [2.0, 2.0]], method="extended")
    solver.route([0.0, 0.0], [2.0, 1.5])
