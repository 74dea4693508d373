"""A real ``surfplan serve`` process on a free loopback port, for end-to-end tests.

Shared by ``tests/e2e`` and ``tests/reliability`` (the root ``conftest.py`` puts this
folder on ``sys.path``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

__all__ = ["Server", "console_script", "free_port"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def console_script() -> str:
    """The installed ``surfplan`` console script next to this interpreter."""
    path = Path(sys.executable).parent / "surfplan"
    if not path.exists():
        raise AssertionError(f"{path} not found: install the package first (pip install -e .)")
    return str(path)


class Server:
    """One ``surfplan serve`` process on a free loopback port; ``start`` again restarts."""

    def __init__(self, data_dir: Path, log_dir: Path, workers: int = 2,
                 env: dict[str, str] | None = None, fsize_limit: int | None = None) -> None:
        self.data_dir = data_dir
        self.log_dir = log_dir
        self.workers = workers
        self.extra_env = env or {}
        self.fsize_limit = fsize_limit  # RLIMIT_FSIZE of the server: simulates a full disk
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0
        self.starts = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.log_dir / f"server-{self.starts}.log"

    def start(self, timeout_s: float = 60.0, wait_kernels: bool = True,
              port: int | None = None) -> None:
        """Start the server (on ``port``, default a free one); return once it answers
        ``/healthz`` (and, with ``wait_kernels``, once its path kernels are ready)."""
        self.starts += 1
        self.port = port or free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        env.update(self.extra_env)
        limit = self.fsize_limit

        def preexec() -> None:
            if limit is not None:
                import resource

                resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        # A full-disk server logs to a pipe (RLIMIT_FSIZE limits regular files only).
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [console_script(), "serve", "--host", "127.0.0.1", "--port", str(self.port),
                 "--data-dir", str(self.data_dir), "--workers", str(self.workers)],
                stdout=log if limit is None else subprocess.DEVNULL,
                stderr=subprocess.STDOUT, env=env, start_new_session=True,
                preexec_fn=preexec if limit is not None else None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log_path.read_text()}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200 and (
                        not wait_kernels or self.kernels_ready()):
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"server did not come up: {self.log_path.read_text()}")

    def kernels_ready(self) -> bool:
        """Whether ``/readyz`` no longer says that the path kernels are being prepared."""
        ready = httpx.get(f"{self.url}/readyz", timeout=1.0)
        if ready.status_code == 200:
            return True
        detail = ready.json().get("detail")
        return not (isinstance(detail, dict) and detail.get("reason") == "kernels")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=30)

    def client(self, timeout: float = 60.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=timeout)
