"""Benchmark of matrices on a Dask cluster against the embedded engine.

Run ``python bench/cluster.py`` from the repository root (options: ``--points 60
--effort exact|fast --map dem|grid --workers 2 --seed 0 --out bench/results/cluster.txt``).
Progress goes to stderr; the report to stdout and to ``--out``.  ``--plan`` (with
``--robots 10 --targets 100 --time-limit-ms 10000``) measures a fleet plan instead:
the same request through an embedded app and a clustered one on one store (the
clustered plan's exact pairs on the workers), its wall time, phases, total distance
and its legs against the exact distances; it writes ``bench/results/cluster-plan.txt``.

On one map (``dem``: the real DEM that matplotlib ships, ``jacksboro_fault_dem.npz``,
344 x 403 integer heights, spacing 74.4 x 92.6 m; ``grid``: a 129 x 129 hills grid for
quick runs), with ``--points`` seeded random points, it measures

- ``embedded``: :meth:`planner.geodesic.SurfaceSolver.matrix` in this process, as the
  service computes it without a cluster (its threads on every usable core);
- ``cluster``: the same matrix through :class:`service.cluster.client.Cluster` on a
  ``LocalCluster`` of ``--workers`` worker processes with one thread each (TCP on
  127.0.0.1), the map read from a store by each worker and prepared there first (the
  preparation is reported, not counted in the matrix time);
- the answers are compared bit for bit;
- each task's compute time on its worker (Dask's task stream), their sum, the longest
  (the critical path: tasks are independent, so no schedule beats the longest task
  plus the fixed cost of a matrix) and the fixed cost (wall time minus the span of
  the tasks);
- a **projection** of the wall time of a 500-point matrix on a 1M-vertex map
  (1025 x 1025 grid) with 8, 32 and 128 workers: per-pair cost modelled as
  proportional to the squared pair length in cells (an exact search covers about
  the ellipse round its pair), calibrated on this run's tasks; spread over the
  workers with this run's scheduling efficiency; plus the fixed cost and one map
  preparation per worker (in parallel, so once).  It is a model, not a measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

DEM_SPACING = (74.4, 92.6)
PROJECTED_POINTS = 500
PROJECTED_SIDE = 1025  # vertices per side of the 1M-vertex grid
PROJECTED_WORKERS = (8, 32, 128)
FIRST_ROUTE_1M_S = 45.0  # preparation of a 1M-vertex map (issue 11 measured 39-50 s)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def dem_heights() -> tuple[NDArray[np.float64], tuple[float, float]]:
    from matplotlib import cbook

    data = cbook.get_sample_data("jacksboro_fault_dem.npz")
    return np.asarray(data["elevation"], dtype=np.float64), DEM_SPACING


def grid_heights(n: int = 129) -> tuple[NDArray[np.float64], tuple[float, float]]:
    u = np.linspace(0.0, 6.0, n)
    x, y = np.meshgrid(u, u)
    z = 3.0 * np.sin(x) * np.cos(0.7 * y) + 0.5 * x
    return np.round(z, 4), (1.0, 1.0)


def store_map(data_dir: Path, z: NDArray[np.float64], spacing: tuple[float, float]) -> str:
    from service.core.settings import Settings
    from service.store.maps import MapStore
    from service.usecases.maps import create_map

    store = MapStore(data_dir)
    store.open()
    body = json.dumps({"name": "bench", "heightmap": {"z": z.tolist(),
                                                       "spacing": list(spacing)}}).encode()
    meta, _ = create_map(store, Settings(data_dir=data_dir), body)
    return meta.map_id


def random_points(solver: Any, n: int, shape: tuple[int, int], spacing: tuple[float, float],
                  seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    width = (shape[1] - 1) * spacing[0]
    height = (shape[0] - 1) * spacing[1]
    out: list[NDArray[np.float64]] = []
    while len(out) < n:
        xy = rng.uniform([0.0, 0.0], [width, height], (4 * n, 2))
        located, status = solver.classify(xy)
        out.extend(np.asarray(located)[i] for i, s in enumerate(status) if s == "ok")
    return np.asarray(out[:n], dtype=np.float64)


def task_records(stream: list[dict[str, Any]]) -> list[tuple[str, float, float, str]]:
    """``(key, start, stop, worker)`` of each matrix task's compute step."""
    out = []
    for rec in stream:
        if "matrix_block" not in str(rec.get("key")):
            continue
        for ss in rec.get("startstops", ()):
            if ss.get("action") == "compute":
                out.append((str(rec["key"]), float(ss["start"]), float(ss["stop"]),
                            str(rec.get("worker"))))
    return out


def _warm_workers(client: Any, data_dir: str, map_id: str, pts: NDArray[np.float64],
                  effort: str) -> None:
    """A 2-point matrix task on each worker: the map prepared, the kernels loaded and the
    task thread's scratch allocated there, as on a worker that has served a request."""
    from service.cluster.worker import matrix_block

    futures = [client.submit(matrix_block, data_dir, map_id, pts[:2], pts[:2], "extended",
                             effort, None, workers=[address], pure=False)
               for address in client.scheduler_info(n_workers=-1)["workers"]]
    client.gather(futures)


def plan_rows(args: argparse.Namespace) -> list[str]:
    """``--plan``: one plan of ``--robots`` x ``--targets`` on the map, through an
    embedded app and a clustered one (its exact pairs on the workers), on one store."""
    from fastapi.testclient import TestClient
    from local_cluster import local_cluster

    from service.app import create_app
    from service.cluster.worker import worker_stats
    from service.compute.solvers import SolverCache
    from service.core.metrics import Metrics
    from service.core.settings import Settings
    from service.store.maps import MapStore

    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    z, spacing = dem_heights() if args.map == "dem" else grid_heights()
    with tempfile.TemporaryDirectory() as tmp, local_cluster(args.workers) as (cluster, client):
        data = Path(tmp) / "data"
        map_id = store_map(data, z, spacing)
        solver = SolverCache(MapStore(data), 1, Metrics()).get(map_id)
        pts = random_points(solver, args.robots + args.targets, z.shape, spacing, args.seed)
        where = {f"r{i}": pts[i].tolist() for i in range(args.robots)}
        where |= {f"t{k}": p.tolist() for k, p in enumerate(pts[args.robots:])}
        body = {"map_id": map_id, "time_limit_ms": args.time_limit_ms, "geometry": False,
                "robots": [{"id": f"r{i}", "start": pts[i, :2].tolist()}
                           for i in range(args.robots)],
                "targets": [{"id": f"t{k}", "location": p[:2].tolist()}
                            for k, p in enumerate(pts[args.robots:])]}
        warm = {**body, "targets": body["targets"][:12]}  # both prepare the map first
        stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
        say(f"surfplan cluster plan benchmark ({stamp})")
        say(f"host: {platform.machine()}, {os.cpu_count()} cpus; load average at start "
            f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} (a shared machine)")
        say(f"map: {args.map} {z.shape[0]}x{z.shape[1]} ({z.size} vertices); {args.robots} "
            f"robots x {args.targets} targets (seed {args.seed}), time_limit_ms "
            f"{args.time_limit_ms}, objective total_distance, geometry false")
        say("mode       status  wall s   matrix ms   solve ms   legs ms   total distance   "
            "makespan   worst leg vs exact   pairs on workers")
        store = str(data.resolve())
        for mode in ("embedded", "cluster"):
            extra = {} if mode == "embedded" else {"dask_scheduler": cluster.scheduler_address,
                                                   "dask_min_cells": 1}
            app = create_app(Settings(data_dir=data, workers=2, **extra))
            with TestClient(app) as c:
                assert c.post("/v1/plan", json=warm).status_code == 200
                before = sum(s.get(store, {}).get("pairs", 0.0)
                             for s in client.run(worker_stats).values())
                t0 = time.perf_counter()
                r = c.post("/v1/plan", json=body)
                wall = time.perf_counter() - t0
            pairs = sum(s.get(store, {}).get("pairs", 0.0)
                        for s in client.run(worker_stats).values()) - before
            answer = r.json()
            legs = [leg for route in answer.get("routes", []) for leg in route["legs"]]
            worst = 0.0
            if legs:
                exact = solver.pair_distances(np.array([where[leg["from"]] for leg in legs]),
                                              np.array([where[leg["to"]] for leg in legs]))
                got = np.array([leg["distance"] for leg in legs])
                worst = float(np.max(np.abs(got - exact) / np.maximum(exact, 1e-300)))
            summary = answer.get("summary", {})
            t = summary.get("timings_ms", {})
            say(f"{mode:9s}  {r.status_code:6d}  {wall:6.2f}   {t.get('matrix', 0):9.0f}   "
                f"{t.get('solve', 0):8.0f}   {t.get('geometry', 0):7.0f}   "
                f"{summary.get('total_distance', float('nan')):14.1f}   "
                f"{summary.get('makespan', float('nan')):8.1f}   {worst:18.1e}   {pairs:16.0f}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=60)
    parser.add_argument("--effort", choices=("exact", "fast"), default="exact")
    parser.add_argument("--map", choices=("dem", "grid"), default="dem")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None,
                        help="default bench/results/cluster.txt (cluster-plan.txt with --plan)")
    parser.add_argument("--plan", action="store_true",
                        help="a plan embedded and on the cluster instead of the matrix")
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--targets", type=int, default=100)
    parser.add_argument("--time-limit-ms", type=int, default=10_000)
    args = parser.parse_args()
    results = ROOT / "bench" / "results"
    if args.plan:
        out = args.out or results / "cluster-plan.txt"
        plan_lines = plan_rows(args)
        command = " ".join(["python", "bench/cluster.py", *sys.argv[1:]])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(f"$ {command}\n" + "\n".join(plan_lines) + "\n")
        log(f"wrote {out}")
        return
    args.out = args.out or results / "cluster.txt"

    from distributed import get_task_stream
    from local_cluster import local_cluster

    from planner.warmup import warmup
    from service.cluster.client import Cluster
    from service.compute.solvers import SolverCache
    from service.core.metrics import Metrics
    from service.store.maps import MapStore

    warmup()
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    z, spacing = dem_heights() if args.map == "dem" else grid_heights()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        log(f"storing the {args.map} map {z.shape[0]}x{z.shape[1]}")
        map_id = store_map(data, z, spacing)
        t0 = time.perf_counter()
        solver = SolverCache(MapStore(data), 1, Metrics()).get(map_id)
        prep_local = time.perf_counter() - t0
        pts = random_points(solver, args.points, z.shape, spacing, args.seed)
        n_pairs = args.points * (args.points - 1) // 2
        say(f"surfplan cluster benchmark ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
        usable = len(os.sched_getaffinity(0))
        say(f"host: {platform.machine()}, {os.cpu_count()} cpus, usable {usable}"
            f"; load average at start {' '.join(f'{v:.1f}' for v in os.getloadavg())}"
            " (a shared machine: other work ran beside this one)")
        say(f"map: {args.map} {z.shape[0]}x{z.shape[1]} ({z.size} vertices), spacing "
            f"{spacing[0]} x {spacing[1]}; {args.points} seeded points (seed {args.seed}), "
            f"{n_pairs} distinct pairs, effort {args.effort}, method extended")
        say(f"embedded solver preparation {prep_local:.2f} s; solver threads {solver.threads}")
        say("")

        solver.matrix(pts[:2], effort=args.effort)  # warm, as the workers will be
        log(f"embedded {args.points}-point {args.effort} matrix")
        t0 = time.perf_counter()
        c0 = time.process_time()
        embedded = solver.matrix(pts, effort=args.effort)
        t_embedded = time.perf_counter() - t0
        cpu_embedded = time.process_time() - c0
        say(f"embedded: {t_embedded:8.2f} s wall, {cpu_embedded:8.2f} s CPU "
            f"({solver.threads} threads)")

        with local_cluster(args.workers) as (cluster, client):
            remote = Cluster(cluster.scheduler_address, data, min_cells=1)
            remote.connect()
            log("preparing the map on every worker")
            t0 = time.perf_counter()
            _warm_workers(client, str(data.resolve()), map_id, pts, args.effort)
            prep_workers = time.perf_counter() - t0
            log(f"cluster {args.points}-point {args.effort} matrix")
            cpu0 = client.run(time.process_time)
            with get_task_stream(client=client) as stream:
                t0 = time.perf_counter()
                clustered = remote.matrix(map_id, pts, effort=args.effort)
                t_cluster = time.perf_counter() - t0
            cpu1 = client.run(time.process_time)
            cpu_cluster = sum(cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0)
            records = task_records(stream.data)
            remote.close()

    same = np.array_equal(embedded, clustered)
    overhead = t_cluster / t_embedded - 1.0
    durations = np.array([stop - start for _, start, stop, _ in records])
    span = (max(r[2] for r in records) - min(r[1] for r in records)) if records else 0.0
    fixed = t_cluster - span
    busy = float(durations.sum())
    efficiency = busy / (args.workers * span) if span > 0 else 0.0
    say(f"cluster:  {t_cluster:8.2f} s wall on {args.workers} workers x 1 thread "
        f"({len(records)} tasks); overhead vs embedded {100 * overhead:+.1f} % "
        f"(target at most +10 %)")
    say(f"          {cpu_cluster:8.2f} s CPU in the worker processes "
        f"({100 * (cpu_cluster / cpu_embedded - 1):+.1f} % vs embedded CPU)")
    finite = np.isfinite(embedded) & (embedded > 0)
    worst = float(np.max(np.abs(clustered - embedded)[finite] / embedded[finite],
                         initial=0.0))
    say(f"answers identical bit for bit: {same}; largest relative difference {worst:.1e} "
        "(a block may answer a source by pairs where the whole matrix used one propagation)")
    say(f"map preparation and a 2-point task on each worker (in parallel): {prep_workers:.2f} s")
    say("")
    say("tasks (compute time on the worker, s), dearest estimate first:")
    say(f"  n {len(durations)}, sum {busy:.2f}, mean {durations.mean():.2f}, "
        f"min {durations.min():.2f}, max {durations.max():.2f}")
    say(f"  critical path (longest task): {durations.max():.2f} s; span of the tasks "
        f"{span:.2f} s; fixed cost of the matrix (split, submit, gather) {fixed:.3f} s")
    say(f"  scheduling efficiency: busy / (workers x span) = {efficiency:.3f}")

    # calibrate the per-pair cost model on this run: CPU seconds (robust on a shared
    # machine, where a task's wall time includes waiting for a core)
    cell = float(np.mean(spacing))
    length2 = np.sum((pts[:, None, :] - pts[None, :, :]) ** 2, axis=2) / cell**2
    model = float(np.triu(length2, 1).sum())  # squared lengths in cells, every pair once
    per_unit = cpu_cluster / model
    say(f"  cost model: {per_unit * 1e6:.3f} us of CPU per squared cell of pair length "
        f"(mean pair {np.sqrt(model / n_pairs):.0f} cells long; from wall task times "
        f"{busy / model * 1e6:.3f} us)")
    say("")

    # projection: 500 random points on a 1025 x 1025 grid, pairs once each
    pairs_1m = PROJECTED_POINTS * (PROJECTED_POINTS - 1) // 2
    side = PROJECTED_SIDE - 1
    mean_len2 = side**2 / 3.0  # E|p - q|^2 of uniform points in a square of side cells
    work = pairs_1m * mean_len2 * per_unit
    longest_share = float(durations.max() / busy) if busy > 0 else 1.0
    say(f"PROJECTION (a model, not a measurement): {PROJECTED_POINTS}-point "
        f"{args.effort} matrix on a {PROJECTED_SIDE}x{PROJECTED_SIDE} grid "
        f"({PROJECTED_SIDE**2} vertices), {pairs_1m} pairs, mean pair "
        f"{np.sqrt(mean_len2):.0f} cells long")
    say(f"  total work {work / 3600:.1f} CPU hours at this run's CPU cost per squared cell; "
        f"4 tasks per worker thread; scheduling efficiency {efficiency:.2f}; + fixed cost "
        f"{fixed:.2f} s; + one map preparation ({FIRST_ROUTE_1M_S:.0f} s, issue 11's "
        "first-route figure) per worker, in parallel")
    say("  workers   wall (matrix)   wall (with preparation)   critical path (longest task)")
    for n in PROJECTED_WORKERS:
        tasks = 4 * n
        # the longest task keeps this run's share of the work relative to a mean task
        longest = work / tasks * (longest_share * len(durations))
        wall = max(work / (n * max(efficiency, 1e-9)), longest) + fixed
        say(f"  {n:7d}   {wall / 60:9.1f} min   {(wall + FIRST_ROUTE_1M_S) / 60:15.1f} min"
            f"          {longest / 60:6.1f} min")
    say(f"  embedded on this host ({solver.threads} threads): "
        f"{work / (solver.threads * 3600):.1f} h")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python", "bench/cluster.py", *sys.argv[1:]])
    args.out.write_text(f"$ {command}\n" + "\n".join(lines) + "\n")
    log(f"wrote {args.out}")


if __name__ == "__main__":
    main()
