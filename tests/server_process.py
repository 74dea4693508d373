"""A real ``surfplan serve`` process on a loopback port it picks itself (``--port 0``),
for end-to-end tests.

Shared by ``tests/e2e`` and ``tests/reliability`` (the root ``conftest.py`` puts this
folder on ``sys.path``).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TypeVar

import httpx
from prometheus_client.parser import text_string_to_metric_families

__all__ = ["Server", "console_script", "free_port", "refused_address", "unread_bytes",
           "wait_for"]

T = TypeVar("T")


def wait_for(check: Callable[[], T], what: str, timeout_s: float = 60.0,
             interval_s: float = 0.05) -> T:
    """Poll ``check`` until it returns something truthy (returned); fail loudly, naming
    ``what``, after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(interval_s)


def unread_bytes(sock: socket.socket, server_port: int) -> int | None:
    """Bytes sent on ``sock`` (a loopback connection to ``server_port``) that the server
    process has not read yet: what waits in either end's kernel queue, from the kernel's
    TCP table (None while the table has no such connection)."""
    client_port = sock.getsockname()[1]
    ours = theirs = None
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, remote = (int(f.split(":")[1], 16) for f in fields[1:3])
        tx_queue, rx_queue = (int(q, 16) for q in fields[4].split(":"))
        if (local, remote) == (client_port, server_port):
            ours = tx_queue  # sent, not yet taken by the server's kernel
        elif (local, remote) == (server_port, client_port):
            theirs = rx_queue  # arrived, not yet read by the server process
    return None if ours is None or theirs is None else ours + theirs


@contextmanager
def refused_address() -> Iterator[str]:
    """``127.0.0.1:PORT`` of a port held bound but not listening: connecting to it is
    refused, and no other process can take the port while the block runs."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        yield f"127.0.0.1:{s.getsockname()[1]}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _copy(pipe: IO[bytes] | None, path: Path) -> None:
    """Copy ``pipe`` into the file ``path`` line by line until the pipe closes."""
    assert pipe is not None
    with open(path, "ab") as out:
        for line in pipe:
            out.write(line)
            out.flush()


def console_script() -> str:
    """The installed ``surfplan`` console script next to this interpreter."""
    path = Path(sys.executable).parent / "surfplan"
    if not path.exists():
        raise AssertionError(f"{path} not found: install the package first (pip install -e .)")
    return str(path)


class Server:
    """One ``surfplan serve`` process on a loopback port of its own choosing; ``start``
    again restarts (on a new port)."""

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

    @property
    def port_path(self) -> Path:
        return self.log_dir / f"server-{self.starts}.port"

    def start(self, timeout_s: float = 180.0, wait_kernels: bool = True,
              port: int | None = None) -> None:
        """Start the server on a port it picks itself (``--port 0``), or on ``port`` (a
        restart behind the same address); return once it answers ``/healthz`` (and, with
        ``wait_kernels``, once its path kernels are ready)."""
        self.starts += 1
        self.port = port or 0
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        env.update(self.extra_env)
        limit = self.fsize_limit

        def preexec() -> None:
            if limit is not None:
                import resource

                resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        # another server may have used these paths before (the same log_dir)
        self.port_path.unlink(missing_ok=True)
        self.log_path.write_bytes(b"")
        command = [console_script(), "serve", "--host", "127.0.0.1", "--port", str(self.port),
                   "--data-dir", str(self.data_dir), "--workers", str(self.workers)]
        if limit is None:
            command += ["--port-file", str(self.port_path)]
            with open(self.log_path, "wb") as log:
                self.proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                             env=env, start_new_session=True)
        else:
            # RLIMIT_FSIZE limits the server's regular files (no port file, no log file):
            # its log goes through a pipe that this process copies into the log file
            self.proc = subprocess.Popen(command, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, env=env,
                                         start_new_session=True, preexec_fn=preexec)
            threading.Thread(target=_copy, args=(self.proc.stdout, self.log_path),
                             daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log_path.read_text()}")
            if not self.port:
                self.port = self._reported_port()
            try:
                if self.port and httpx.get(f"{self.url}/healthz", timeout=5.0
                                           ).status_code == 200 and (
                        not wait_kernels or self.kernels_ready()):
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"server did not come up in {timeout_s:.0f} s: "
                             f"{self.log_path.read_text()}")

    def _reported_port(self) -> int:
        """The port the server reported (its port file, else its log), 0 before that."""
        try:
            return int(self.port_path.read_text())
        except (FileNotFoundError, ValueError):
            pass
        try:
            lines = self.log_path.read_text().splitlines()
        except FileNotFoundError:
            return 0
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict) and record.get("msg") == "surfplan listening":
                return int(record["port"])
        return 0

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

    def metric(self, name: str, **labels: str) -> float:
        """The sum of the samples of metric ``name`` (with these labels) in ``/metrics``."""
        text = httpx.get(f"{self.url}/metrics", timeout=30.0).text
        return sum(sample.value for family in text_string_to_metric_families(text)
                   for sample in family.samples if sample.name == name
                   and all(sample.labels.get(k) == v for k, v in labels.items()))

    def freeze(self, timeout_s: float = 30.0) -> None:
        """SIGSTOP the server process; return once every one of its threads is stopped
        (nothing it does changes after this returns)."""
        assert self.proc is not None
        pid = self.proc.pid
        os.kill(pid, signal.SIGSTOP)

        def stopped() -> bool:
            states = []
            for task in Path(f"/proc/{pid}/task").iterdir():
                try:
                    states.append((task / "stat").read_text().rsplit(")", 1)[1].split()[0])
                except (FileNotFoundError, ProcessLookupError):
                    continue  # a thread that just ended
            return all(state in "TtZX" for state in states)

        wait_for(stopped, "the server's threads to stop", timeout_s, interval_s=0.001)
