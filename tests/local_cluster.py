"""A real Dask ``LocalCluster`` for the scale-out tests: a scheduler and two worker
processes with one thread each, over TCP on 127.0.0.1 (the root ``conftest.py`` puts
this folder on ``sys.path``)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["kill_worker", "local_cluster", "worker_pids"]


@contextmanager
def local_cluster(n_workers: int = 2, scheduler_port: int = 0,
                  bind_timeout_s: float = 60.0) -> Iterator[Any]:
    """``(cluster, client)`` of a fresh LocalCluster, closed on exit.

    A fixed ``scheduler_port`` (a scheduler started again where one just stopped) may
    still be held for a moment by the closing scheduler: the start is retried until
    the port is free, for up to ``bind_timeout_s``."""
    from distributed import Client, LocalCluster

    deadline = time.monotonic() + bind_timeout_s
    while True:
        try:
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", scheduler_port=scheduler_port,
                                   dashboard_address=None, protocol="tcp://", silence_logs=40)
            break
        except (OSError, RuntimeError) as exc:  # RuntimeError: "Cluster failed to start"
            in_use = isinstance(exc, OSError) or isinstance(exc.__cause__, OSError)
            if not scheduler_port or not in_use or time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    client = Client(cluster, set_as_default=False)
    try:
        client.wait_for_workers(n_workers, timeout=60)
        yield cluster, client
    finally:
        client.close()
        cluster.close()


def worker_pids(client: Any) -> dict[str, int]:
    """Address -> pid of each worker process."""
    pids: dict[str, int] = client.run(os.getpid)
    return pids


def kill_worker(client: Any, address: str, pid: int, *, timeout_s: float = 60.0) -> None:
    """SIGKILL one worker process and wait until the scheduler has dropped it."""
    os.kill(pid, 9)
    deadline = time.monotonic() + timeout_s
    while address in client.scheduler_info(n_workers=-1)["workers"]:
        if time.monotonic() > deadline:
            raise AssertionError(f"the scheduler still lists the killed worker {address}")
        time.sleep(0.05)
