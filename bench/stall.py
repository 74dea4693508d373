"""How long big but valid bodies hold up ``/healthz`` on a real ``surfplan serve``.

Run ``python bench/stall.py [--sizes 1000,2000] [--warm]`` from the repository root.
It starts ``surfplan serve`` on a free 127.0.0.1 port with a temporary data directory
and, while a thread polls ``/healthz`` every 50 ms (each poll timed from send to
answer), sends in turn

- ``map NxN``: one ``POST /v1/maps`` of an N x N JSON heightmap per ``--sizes`` entry
  (a fresh map each time, so it is parsed, validated, meshed and stored),
- ``plan 100x2000``: a plan at the counting limits (100 robots, 2,000 targets) on a
  65 x 65 map with a 1 s time limit (its 503 or 200 does not matter here: the body's
  parsing and validation do),
- ``matrix 500x500``: a matrix at the 250,000-cell limit, as a job (202: the body is
  parsed and validated, then the job is deleted).

For each it prints the body size, the answer's status and time, and the worst and
99th-percentile ``/healthz`` latency during the request.  The first map also starts
the solver process the big uploads are read in; ``--warm`` sends one 400 x 400 map
first, so its start is not in the figures.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).parent))
from load import free_point, start_server, terrain

POLL_S = 0.05


def heightmap(size: int, seed: int) -> bytes:
    x = np.arange(size) * 0.5
    z = (np.sin(x[None, :] / 7 + seed) * np.cos(x[:, None] / 9) * 5 + 0.01 * x[:, None])
    return orjson.dumps({"name": f"stall-{size}-{seed}",
                         "heightmap": {"z": z.round(4), "spacing": 0.5}},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def watch(url: str, fn: Callable[[], httpx.Response]) -> tuple[httpx.Response, float,
                                                                  list[float]]:
    stop = threading.Event()
    gaps: list[float] = []

    def poll() -> None:
        with httpx.Client(timeout=60) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                c.get(f"{url}/healthz").raise_for_status()
                gaps.append(time.perf_counter() - t0)
                time.sleep(POLL_S)

    probe = threading.Thread(target=poll)
    probe.start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    try:
        answer = fn()
    finally:
        took = time.perf_counter() - t0
        stop.set()
        probe.join()
    return answer, took, gaps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,2000", help="heightmap sizes (N of N x N)")
    parser.add_argument("--warm", action="store_true",
                        help="send a 400 x 400 map first (starts the solver process)")
    parser.add_argument("--workers", type=int, default=2, help="server worker threads")
    args = parser.parse_args()
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, check=False).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="surfplan-stall-") as tmp:
        proc, url = start_server(Path(tmp) / "data", Path(tmp) / "server.log", args.workers)
        try:
            print(f"# /healthz latency (polled every {POLL_S * 1000:.0f} ms) while big valid "
                  f"bodies arrive; git {rev}, cpus {os.cpu_count()}, server workers "
                  f"{args.workers}, load {os.getloadavg()[0]:.1f}")
            print(f"{'request':<16}{'body MB':>9}{'status':>8}{'took s':>8}"
                  f"{'healthz worst ms':>18}{'p99 ms':>8}{'polls':>7}")
            cases: list[tuple[str, str, bytes]] = []
            if args.warm:
                cases.append(("map 400x400", "/v1/maps", heightmap(400, 99)))
            for k, size in enumerate(int(s) for s in args.sizes.split(",")):
                cases.append((f"map {size}x{size}", "/v1/maps", heightmap(size, k)))
            with httpx.Client(base_url=url, timeout=300) as c:
                mid = c.post("/v1/maps", json=terrain()).json()["map_id"]
            rng = random.Random(0)
            plan = {"map_id": mid, "time_limit_ms": 1000,
                    "robots": [{"id": f"r{i}", "start": free_point(rng)} for i in range(100)],
                    "targets": [{"id": f"t{j}", "location": free_point(rng)}
                                for j in range(2000)]}
            cases.append(("plan 100x2000", "/v1/plan", orjson.dumps(plan)))
            matrix = {"kind": "matrix", "request": {
                "map_id": mid, "sources": [free_point(rng) for _ in range(500)]}}
            cases.append(("matrix 500x500", "/v1/jobs", orjson.dumps(matrix)))
            for name, path, body in cases:
                def send(path: str = path, body: bytes = body) -> httpx.Response:
                    return httpx.post(url + path, content=body, timeout=600,
                                      headers={"content-type": "application/json"})

                answer, took, gaps = watch(url, send)
                if path == "/v1/jobs" and answer.status_code == 202:
                    httpx.delete(f"{url}/v1/jobs/{answer.json()['job_id']}", timeout=30)
                ms = np.array(gaps) * 1000
                print(f"{name:<16}{len(body) / 1e6:>9.1f}{answer.status_code:>8}{took:>8.2f}"
                      f"{ms.max():>18.0f}{np.percentile(ms, 99):>8.0f}{len(ms):>7}",
                      flush=True)
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
