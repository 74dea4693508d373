"""Jobs on two replicas, one of them killed mid-run: throughput, latency, nothing lost.

Run ``python bench/load_jobs.py`` from the repository root (``python bench/load.py
--jobs`` runs the same).  It starts two ``surfplan serve`` replicas on one temporary
data directory (their jobs in its SQLite file, or in PostgreSQL with
``--database-url``), uploads the 65x65 heightmap of ``bench/load.py``, then submits
``--jobs`` plan jobs (3 robots x 10 targets, time limit 1 s) round-robin to the two
replicas from ``--clients`` threads, each following its jobs to the end through the
*other* replica.  Once a third of the jobs are submitted, replica A is killed with
SIGKILL and restarted on the same directory: the jobs it was running are run again
after their leases expire (``SURFPLAN_JOB_LEASE_S``, 3 s here), the ones it queued
are claimed by B.  Clients whose replica is down use the other one.

Printed: jobs/s (finished jobs per second of wall time), p50/p99 of submit-to-finish
latency, how many ended ``done``/``failed``/other, and how many were lost (accepted
with 202, then never seen finished; the run fails when that is not 0).
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from load import free_point, free_port, terrain

LEASE_S = 3


class Replica:
    """One ``surfplan serve`` on the shared data directory."""

    def __init__(self, name: str, data_dir: Path, log_dir: Path, workers: int,
                 database_url: str | None) -> None:
        self.name = name
        self.data_dir = data_dir
        self.log_dir = log_dir
        self.workers = workers
        self.database_url = database_url
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""
        self.up = threading.Event()

    def start(self) -> None:
        exe = Path(sys.executable).parent / "surfplan"
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        env["SURFPLAN_JOB_LEASE_S"] = str(LEASE_S)
        if self.database_url:
            env["SURFPLAN_DATABASE_URL"] = self.database_url
        with open(self.log_dir / f"{self.name}.log", "ab") as log:
            self.proc = subprocess.Popen(
                [str(exe), "serve", "--host", "127.0.0.1", "--port", str(port), "--data-dir",
                 str(self.data_dir), "--workers", str(self.workers)],
                stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        # readyz waits for the path kernels: minutes when numba compiles them on a busy
        # machine (the first start after an install), seconds later
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            try:
                ready = httpx.get(f"{self.url}/readyz", timeout=1.0)
                if ready.status_code == 200:
                    self.up.set()
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise SystemExit(f"replica {self.name} did not come up")

    def kill(self) -> None:
        self.up.clear()
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)

    def stop(self) -> None:
        self.up.clear()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.kill()


def plan_body(mid: str, rng: random.Random) -> dict[str, Any]:
    return {"map_id": mid,
            "robots": [{"id": f"r{k}", "start": free_point(rng)} for k in range(3)],
            "targets": [{"id": f"t{k}", "location": free_point(rng)} for k in range(10)],
            "objective": "total_distance", "time_limit_ms": 1000, "geometry": False}


def request(replicas: list[Replica], first: int, method: str, path: str,
            **kwargs: Any) -> httpx.Response:
    """Send to replica ``first``, or to the other one while it is down."""
    deadline = time.monotonic() + 120
    k = first
    while True:
        replica = replicas[k % 2]
        if replica.up.is_set():
            try:
                return httpx.request(method, replica.url + path, timeout=120, **kwargs)
            except httpx.TransportError:
                pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"no replica answered {method} {path}")
        k += 1
        time.sleep(0.05)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, nargs="?", const=120, default=120,
                        help="plan jobs submitted")
    parser.add_argument("--clients", type=int, default=6, help="client threads")
    parser.add_argument("--workers", type=int, default=2, help="worker threads per replica")
    parser.add_argument("--database-url", default=None,
                        help="keep the jobs in this PostgreSQL database (default: SQLite)")
    args = parser.parse_args(argv)

    root = Path(tempfile.mkdtemp(prefix="surfplan-jobs-bench-"))
    data = root / "data"
    replicas = [Replica(name, data, root, args.workers, args.database_url)
                for name in ("a", "b")]
    threads = [threading.Thread(target=r.start) for r in replicas]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if not all(r.up.is_set() for r in replicas):
        for r in replicas:
            r.stop()
        raise SystemExit(f"a replica did not come up; logs in {root}")
    try:
        up = request(replicas, 0, "POST", "/v1/maps", json=terrain())
        mid = up.json()["map_id"]
        # warm both replicas' solvers
        for k in (0, 1):
            warm = request(replicas, k, "POST", "/v1/plan", json=plan_body(mid, random.Random(k)))
            assert warm.status_code == 200, warm.text
        latencies: list[float] = []
        statuses: Counter[str] = Counter()
        failures: Counter[str] = Counter()
        accepted: list[str] = []
        lock = threading.Lock()
        counter = iter(range(args.jobs))
        killed = threading.Event()

        def client(c: int) -> None:
            rng = random.Random(100 + c)
            for n in counter:
                if n == args.jobs // 3 and not killed.is_set():
                    killed.set()
                    replicas[0].kill()
                    threading.Thread(target=replicas[0].start, daemon=True).start()
                began = time.monotonic()
                made = request(replicas, n, "POST", "/v1/jobs",
                               json={"kind": "plan", "request": plan_body(mid, rng)})
                if made.status_code != 202:
                    with lock:
                        statuses[f"refused {made.status_code}"] += 1
                    continue
                job_id = made.json()["job_id"]
                with lock:
                    accepted.append(job_id)
                status = "lost"
                deadline = time.monotonic() + 180
                while time.monotonic() < deadline:
                    view = request(replicas, n + 1, "GET", f"/v1/jobs/{job_id}")
                    if view.status_code == 200 and view.json()["status"] not in (
                            "queued", "running"):
                        status = view.json()["status"]
                        error = view.json().get("error") or {}
                        if status == "failed":
                            with lock:
                                failures[f"{error.get('code')}: {error.get('message')}"] += 1
                        break
                    time.sleep(0.05)
                with lock:
                    statuses[status] += 1
                    if status == "done":
                        latencies.append(time.monotonic() - began)

        began = time.monotonic()
        workers = [threading.Thread(target=client, args=(c,)) for c in range(args.clients)]
        for t in workers:
            t.start()
        for t in workers:
            t.join()
        wall = time.monotonic() - began
        finished = sum(v for k, v in statuses.items() if k in ("done", "failed", "cancelled"))
        lat = np.array(latencies) * 1000.0
        backend = "PostgreSQL" if args.database_url else "SQLite"
        print(f"two replicas ({backend} job store, {args.workers} workers each, lease "
              f"{LEASE_S} s), {args.clients} clients, {args.jobs} plan jobs of 3 x 10, "
              f"replica A killed (SIGKILL) after {args.jobs // 3} submissions and restarted")
        print(f"jobs/s {finished / wall:.2f}  wall {wall:.1f} s  "
              f"p50 {np.percentile(lat, 50):.0f} ms  p99 {np.percentile(lat, 99):.0f} ms")
        print("ended: " + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items())))
        for why, count in failures.most_common():
            print(f"  failed {count}: {why}")
        lost = len(accepted) - finished
        print(f"accepted {len(accepted)}, lost {lost}")
        return 0 if lost == 0 else 1
    finally:
        for r in replicas:
            r.stop()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
