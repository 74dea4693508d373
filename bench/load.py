"""Load benchmark of the HTTP service: a real ``surfplan serve`` on loopback.

Run ``python bench/load.py`` from the repository root.  It starts the console script
on a free 127.0.0.1 port with a temporary data directory, uploads a 65x65 heightmap
(spacing 1, one obstacle), warms the solver cache, then for each request kind

- ``route``: one extended path between two seeded points,
- ``matrix``: a 10x10 extended distance matrix,
- ``plan``: 3 robots x 10 targets, total distance, time limit 3 s,

and each concurrency level (1, 4, 8 clients, one thread and keep-alive connection
each) sends requests until ``--requests`` are done or ``--seconds`` have passed, and
prints throughput (completed requests per second of wall time), p50/p99 latency and
the count of non-200 answers.  The server is stopped at the end.

``python bench/load.py --jobs [N]`` runs ``bench/load_jobs.py`` instead (two replicas,
``N`` plan jobs, one replica killed mid-run; its other options pass through).
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

SIZE = 65
LEVELS = (1, 4, 8)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def terrain() -> dict[str, Any]:
    x = np.arange(SIZE, dtype=float)
    z = 1.5 * np.sin(x[None, :] / 7.0) * np.cos(x[:, None] / 9.0) + 0.02 * x[None, :]
    return {"name": "bench-65", "heightmap": {"z": np.round(z, 6).tolist(), "spacing": 1.0},
            "obstacles": [{"id": "rock", "polygon": [[28, 28], [36, 28], [36, 36], [28, 36]]}]}


def free_point(rng: random.Random) -> list[float]:
    while True:
        p = [rng.uniform(1, SIZE - 2), rng.uniform(1, SIZE - 2)]
        if not (27 <= p[0] <= 37 and 27 <= p[1] <= 37):
            return [round(p[0], 3), round(p[1], 3)]


def start_server(data_dir: Path, log: Path, workers: int) -> tuple[subprocess.Popen[bytes], str]:
    exe = Path(sys.executable).parent / "surfplan"
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
    env["SURFPLAN_LOG_LEVEL"] = "warning"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [str(exe) if exe.exists() else "surfplan", "serve", "--host", "127.0.0.1",
             "--port", str(port), "--data-dir", str(data_dir), "--workers", str(workers)],
            stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"server exited:\n{log.read_text()}")
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"server did not come up:\n{log.read_text()}")


def make_request(kind: str, mid: str, rng: random.Random) -> tuple[str, dict[str, Any]]:
    if kind == "route":
        return f"/v1/maps/{mid}/route", {"from": free_point(rng), "to": free_point(rng)}
    if kind == "matrix":
        return f"/v1/maps/{mid}/matrix", {"sources": [free_point(rng) for _ in range(10)]}
    return "/v1/plan", {
        "map_id": mid, "time_limit_ms": 3000, "geometry": True,
        "robots": [{"id": f"r{i}", "start": free_point(rng)} for i in range(3)],
        "targets": [{"id": f"t{j}", "location": free_point(rng)} for j in range(10)]}


def run_level(url: str, kind: str, mid: str, clients: int, max_requests: int,
              max_seconds: float) -> dict[str, float]:
    lock = threading.Lock()
    latencies: list[float] = []
    errors = [0]
    issued = [0]
    stop_at = time.monotonic() + max_seconds

    def worker(seed: int) -> None:
        rng = random.Random(seed)
        with httpx.Client(base_url=url, timeout=max_seconds + 60) as c:
            while time.monotonic() < stop_at:
                with lock:
                    if issued[0] >= max_requests:
                        return
                    issued[0] += 1
                path, body = make_request(kind, mid, rng)
                t0 = time.perf_counter()
                try:
                    ok = c.post(path, json=body).status_code == 200
                except httpx.HTTPError:
                    ok = False
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    if not ok:
                        errors[0] += 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(1000 * clients + i,))
               for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = np.array(latencies) * 1000.0
    return {"n": len(latencies), "errors": errors[0], "wall": wall,
            "rps": len(latencies) / wall if wall > 0 else 0.0,
            "p50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "p99": float(np.percentile(lat, 99)) if len(lat) else float("nan")}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a == "--jobs" or a.startswith("--jobs=") for a in argv):
        from load_jobs import main as jobs_main

        return jobs_main(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0, help="time bound per level")
    parser.add_argument("--requests", type=int, default=200, help="request bound per level")
    parser.add_argument("--workers", type=int, default=4, help="server worker threads")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="surfplan-load-") as tmp:
        proc, url = start_server(Path(tmp) / "data", Path(tmp) / "server.log", args.workers)
        try:
            with httpx.Client(base_url=url, timeout=120) as c:
                r = c.post("/v1/maps", json=terrain())
                r.raise_for_status()
                meta = r.json()
                mid = meta["map_id"]
                rng = random.Random(0)
                for kind in ("route", "matrix", "plan"):  # warm solver cache and kernels
                    path, body = make_request(kind, mid, rng)
                    warm = c.post(path, json=body)
                    if warm.status_code != 200:
                        print(f"warm-up {kind}: {warm.status_code} {warm.text[:200]}",
                              file=sys.stderr)
            print(f"surfplan load benchmark: map {SIZE}x{SIZE} ({meta['vertices']} vertices, "
                  f"{meta['faces']} faces), server workers={args.workers}, "
                  f"cpus={os.cpu_count()}, per level <= {args.requests} requests "
                  f"or {args.seconds:g} s (in-flight requests finish after it)")
            print("host load average at start (1/5/15 min): "
                  + " ".join(f"{v:.1f}" for v in os.getloadavg()))
            print("matrix: 10x10 points; plan: 3 robots x 10 targets, time_limit_ms=3000")
            print()
            header = (f"{'kind':<8}{'clients':>8}{'requests':>10}{'errors':>8}{'wall s':>9}"
                      f"{'req/s':>9}{'p50 ms':>10}{'p99 ms':>10}")
            print(header)
            print("-" * len(header))
            for kind in ("route", "matrix", "plan"):
                for clients in LEVELS:
                    s = run_level(url, kind, mid, clients, args.requests, args.seconds)
                    print(f"{kind:<8}{clients:>8}{s['n']:>10}{s['errors']:>8}{s['wall']:>9.2f}"
                          f"{s['rps']:>9.2f}{s['p50']:>10.1f}{s['p99']:>10.1f}", flush=True)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
