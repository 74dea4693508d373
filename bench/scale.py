"""Plans and matrices at the size of real maps, through a real ``surfplan serve``.

Run ``python bench/scale.py > bench/results/scale.txt`` from the repository root (it
needs the ``bench`` extra: matplotlib for the real DEM, potpourri3d for the heat
method).  Each part starts the console script on a free 127.0.0.1 port with a
temporary data directory and prints our figures beside what a user would use instead,
in one run:

- ``dem-plan``: the real DEM matplotlib ships (``jacksboro_fault_dem.npz``, 344 x 403
  integer heights, cells of 74.4 x 92.6 m, 138,632 vertices), 10 robots x 100 targets,
  both objectives, ``time_limit_ms`` 10000: our answer (status, wall time, every leg
  checked against an exact search of its own) beside a plan by the same fleet solver
  on the traditional Dijkstra matrix and one on heat-method distances (potpourri3d),
  both then measured on exact distances;
- ``grid-plan``: a 513 x 513 grid of seeded hills (263,169 vertices), 20 x 300, 30 s;
- ``deadline``: on that grid, 10 x 100 with a 3 s limit, then a short route;
- ``dem-matrix``: the 30-point exact matrix on the real DEM (and the heat method's 30
  solves for scale);
- ``big-map``: a 1025 x 1025 grid (1,050,625 vertices): upload, first route, a route
  after a restart, and the server's resident memory;
- ``max-map``: a 2000 x 2000 grid (4,000,000 vertices, the default limit of
  ``SURFPLAN_MAX_MAP_VERTICES``, 1 km wide), with the default solver cache, all in one
  server: upload, the first route (about 1 km), four later routes over about 1 km, a
  2 x 8 plan with ``time_limit_ms`` 10000, a 10 x 100 plan with 30000, and the
  server's peak resident memory over the whole run (``VmHWM``, and its child
  processes' peaks).

Points are seeded at random on the passable surface.  The machine is shared: compare
figures within one run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from numpy.typing import NDArray

from planner.fleet import Robot, Target, plan_fleet
from planner.geodesic import SurfaceSolver
from planner.terrain import terrain_from_heightmap


def _server_class() -> Any:
    """The tests' real-server helper, loaded from its file (``tests/`` is no package)."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "tests" / "server_process.py"
    spec = importlib.util.spec_from_file_location("server_process", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.Server


Server = _server_class()

PARTS = ("dem-plan", "grid-plan", "deadline", "dem-matrix", "big-map", "max-map")
DEM_SPACING = (74.4, 92.6)


def dem_heights() -> NDArray[np.float64]:
    from matplotlib import cbook

    with np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)) as data:
        return np.asarray(data["elevation"], dtype=np.float64)


def hills(n: int, seed: int = 0) -> NDArray[np.float64]:
    """Seeded smooth hills with noise on an n x n grid of spacing 1 (heights in metres)."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, n)
    gx, gy = np.meshgrid(x, x)
    z = 0.08 * n * np.sin(6.0 * gx) * np.cos(5.0 * gy) + 0.03 * n * np.cos(11.0 * gx + 3.0 * gy)
    return np.round(z + rng.normal(0.0, 0.05, (n, n)), 3)


def upload(client: httpx.Client, name: str, z: NDArray[np.float64],
           spacing: tuple[float, float] | float) -> tuple[str, float]:
    body = {"name": name, "heightmap": {"z": z.tolist(), "spacing": spacing}}
    began = time.perf_counter()
    r = client.post("/v1/maps", json=body, timeout=600.0)
    r.raise_for_status()
    return r.json()["map_id"], time.perf_counter() - began


def passable_points(solver: SurfaceSolver, count: int, seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    lo, hi = solver.terrain.vertices[:, :2].min(0), solver.terrain.vertices[:, :2].max(0)
    out: list[NDArray[np.float64]] = []
    while len(out) < count:
        xy = rng.uniform(lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo), (4 * count, 2))
        _, status = solver.classify(xy)
        out.extend(p for p, s in zip(xy, status, strict=True) if s == "ok")
    return np.round(np.array(out[:count]), 3)


def plan_body(map_id: str, points: NDArray[np.float64], robots: int, objective: str,
              limit_ms: int, method: str = "extended", geometry: bool = True) -> dict[str, Any]:
    return {"map_id": map_id, "objective": objective, "method": method,
            "time_limit_ms": limit_ms, "geometry": geometry,
            "robots": [{"id": f"r{i}", "start": points[i].tolist()} for i in range(robots)],
            "targets": [{"id": f"t{i}", "location": p.tolist()}
                        for i, p in enumerate(points[robots:])]}


def measured(solver: SurfaceSolver, routes: list[list[NDArray[np.float64]]]
             ) -> tuple[float, float]:
    """(total distance, makespan) of routes given as point lists, on exact distances."""
    a = [p for stops in routes for p in stops[:-1]]
    b = [p for stops in routes for p in stops[1:]]
    if not a:
        return 0.0, 0.0
    exact = solver.pair_distances(np.array(a), np.array(b))
    lengths, k = [], 0
    for stops in routes:
        n = max(len(stops) - 1, 0)
        lengths.append(float(exact[k:k + n].sum()))
        k += n
    return float(sum(lengths)), max(lengths)


def answer_routes(answer: dict[str, Any], where: dict[str, list[float]]
                  ) -> tuple[list[list[NDArray[np.float64]]], float]:
    """The answer's routes as point lists, and its worst reported leg against exact."""
    routes = []
    reported = []
    for route in answer["routes"]:
        names = [leg["from"] for leg in route["legs"]] + [route["legs"][-1]["to"]] \
            if route["legs"] else []
        routes.append([np.array(where[n]) for n in names])
        reported += [leg["distance"] for leg in route["legs"]]
    return routes, np.array(reported)


def anchor_plan(solver: SurfaceSolver, dist: NDArray[np.float64], points: NDArray[np.float64],
                robots: int, objective: str, limit_s: float) -> list[list[NDArray[np.float64]]]:
    """Our fleet solver (same call as the service's) on another distance matrix."""
    plan = plan_fleet(dist[:robots, robots:], dist[robots:, robots:], None,
                      [Robot(f"r{i}") for i in range(robots)],
                      [Target(f"t{i}") for i in range(len(points) - robots)],
                      objective=objective, time_limit_s=limit_s, workers=2)
    return [[points[r], *[points[robots + k] for k in route.target_indices]]
            for r, route in enumerate(plan.routes)]


def heat_matrix(solver: SurfaceSolver, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heat-method distances (potpourri3d) between the points' nearest vertices."""
    import potpourri3d as pp3d

    t = solver.topology
    heat = pp3d.MeshHeatMethodDistanceSolver(t.vertices, t.faces)
    located = solver.locate(points)
    nearest = np.array([int(np.argmin(np.linalg.norm(t.vertices - p, axis=1)))
                        for p in located])
    return np.stack([heat.compute_distance(int(v)) for v in nearest])[:, nearest]


def server(tmp: Path, **env: str) -> Server:
    s = Server(tmp / "data", tmp, workers=2, env=env)
    s.start(timeout_s=600.0)
    return s


def run_plans(label: str, z: NDArray[np.float64], spacing: Any, robots: int, targets: int,
              limit_ms: int, seed: int, anchors: bool = True) -> None:
    terrain = terrain_from_heightmap(z, spacing)
    solver = SurfaceSolver(terrain)
    points = passable_points(solver, robots + targets, seed)
    where = {f"r{i}": points[i].tolist() for i in range(robots)}
    where |= {f"t{i}": p.tolist() for i, p in enumerate(points[robots:])}
    matrices: dict[str, tuple[NDArray[np.float64], float]] = {}
    if anchors:
        for name, build in (("traditional Dijkstra", lambda: solver.matrix(
                points, method="dijkstra")), ("heat method", lambda: heat_matrix(solver, points))):
            began = time.perf_counter()
            matrices[name] = (build(), time.perf_counter() - began)
    with tempfile.TemporaryDirectory() as tmp_name:
        srv = server(Path(tmp_name))
        try:
            with httpx.Client(base_url=srv.url, timeout=600.0) as client:
                map_id, up = upload(client, label, z, spacing)
                client.post(f"/v1/maps/{map_id}/route", json={
                    "from": points[0].tolist(), "to": points[1].tolist()}).raise_for_status()
                print(f"\n## {label}: {robots} robots x {targets} targets, time_limit_ms "
                      f"{limit_ms} ({terrain.n_vertices:,} vertices; upload {up:.1f} s)")
                print("Ours through the service; the anchors are the same fleet solver, same "
                      "time limit, on another matrix (its time to build in brackets), every "
                      "plan measured on exact distances.\n")
                print("| objective | plan | status | wall s | total distance | makespan | "
                      "objective vs ours | legs | worst leg vs exact |")
                print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
                for objective in ("total_distance", "makespan"):
                    body = plan_body(map_id, points, robots, objective, limit_ms)
                    began = time.perf_counter()
                    r = client.post("/v1/plan", json=body)
                    wall = time.perf_counter() - began
                    if r.status_code != 200:
                        print(f"| {objective} | ours | {r.status_code} | {wall:.2f} | | | | | |")
                        continue
                    routes, reported = answer_routes(r.json(), where)
                    total, span = measured(solver, routes)
                    exact = solver.pair_distances(
                        np.array([p for s in routes for p in s[:-1]]),
                        np.array([p for s in routes for p in s[1:]]))
                    worst = float(np.max(np.abs(reported - exact) / np.maximum(exact, 1e-12)))
                    ours = total if objective == "total_distance" else span
                    print(f"| {objective} | ours | 200 | {wall:.2f} | {total:.1f} | {span:.1f} "
                          f"| 1.0000x | {len(reported)} | {worst:.1e} |")
                    for name, (dist, build_s) in matrices.items():
                        plan_routes = anchor_plan(solver, dist, points, robots, objective,
                                                  limit_ms / 1000.0)
                        total, span = measured(solver, plan_routes)
                        value = total if objective == "total_distance" else span
                        print(f"| {objective} | {name} matrix ({build_s:.1f} s) | | | "
                              f"{total:.1f} | {span:.1f} | {value / ours:.4f}x | | |")
        finally:
            srv.stop()


def run_deadline(seed: int) -> None:
    z = hills(513)
    solver = SurfaceSolver(terrain_from_heightmap(z, 1.0))
    points = passable_points(solver, 110, seed)
    with tempfile.TemporaryDirectory() as tmp_name:
        srv = server(Path(tmp_name))
        try:
            with httpx.Client(base_url=srv.url, timeout=600.0) as client:
                map_id, _ = upload(client, "hills-513", z, 1.0)
                client.post(f"/v1/maps/{map_id}/route", json={
                    "from": points[0].tolist(), "to": points[1].tolist()}).raise_for_status()
                print("\n## deadlines: 513 x 513, 10 x 100 plan with time_limit_ms 3000, "
                      "then a short route")
                print("| request | status | wall s | bound s |")
                print("| --- | --- | --- | --- |")
                began = time.perf_counter()
                r = client.post("/v1/plan", json=plan_body(map_id, points, 10, "total_distance",
                                                          3000))
                print(f"| plan 10 x 100, 3 s | {r.status_code} | "
                      f"{time.perf_counter() - began:.2f} | 3.8 |")
                began = time.perf_counter()
                r = client.post(f"/v1/maps/{map_id}/route", json={
                    "from": points[2].tolist(),
                    "to": (points[2] + np.array([9.0, 7.0])).tolist()})
                print(f"| short route after it | {r.status_code} | "
                      f"{time.perf_counter() - began:.2f} | 1.0 |")
        finally:
            srv.stop()


def run_dem_matrix(seed: int) -> None:
    import potpourri3d as pp3d

    z = dem_heights()
    solver = SurfaceSolver(terrain_from_heightmap(z, DEM_SPACING))
    points = passable_points(solver, 30, seed)
    with tempfile.TemporaryDirectory() as tmp_name:
        srv = server(Path(tmp_name), SURFPLAN_COMPUTE_TIMEOUT_S="600")
        try:
            with httpx.Client(base_url=srv.url, timeout=900.0) as client:
                map_id, _ = upload(client, "dem", z, DEM_SPACING)
                client.post(f"/v1/maps/{map_id}/route", json={
                    "from": points[0].tolist(), "to": points[1].tolist()}).raise_for_status()
                began = time.perf_counter()
                r = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": points.tolist()})
                wall = time.perf_counter() - began
        finally:
            srv.stop()
    t = solver.topology
    began = time.perf_counter()
    heat = pp3d.MeshHeatMethodDistanceSolver(t.vertices, t.faces)
    for v in range(30):
        heat.compute_distance(v * 97)
    heat_s = time.perf_counter() - began
    print("\n## real DEM, 30-point exact matrix (435 pairs)")
    print("| engine | status | wall s |")
    print("| --- | --- | --- |")
    print(f"| ours, exact | {r.status_code} | {wall:.1f} |")
    print(f"| heat method, 30 solves (not exact) | 200 | {heat_s:.1f} |")


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def run_big_map(seed: int, n: int = 1025) -> None:
    """Upload, first route, route after a restart and memory on an n x n grid (the
    issue's bounds are for 1025 x 1025; a 4M-vertex map must work)."""
    z = hills(n, seed)
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(0.1 * n, 0.9 * n, 2), rng.uniform(0.1 * n, 0.9 * n, 2)
    with tempfile.TemporaryDirectory() as tmp_name:
        srv = server(Path(tmp_name))
        try:
            assert srv.proc is not None
            idle = rss_mb(srv.proc.pid)
            with httpx.Client(base_url=srv.url, timeout=600.0) as client:
                map_id, up = upload(client, f"hills-{n}", z, 1.0)
                began = time.perf_counter()
                r1 = client.post(f"/v1/maps/{map_id}/route",
                                 json={"from": a.tolist(), "to": b.tolist()})
                first = time.perf_counter() - began
                resident = rss_mb(srv.proc.pid) - idle
                meta = client.get("/metrics").text
            srv.stop()
            srv.start(timeout_s=600.0)
            with httpx.Client(base_url=srv.url, timeout=600.0) as client:
                began = time.perf_counter()
                r2 = client.post(f"/v1/maps/{map_id}/route",
                                 json={"from": b.tolist(), "to": a.tolist()})
                restart = time.perf_counter() - began
        finally:
            srv.stop()
    per_vertex = [line for line in meta.splitlines()
                  if line.startswith("surfplan_solver_cache_bytes")]
    print(f"\n## {n} x {n} grid ({n * n:,} vertices)")
    print("| step | status | seconds | bound s |")
    print("| --- | --- | --- | --- |")
    limits = ("10", "5", "3") if n == 1025 else ("-", "-", "-")
    print(f"| upload (JSON heightmap) | 201 | {up:.1f} | {limits[0]} |")
    print(f"| first route after the upload | {r1.status_code} | {first:.1f} | {limits[1]} |")
    print(f"| first route after a restart | {r2.status_code} | {restart:.1f} | {limits[2]} |")
    print(f"\nserver resident memory after the first route: +{resident:.0f} MB over idle "
          f"({resident * 2**20 / (n * n):.0f} bytes per vertex); {' '.join(per_vertex)}")


def status_kb(pid: int, field: str) -> int:
    """A ``/proc/<pid>/status`` figure in kB (0 when the process is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class PeakMemory:
    """The peak resident memory of a process (the kernel's ``VmHWM``) and the largest
    sum of its children's peaks, polled from a thread (children come and go)."""

    def __init__(self, pid: int, interval_s: float = 0.2) -> None:
        import threading

        self.pid = pid
        self.children_kb = 0
        self._stop = threading.Event()
        self._interval = interval_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _children(self) -> list[int]:
        out: list[int] = []
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{self.pid}/task"):
                with open(f"/proc/{self.pid}/task/{task}/children") as f:
                    out += [int(c) for c in f.read().split()]
        return out

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            kids = sum(status_kb(c, "VmHWM") for c in self._children())
            self.children_kb = max(self.children_kb, kids)

    def server_mb(self) -> float:
        return status_kb(self.pid, "VmHWM") / 1024.0

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def far_pair(rng: np.random.Generator, size: float, length: float
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two points inside 5 %..95 % of a square map of side ``size``, ``length`` apart in xy."""
    lo, hi = 0.05 * size, 0.95 * size
    while True:
        a = rng.uniform(lo, hi, 2)
        angle = rng.uniform(0.0, 2.0 * np.pi)
        b = a + length * np.array([np.cos(angle), np.sin(angle)])
        if np.all((b >= lo) & (b <= hi)):
            return np.round(a, 3), np.round(b, 3)


def run_max_map(seed: int, n: int = 2000, width: float = 1000.0) -> None:
    """Everything a user does on the largest map the limits accept, in one server: the
    hills of :func:`hills` scaled to ``width`` metres (a grid with no closed ground, so
    every point of it is passable)."""
    spacing = width / n
    z = np.round(hills(n, seed) * spacing, 3)
    size = spacing * (n - 1)
    rng = np.random.default_rng(seed)
    rows: list[tuple[str, int, float, str]] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        srv = server(Path(tmp_name))
        try:
            assert srv.proc is not None
            idle = rss_mb(srv.proc.pid)
            peak = PeakMemory(srv.proc.pid)
            with httpx.Client(base_url=srv.url, timeout=600.0) as client:
                map_id, up = upload(client, f"hills-{n}", z, spacing)
                rows.append(("upload (JSON heightmap)", 201, up, "15"))
                routes: list[float] = []
                for k in range(5):
                    a, b = far_pair(rng, size, 0.95 * width)
                    began = time.perf_counter()
                    r = client.post(f"/v1/maps/{map_id}/route",
                                    json={"from": a.tolist(), "to": b.tolist()})
                    wall = time.perf_counter() - began
                    routes.append(wall)
                    if k == 0:
                        rows.append(("first route, about 1 km", r.status_code, wall, "10"))
                    else:
                        rows.append((f"route {k + 1}, about 1 km", r.status_code, wall, "-"))
                after_routes = rss_mb(srv.proc.pid) - idle
                for robots, targets, limit_ms, bound in ((2, 8, 10000, "11"),
                                                         (10, 100, 30000, "33")):
                    lo, hi = 0.05 * size, 0.95 * size
                    points = np.round(rng.uniform(lo, hi, (robots + targets, 2)), 3)
                    body = plan_body(map_id, points, robots, "total_distance", limit_ms)
                    began = time.perf_counter()
                    r = client.post("/v1/plan", json=body)
                    wall = time.perf_counter() - began
                    note = ""
                    if r.status_code == 200:
                        t = r.json()["summary"]["timings_ms"]
                        note = (f" (matrix {t['matrix'] / 1000:.1f} s, solve "
                                f"{t['solve'] / 1000:.1f} s, geometry "
                                f"{t['geometry'] / 1000:.1f} s)")
                    else:
                        note = f" ({r.json().get('error', {}).get('detail', {})})"
                    rows.append((f"plan {robots} x {targets}, {limit_ms} ms{note}",
                                 r.status_code, wall, bound))
                meta = client.get("/metrics").text
            peak.stop()
            server_peak = peak.server_mb()
        finally:
            srv.stop()
    cache = [line for line in meta.splitlines() if line.startswith(
        ("surfplan_solver_cache_bytes", "surfplan_solver_build_seconds_sum"))]
    later = sorted(routes[1:])
    print(f"\n## {n} x {n} grid ({n * n:,} vertices, {width:.0f} m wide), one server")
    print("| step | status | seconds | bound s |")
    print("| --- | --- | --- | --- |")
    for name, status, wall, bound in rows:
        print(f"| {name} | {status} | {wall:.1f} | {bound} |")
    print(f"| later routes, median | | {float(np.median(later)):.1f} | 2 |")
    print(f"\nserver peak resident memory over the run (VmHWM): {server_peak / 1024:.2f} GiB "
          f"(bound 6 GiB); its child processes' peaks together: {peak.children_kb / 2**20:.2f} "
          f"GiB; after the routes +{after_routes:.0f} MB over idle "
          f"({after_routes * 2**20 / (n * n):.0f} bytes per vertex); {' '.join(cache)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=PARTS, action="append",
                        help="run only these parts (repeatable; default all)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-anchors", action="store_true",
                        help="513 x 513 plans without the anchor plans (their matrices take "
                        "minutes there)")
    args = parser.parse_args()
    parts = args.only or list(PARTS)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, check=False).stdout.strip()
    print(f"# Surfplan scale benchmark (commit {rev or 'unknown'}, {os.cpu_count()} CPUs, "
          f"seed {args.seed})")
    if "dem-plan" in parts:
        run_plans("real DEM 344 x 403", dem_heights(), DEM_SPACING, 10, 100, 10000, args.seed)
    if "grid-plan" in parts:
        run_plans("hills 513 x 513", hills(513), 1.0, 20, 300, 30000, args.seed,
                  anchors=not args.no_anchors)
    if "deadline" in parts:
        run_deadline(args.seed)
    if "dem-matrix" in parts:
        run_dem_matrix(args.seed)
    if "big-map" in parts:
        run_big_map(args.seed)
    if "max-map" in parts:
        run_max_map(args.seed)
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"\n(servers' CPU time: {usage.ru_utime + usage.ru_stime:.0f} s)")


if __name__ == "__main__":
    main()
