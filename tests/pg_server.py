"""A real PostgreSQL server for the tests: Debian's ``postgresql`` binaries (``initdb``,
``pg_ctl``) run on a fresh cluster in a temporary directory, on a free loopback port,
and torn down afterwards (the root ``conftest.py`` puts this folder on ``sys.path``).

PostgreSQL refuses to run as root: as root, the binaries run as the ``postgres`` user
the package creates.  A machine without PostgreSQL fails the tests that need it (it is
a dependency of the test suite, installed as ``apt-get install -y postgresql``).
"""

from __future__ import annotations

import glob
import os
import pwd
import secrets
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from server_process import free_port

__all__ = ["INSTALL", "PostgresServer", "pg_binaries", "postgres_server", "postgres_url"]

INSTALL = "apt-get install -y postgresql"
_USER = "surfplan"  # the cluster's superuser (initdb -U)


def pg_binaries() -> Path:
    """The newest ``/usr/lib/postgresql/<major>/bin`` holding initdb and pg_ctl.

    Raises
    ------
    AssertionError
        PostgreSQL is not installed (the message gives the install line).
    """
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"),
                   key=lambda p: int(Path(p).parent.parent.name)
                   if Path(p).parent.parent.name.isdigit() else 0)
    for initdb in reversed(found):
        bin_dir = Path(initdb).parent
        if (bin_dir / "pg_ctl").exists():
            return bin_dir
    raise AssertionError(f"PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb): "
                         f"install it with `{INSTALL}`")


class PostgresServer:
    """One running PostgreSQL cluster; :meth:`new_database` gives each test its own."""

    def __init__(self, root: Path, port: int, run_as: list[str]) -> None:
        self.root = root
        self.port = port
        self.run_as = run_as

    @property
    def admin_url(self) -> str:
        return f"postgresql://{_USER}@127.0.0.1:{self.port}/postgres"

    def url(self, database: str) -> str:
        """A URL of ``database`` on this server."""
        return f"postgresql://{_USER}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """Create an empty database; returns its URL."""
        import psycopg

        name = "t_" + secrets.token_hex(6)
        with psycopg.connect(self.admin_url, autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return self.url(name)


def _run_as() -> list[str]:
    if os.geteuid() != 0:
        return []
    try:
        pwd.getpwnam("postgres")
    except KeyError:
        raise AssertionError("running as root needs the `postgres` user of Debian's package: "
                             f"install it with `{INSTALL}`") from None
    runuser = shutil.which("runuser")
    if runuser is None:
        raise AssertionError("runuser (util-linux) is needed to run PostgreSQL as root")
    return [runuser, "-u", "postgres", "--"]


@contextmanager
def postgres_server() -> Iterator[PostgresServer]:
    """Start a throw-away PostgreSQL cluster; stop it and delete its files on exit."""
    bin_dir = pg_binaries()
    run_as = _run_as()
    root = Path(tempfile.mkdtemp(prefix="surfplan-pg-"))
    if run_as:
        shutil.chown(root, "postgres", "postgres")
    data = root / "data"
    port = free_port()
    log = root / "server.log"

    def run(*args: str, timeout: float = 120.0) -> None:
        done = subprocess.run([*run_as, *args], capture_output=True, text=True,
                              timeout=timeout, check=False)
        if done.returncode != 0:
            raise AssertionError(f"{args[0]} failed ({done.returncode}): "
                                 f"{done.stdout}{done.stderr}")

    try:
        run(str(bin_dir / "initdb"), "-D", str(data), "-U", _USER, "-A", "trust",
            "-E", "UTF8", "--no-sync", "--locale=C")
        options = (f"-c listen_addresses=127.0.0.1 -c port={port} "
                   f"-c unix_socket_directories={root} -c fsync=off "
                   "-c max_connections=100 -c shared_buffers=32MB")
        run(str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", options,
            "-w", "-t", "60", "start")
        server = PostgresServer(root, port, run_as)
        _wait_ready(server)
        yield server
    finally:
        if (data / "postmaster.pid").exists():
            subprocess.run([*run_as, str(bin_dir / "pg_ctl"), "-D", str(data), "-m",
                            "immediate", "-w", "stop"], capture_output=True, timeout=60,
                           check=False)
        shutil.rmtree(root, ignore_errors=True)


def _wait_ready(server: PostgresServer, timeout_s: float = 30.0) -> None:
    import psycopg

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with psycopg.connect(server.admin_url, connect_timeout=2):
                return
        except psycopg.OperationalError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresServer]:
    """A PostgreSQL server for the whole test session (each xdist worker its own)."""
    with postgres_server() as server:
        yield server


@pytest.fixture
def postgres_url(postgres: PostgresServer) -> str:
    """A fresh, empty database on the session's PostgreSQL server."""
    return postgres.new_database()
