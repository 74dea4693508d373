"""Benchmark of the surface-path engine against exact MMP and the heat method.

Run ``python bench/geodesic.py`` from the repository root (options:
``--sizes 65,129,257 --pairs 10 --matrix-points 30 --seed 0``).  Progress goes
to stderr, the tables to stdout.  For each grid terrain (n x n vertices, the
MATLAB "peaks" surface scaled to ~7 m of relief plus seeded 2 cm noise, 100 m
wide) it measures

- ``ours extended`` / ``ours dijkstra``: :class:`planner.geodesic.SurfaceSolver`
  construction time and ``nbytes``; the median single-route time over random
  vertex pairs; the time of a distance matrix on random vertices (S = D).
  The extended matrix is first run on a 4-point pilot; if the pilot predicts
  more than ``--matrix-budget`` seconds the full matrix is not run and its time
  is extrapolated from the pilot (marked ``est.``);
- ``exact MMP``: pygeodesic ``PyGeodesicAlgorithmExact``.  One route is
  ``geodesicDistance(i, j)`` (propagation stops once j is covered); the matrix
  is what a pygeodesic user writes: one ``geodesicDistances([src], targets)``
  per source with the other points as stop targets.  Above
  ``--mmp-subset-above`` vertices only ``--mmp-subset`` sources are run and the
  matrix time is extrapolated linearly (marked ``est.``);
- ``heat``: potpourri3d ``MeshHeatMethodDistanceSolver``: construction, time
  per source (one solve gives every vertex), the matrix as one solve per point;
- accuracy of every method against MMP on the matrix pairs and the route pairs,
  and property checks (extended <= dijkstra, >= straight 3-D distance, symmetry).

Every timing is taken both as wall time and as process CPU time.  MMP, the
heat method and our routes are single-threaded; our matrix spreads its pairs
over the usable cores (``SurfaceSolver(threads=...)``), so for it wall time is
what a caller waits and CPU time what the machine spends; the target line
reports both.  CPU time is the figure to trust when the machine is shared (the
load average is printed).  Single-route loops stop
early (after at least 3 pairs) once ``--budget`` wall seconds are spent on one
method at one size; the tables say how many pairs were measured.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.geodesic import SurfaceSolver

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WIDTH = 100.0  # map side in metres
RELIEF = 0.5  # metres per unit of peaks() (which spans about -6.5 .. 8.1)
NOISE = 0.02  # metres, standard deviation of the seeded noise
EXACT_REL = 1e-6  # "exact" threshold, relative
PILOT_POINTS = 4
METHOD_NAMES = ("ours extended", "ours dijkstra", "exact MMP", "heat (pp3d)")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load1() -> float:
    return os.getloadavg()[0]


def peaks_heights(n: int, seed: int) -> NDArray[np.float64]:
    """MATLAB ``peaks`` on [-3, 3]^2 sampled n x n, scaled to metres, plus noise."""
    u = np.linspace(-3.0, 3.0, n)
    x, y = np.meshgrid(u, u)
    z = (3 * (1 - x) ** 2 * np.exp(-x**2 - (y + 1) ** 2)
         - 10 * (x / 5 - x**3 - y**5) * np.exp(-x**2 - y**2)
         - np.exp(-(x + 1) ** 2 - y**2) / 3)
    rng = np.random.default_rng([seed, n])
    return RELIEF * z + NOISE * rng.standard_normal(z.shape)


# --------------------------------------------------------------------- results
class Stopwatch:
    """Wall and process-CPU time of a ``with`` block."""

    wall: float
    cpu: float

    def __enter__(self) -> Stopwatch:
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self._w
        self.cpu = time.process_time() - self._c


@dataclass
class Timing:
    wall: float | None = None  # seconds
    cpu: float | None = None
    n: int = 0  # samples behind the value
    est: str = ""  # non-empty: how the value was estimated
    error: str = ""


@dataclass
class MethodResult:
    prepare: Timing = field(default_factory=Timing)
    nbytes: int | None = None
    route: Timing = field(default_factory=Timing)  # median single route / per source
    matrix: Timing = field(default_factory=Timing)
    route_d: dict[int, float] = field(default_factory=dict)  # route pair index -> distance
    matrix_d: NDArray[np.float64] | None = None  # (P, P), nan where unknown


@dataclass
class SizeResult:
    n_side: int
    n_vertices: int
    n_faces: int
    mesh_s: float
    load: tuple[float, float]  # 1-min load average at start / end
    methods: dict[str, MethodResult]
    pairs: NDArray[np.int64]  # (N, 2) vertex indices
    points: NDArray[np.int64]  # (P,) vertex indices
    mmp_rows: list[int]  # matrix rows that MMP computed
    straight_route: NDArray[np.float64]
    straight_matrix: NDArray[np.float64]
    problems: list[str]


def _err(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0][:200]


def timed_routes(name: str, pairs: NDArray[np.int64], fn: Callable[[int, int], float],
                 budget: float, res: MethodResult, problems: list[str],
                 repro: Callable[[int, int], str]) -> None:
    """Time ``fn(i, j)`` over the pairs (median), within the wall-time budget."""
    walls: list[float] = []
    cpus: list[float] = []
    spent = 0.0
    for k, (i, j) in enumerate(pairs.tolist()):
        if spent > budget and len(walls) >= 3:
            log(f"  {name}: budget of {budget:g} s spent after {len(walls)} pairs")
            break
        try:
            with Stopwatch() as sw:
                d = fn(i, j)
        except Exception as exc:  # report and keep going
            spent += sw.wall
            msg = f"{name} route pair {k} (vertices {i} -> {j}) raised {_err(exc)}; {repro(i, j)}"
            problems.append(msg)
            log("  " + msg)
            res.route.error = _err(exc)
            continue
        spent += sw.wall
        walls.append(sw.wall)
        cpus.append(sw.cpu)
        res.route_d[k] = float(d)
    if walls:
        res.route = Timing(float(np.median(walls)), float(np.median(cpus)), len(walls),
                           error=res.route.error)


def bench_size(n: int, args: argparse.Namespace) -> SizeResult:
    import potpourri3d as pp3d
    import pygeodesic.geodesic as pygeo

    from planner.geodesic import SurfaceSolver
    from planner.terrain import terrain_from_heightmap

    load_start = load1()
    spacing = WIDTH / (n - 1)
    problems: list[str] = []
    with Stopwatch() as sw:
        terrain = terrain_from_heightmap(peaks_heights(n, args.seed), spacing)
    V, F = terrain.vertices, terrain.faces
    nv = len(V)
    log(f"{n}x{n} grid: {nv} vertices, {len(F)} faces, spacing {spacing:.4f} m "
        f"(mesh built in {sw.wall:.2f} s); load {load_start:.2f}")

    rng = np.random.default_rng([args.seed, n, 1])
    points = rng.choice(nv, args.matrix_points, replace=False).astype(np.int64)
    pairs = np.array([rng.choice(nv, 2, replace=False) for _ in range(args.pairs)],
                     dtype=np.int64).reshape(-1, 2)
    xy = V[:, :2]
    P = len(points)
    straight_route = np.linalg.norm(V[pairs[:, 0]] - V[pairs[:, 1]], axis=1)
    straight_matrix = np.linalg.norm(V[points][:, None] - V[points][None], axis=-1)

    def repro(call: str) -> Callable[[int, int], str]:
        return lambda i, j: (
            f"reproduce (peaks_heights from bench/geodesic.py): t = terrain_from_heightmap("
            f"peaks_heights({n}, {args.seed}), {WIDTH:g} / {n - 1}); V = t.vertices; "
            f"SurfaceSolver(t).{call.format(i=i, j=j)}")

    methods = {m: MethodResult() for m in METHOD_NAMES}
    ours, dij, mmp, heat = (methods[m] for m in METHOD_NAMES)

    # ---------------------------------------------------------------- ours
    solver = None
    log("  ours: prepare")
    try:
        with Stopwatch() as t:
            solver = SurfaceSolver(terrain)
        ours.prepare = Timing(t.wall, t.cpu, 1)
        ours.nbytes = int(solver.nbytes)
    except Exception as exc:
        msg = f"SurfaceSolver construction at {n}x{n} raised {_err(exc)}"
        problems.append(msg)
        log("  " + msg)
        traceback.print_exc(file=sys.stderr)
        ours.prepare.error = dij.prepare.error = _err(exc)
    if solver is not None:
        _bench_ours(solver, xy, pairs, points, args, ours, dij, problems, repro, n)

    # ----------------------------------------------------------------- MMP
    log("  MMP: prepare")
    with Stopwatch() as t:
        geo = pygeo.PyGeodesicAlgorithmExact(V, F)
    mmp.prepare = Timing(t.wall, t.cpu, 1)
    log(f"  MMP: {len(pairs)} routes")
    timed_routes("exact MMP", pairs, lambda i, j: geo.geodesicDistance(i, j)[0],
                 args.budget, mmp, problems,
                 lambda i, j: f"pygeodesic geodesicDistance({i}, {j})")
    mmp_rows = list(range(P))
    if nv > args.mmp_subset_above:
        mmp_rows = list(range(min(args.mmp_subset, P)))
    mmp.matrix_d = np.full((P, P), np.nan)
    walls, cpus = [], []
    for r in mmp_rows:
        log(f"  MMP: matrix source {r + 1}/{len(mmp_rows)}")
        with Stopwatch() as t:
            dist, _ = geo.geodesicDistances(np.array([points[r]]), np.delete(points, r))
        walls.append(t.wall)
        cpus.append(t.cpu)
        mmp.matrix_d[r, np.arange(P) != r] = dist
        mmp.matrix_d[r, r] = 0.0
    if len(mmp_rows) == P:
        mmp.matrix = Timing(float(np.sum(walls)), float(np.sum(cpus)), P)
    else:
        k = len(mmp_rows)
        mmp.matrix = Timing(float(np.mean(walls)) * P, float(np.mean(cpus)) * P, k,
                            f"est.: {k} of {P} sources run, time x {P / k:g}")

    # ---------------------------------------------------------------- heat
    log("  heat: prepare")
    with Stopwatch() as t:
        hs = pp3d.MeshHeatMethodDistanceSolver(V, F)
    heat.prepare = Timing(t.wall, t.cpu, 1)
    log(f"  heat: {P} solves")
    heat.matrix_d = np.zeros((P, P))
    walls, cpus = [], []
    for r in range(P):
        with Stopwatch() as t:
            d = hs.compute_distance(int(points[r]))
        walls.append(t.wall)
        cpus.append(t.cpu)
        heat.matrix_d[r] = d[points]
    heat.matrix = Timing(float(np.sum(walls)), float(np.sum(cpus)), P)
    heat.route = Timing(float(np.median(walls)), float(np.median(cpus)), P)
    for k, (i, j) in enumerate(pairs.tolist()):
        heat.route_d[k] = float(hs.compute_distance(int(i))[j])

    return SizeResult(n, nv, len(F), sw.wall, (load_start, load1()), methods, pairs, points,
                      mmp_rows, straight_route, straight_matrix, problems)


def _bench_ours(s: SurfaceSolver, xy: NDArray[np.float64], pairs: NDArray[np.int64],
                points: NDArray[np.int64], args: argparse.Namespace, ours: MethodResult,
                dij: MethodResult, problems: list[str],
                repro: Callable[[str], Callable[[int, int], str]], n: int) -> None:
    P = len(points)
    log(f"  ours: {len(pairs)} routes (dijkstra)")
    timed_routes("ours dijkstra", pairs,
                 lambda i, j: s.route(xy[i], xy[j], method="dijkstra").distance,
                 args.budget, dij, problems,
                 repro("route(V[{i}, :2], V[{j}, :2], method='dijkstra')"))
    log(f"  ours: {len(pairs)} routes (extended)")
    timed_routes("ours extended", pairs,
                 lambda i, j: s.route(xy[i], xy[j], method="extended").distance,
                 args.budget, ours, problems, repro("route(V[{i}, :2], V[{j}, :2])"))
    if ours.route.wall is not None:
        log(f"  ours extended route median {ours.route.wall * 1e3:.1f} ms (n={ours.route.n})")

    log(f"  ours: {P}-point matrix (dijkstra)")
    try:
        with Stopwatch() as t:
            dij.matrix_d = s.matrix(xy[points], method="dijkstra")
        dij.matrix = Timing(t.wall, t.cpu, 1)
    except Exception as exc:
        problems.append(f"dijkstra matrix at {n}x{n} raised {_err(exc)}; "
                        f"points {points.tolist()}")
        dij.matrix.error = _err(exc)

    # extended matrix: a pilot, then the full matrix if it is affordable
    pilot_pairs = PILOT_POINTS * (PILOT_POINTS - 1) // 2
    scale = (P * (P - 1) // 2) / pilot_pairs
    pilot: Stopwatch | None = None
    log(f"  ours: {PILOT_POINTS}-point pilot matrix (extended)")
    try:
        with Stopwatch() as pilot:
            s.matrix(xy[points[:PILOT_POINTS]], method="extended",
                     deadline=time.monotonic() + args.budget)
        log(f"  ours: pilot {pilot.wall:.2f} s -> full matrix predicted "
            f"{pilot.wall * scale:.1f} s")
    except Exception as exc:
        pilot = None
        if type(exc).__name__ == "SolveTimeout":
            log(f"  ours: pilot matrix exceeded {args.budget:g} s")
            ours.matrix = Timing(est=f"{pilot_pairs}-pair pilot took > {args.budget:g} s; "
                                 "full matrix not run")
        else:
            msg = (f"extended matrix (pilot, points {points[:PILOT_POINTS].tolist()}) at "
                   f"{n}x{n} raised {_err(exc)}")
            problems.append(msg)
            log("  " + msg)
            traceback.print_exc(file=sys.stderr)
            ours.matrix.error = _err(exc)
    if pilot is None:
        return
    est = Timing(pilot.wall * scale, pilot.cpu * scale, 0,
                 f"est. from the {pilot_pairs}-pair pilot x {scale:g}")
    if pilot.wall * scale > args.matrix_budget:
        est.est += f" (> --matrix-budget {args.matrix_budget:g} s, full matrix not run)"
        ours.matrix = est
        log(f"  ours: {est.est}")
        return
    log(f"  ours: {P}-point matrix (extended)")
    try:
        with Stopwatch() as t:
            ours.matrix_d = s.matrix(xy[points], method="extended",
                                     deadline=time.monotonic() + 3 * args.matrix_budget)
        ours.matrix = Timing(t.wall, t.cpu, 1)
        log(f"  ours: matrix {t.wall:.2f} s")
    except Exception as exc:
        if type(exc).__name__ == "SolveTimeout":
            est.est += f" (full run stopped at {3 * args.matrix_budget:g} s)"
            ours.matrix = est
        else:
            msg = (f"extended matrix ({P} points) at {n}x{n} raised {_err(exc)}; "
                   f"points {points.tolist()}")
            problems.append(msg)
            log("  " + msg)
            traceback.print_exc(file=sys.stderr)
            ours.matrix.error = _err(exc)


# ------------------------------------------------------------------ reporting
def fmt_s(v: float | None, est: bool = False, error: bool = False) -> str:
    if v is None:
        return "error" if error else "n/a"
    if v >= 100:
        s = f"{v:.0f} s"
    elif v >= 1:
        s = f"{v:.2f} s"
    elif v >= 1e-3:
        s = f"{v * 1e3:.1f} ms"
    else:
        s = f"{v * 1e6:.0f} us"
    return ("est. " if est else "") + s


def fmt_ratio(num: Timing, den: Timing, attr: str) -> str:
    a, b = getattr(num, attr), getattr(den, attr)
    if not a or not b:
        return "-"
    return ("est. " if num.est or den.est else "") + f"{a / b:.2f}x"


def _pct(rel: float) -> str:
    """Relative error as a signed percentage; below 1e-8 relative shown as 0."""
    return "0.0000 %" if abs(rel) < 1e-8 else f"{100 * rel:+.4f} %"


def accuracy(ref: NDArray[np.float64], val: NDArray[np.float64]) -> list[str]:
    ok = np.isfinite(val) & np.isfinite(ref) & (ref > 0)
    if not ok.any():
        return ["0", "n/a", "n/a", "n/a", "n/a"]
    rel = (val[ok] - ref[ok]) / ref[ok]
    exact = np.abs(rel) <= EXACT_REL
    worst = float(rel[np.argmax(np.abs(rel))])
    short = int(np.count_nonzero(rel < -EXACT_REL))
    return [str(int(ok.sum())), f"{100 * exact.mean():.1f} %", _pct(float(np.median(rel))),
            _pct(worst), str(short)]


def table(rows: list[list[str]], header: list[str], left: int = 2) -> str:
    """Plain-text table; the first ``left`` columns left-aligned, the rest right-aligned."""
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]

    def line(r: list[str]) -> str:
        return "  ".join(r[c].ljust(widths[c]) if c < left else r[c].rjust(widths[c])
                         for c in range(len(r))).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths),
                      *(line(r) for r in rows)])


def matrix_pairs(res: SizeResult) -> list[tuple[int, int]]:
    """Distinct (i, j), i < j, for which MMP has the distance (row i or row j)."""
    rows = set(res.mmp_rows)
    P = len(res.points)
    return [(i, j) for i in range(P) for j in range(i + 1, P) if i in rows or j in rows]


def mmp_value(res: SizeResult, i: int, j: int) -> float:
    m = res.methods["exact MMP"].matrix_d
    assert m is not None
    return float(m[i, j]) if not np.isnan(m[i, j]) else float(m[j, i])


def report(results: list[SizeResult], args: argparse.Namespace) -> None:
    P = args.matrix_points
    full_pairs = P * (P - 1) // 2

    print("\n== Prepare, memory, one route (median over random vertex pairs; heat: one solve "
          "= one source to every vertex) ==")
    header = ["vertices", "method", "prepare", "memory", "route wall", "route cpu", "n",
              "MMP route / this (cpu)"]
    rows = []
    for res in results:
        mmp_r = res.methods["exact MMP"].route
        for k, name in enumerate(METHOD_NAMES):
            m = res.methods[name]
            if name == "ours dijkstra":
                prep = mem = "(same)"
            else:
                prep = fmt_s(m.prepare.wall, error=bool(m.prepare.error))
                mem = "-" if m.nbytes is None else (
                    f"{m.nbytes / 2**20:.1f} MiB = {m.nbytes / res.n_vertices:.0f} B/vertex")
            rows.append([f"{res.n_vertices:,}" if k == 0 else "", name, prep, mem,
                         fmt_s(m.route.wall, error=bool(m.route.error)),
                         fmt_s(m.route.cpu, error=bool(m.route.error)),
                         str(m.route.n) if m.route.n else "-",
                         fmt_ratio(mmp_r, m.route, "cpu")])
    print(table(rows, header))

    print(f"\n== {P}-point distance matrix (S = D = {P} random vertices, {full_pairs} distinct "
          f"pairs) ==")
    header = ["vertices", "method", "matrix wall", "matrix cpu", "per pair (cpu)",
              "MMP / this (wall)", "MMP / this (cpu)"]
    rows = []
    notes = []
    for res in results:
        mmp_m = res.methods["exact MMP"].matrix
        for k, name in enumerate(METHOD_NAMES):
            mt = res.methods[name].matrix
            est = bool(mt.est)
            if mt.est:
                notes.append(f"{res.n_vertices:,} {name}: {mt.est}")
            per = "-" if mt.cpu is None else fmt_s(mt.cpu / full_pairs, est)
            rows.append([f"{res.n_vertices:,}" if k == 0 else "", name,
                         *(["not run"] * 2 if mt.wall is None and mt.est else
                           [fmt_s(mt.wall, est, bool(mt.error)),
                            fmt_s(mt.cpu, est, bool(mt.error))]),
                         per, fmt_ratio(mmp_m, mt, "wall"), fmt_ratio(mmp_m, mt, "cpu")])
    print(table(rows, header))
    print(f"MMP matrix = {P} x geodesicDistances([src], the other {P - 1} points as stop "
          f"targets); heat matrix = {P} solves; ours = one SurfaceSolver.matrix call.")
    for note in notes:
        print(f"  {note}")
    for res in results:
        if res.n_vertices != 16641:
            continue
        ours_m = res.methods["ours extended"].matrix
        mmp_m = res.methods["exact MMP"].matrix
        if ours_m.cpu and mmp_m.cpu:
            r_cpu = mmp_m.cpu / ours_m.cpu
            r_wall = mmp_m.wall / ours_m.wall if ours_m.wall and mmp_m.wall else float("nan")
            print(f"target MMP matrix / ours >= 20x at 16,641 vertices: "
                  f"{'est. ' if ours_m.est or mmp_m.est else ''}{r_cpu:.2f}x cpu "
                  f"({r_wall:.2f}x wall) -> {'met' if r_cpu >= 20 else 'NOT met'}")
        else:
            print("target MMP matrix / ours >= 20x at 16,641 vertices: not measured")

    print(f"\n== Accuracy against exact MMP (relative error (d - d_MMP) / d_MMP; exact = "
          f"|err| <= {EXACT_REL:g}; short = pairs below MMP by more than {EXACT_REL:g}) ==")
    header = ["vertices", "pairs", "method", "n", "exact", "median err", "worst err", "short"]
    rows = []
    for res in results:
        mp = matrix_pairs(res)
        ref_m = np.array([mmp_value(res, i, j) for i, j in mp])
        mmp_route = res.methods["exact MMP"].route_d
        rk = sorted(mmp_route)
        ref_r = np.array([mmp_route[k] for k in rk])
        first = True
        for label, n_pairs in (("matrix", len(mp)), ("route", len(rk))):
            for name in ("ours extended", "ours dijkstra", "heat (pp3d)"):
                m = res.methods[name]
                if label == "matrix":
                    cells = (["0", "n/a", "n/a", "n/a", "n/a"] if m.matrix_d is None else
                             accuracy(ref_m, np.array([m.matrix_d[i, j] for i, j in mp])))
                else:
                    cells = accuracy(ref_r, np.array([m.route_d.get(k, np.nan) for k in rk]))
                rows.append([f"{res.n_vertices:,}" if first else "", f"{label} ({n_pairs})",
                             name, *cells])
                first = False
    print(table(rows, header, left=3))
    for res in results:
        if len(res.mmp_rows) < len(res.points):
            print(f"  {res.n_vertices:,}: matrix pairs limited to the {len(res.mmp_rows)} MMP "
                  f"source rows ({len(matrix_pairs(res))} distinct pairs)")
        if res.methods["ours extended"].matrix_d is None:
            print(f"  {res.n_vertices:,}: no matrix-pair accuracy for ours extended (full "
                  "matrix not run); see its route pairs")
    print_checks(results)


def print_checks(results: list[SizeResult]) -> None:
    print("\n== Checks ==")
    any_issue = False
    for res in results:
        issues = list(res.problems)
        ours, mmp = res.methods["ours extended"], res.methods["exact MMP"]
        for label, e, d, s in _paired(res):
            if e > d * (1 + 1e-9):
                issues.append(f"{label}: extended {e:.9g} > dijkstra {d:.9g}")
            if e < s * (1 - 1e-9):
                issues.append(f"{label}: extended {e:.9g} < straight 3-D distance {s:.9g}")
        if ours.matrix_d is not None:
            m = ours.matrix_d
            asym = np.abs(m - m.T) / np.maximum(np.abs(m), 1e-300)
            np.fill_diagonal(asym, 0.0)
            if np.nanmax(asym) > 1e-9:
                i, j = np.unravel_index(np.nanargmax(asym), asym.shape)
                issues.append(f"ours matrix asymmetric: d({i},{j}) = {m[i, j]:.12g} vs "
                              f"d({j},{i}) = {m[j, i]:.12g}")
        mm = mmp.matrix_d
        if mm is not None:
            both = ~np.isnan(mm) & ~np.isnan(mm.T)
            if both.any():
                gap = np.abs(mm - mm.T)[both] / np.maximum(mm[both], 1e-300)
                if gap.max() > 1e-9:
                    issues.append(f"the MMP reference is itself asymmetric up to {gap.max():.2e}")
        for name in ("ours extended", "ours dijkstra"):
            # no path on the surface can be shorter than the exact geodesic
            for label, val, ref in _vs_mmp(res, res.methods[name]):
                if val < ref * (1 - EXACT_REL):
                    issues.append(f"{name} {label}: {val:.9g} shorter than exact MMP {ref:.9g} "
                                  f"({100 * (val / ref - 1):+.4f} %)")
        if max(res.load) > (os.cpu_count() or 1):
            issues.append(f"machine busy: 1-min load average {res.load[0]:.1f} at start, "
                          f"{res.load[1]:.1f} at end (cpus {os.cpu_count()}); trust the cpu "
                          "columns over wall")
        if issues:
            any_issue = True
            print(f"{res.n_vertices:,} vertices:")
            for msg in issues[:20]:
                print(f"  - {msg}")
            if len(issues) > 20:
                print(f"  ... {len(issues) - 20} more")
    if not any_issue:
        print("all passed: extended <= dijkstra and >= straight 3-D distance on every pair; "
              "our matrix symmetric; nothing of ours shorter than MMP; no errors; load below "
              "the cpu count")


def _paired(res: SizeResult) -> Iterator[tuple[str, float, float, float]]:
    ours, dij = res.methods["ours extended"], res.methods["ours dijkstra"]
    for k, e in ours.route_d.items():
        if k in dij.route_d:
            i, j = res.pairs[k]
            yield f"route pair {k} ({i}->{j})", e, dij.route_d[k], res.straight_route[k]
    if ours.matrix_d is not None and dij.matrix_d is not None:
        P = len(res.points)
        for i in range(P):
            for j in range(i + 1, P):
                yield (f"matrix pair ({res.points[i]}, {res.points[j]})", ours.matrix_d[i, j],
                       dij.matrix_d[i, j], res.straight_matrix[i, j])


def _vs_mmp(res: SizeResult, m: MethodResult) -> Iterator[tuple[str, float, float]]:
    mmp = res.methods["exact MMP"]
    for k, v in m.route_d.items():
        if k in mmp.route_d:
            i, j = res.pairs[k]
            yield f"route pair {k} ({i}->{j})", v, mmp.route_d[k]
    if m.matrix_d is not None:
        for i, j in matrix_pairs(res):
            yield (f"matrix pair ({res.points[i]}, {res.points[j]})", m.matrix_d[i, j],
                   mmp_value(res, i, j))


# ---------------------------------------------------------------------- main
def environment() -> str:
    from importlib.metadata import version

    import numba
    import scipy

    def ver(dist: str) -> str:
        try:
            return version(dist)
        except Exception:
            return "?"

    try:
        git = ["git", "-C", str(ROOT)]
        sha = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "planner"], capture_output=True,
                               text=True, timeout=10).stdout
        changed = [line[3:] for line in dirty.splitlines() if line.strip()]
        repo = f"git {sha or '?'}" + (f" + uncommitted {', '.join(changed)}" if changed else "")
    except Exception:
        repo = "git ?"
    return (f"python {platform.python_version()}, numpy {np.__version__}, scipy "
            f"{scipy.__version__}, numba {numba.__version__}, pygeodesic {ver('pygeodesic')}, "
            f"potpourri3d {ver('potpourri3d')}; cpus {os.cpu_count()} (affinity "
            f"{len(os.sched_getaffinity(0))}), {platform.machine()}; {repo}")


def warm_up() -> None:
    """Compile the numba kernels: routes and small matrices on a tiny terrain."""
    from planner.geodesic import SurfaceSolver
    from planner.terrain import terrain_from_heightmap

    with Stopwatch() as t:
        s = SurfaceSolver(terrain_from_heightmap(peaks_heights(9, 0), 1.0))
        pts = [[0.0, 0.0], [8.0, 7.0], [3.0, 5.0], [6.0, 1.0]]
        s.route(pts[0], pts[1])
        s.route(pts[0], pts[1], method="dijkstra")
        s.matrix(pts)
        s.matrix(pts, method="dijkstra")
    log(f"warm-up (numba compile) {t.wall:.1f} s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="65,129,257",
                        help="grid sides, comma separated (n x n vertices)")
    parser.add_argument("--pairs", type=int, default=10, help="random vertex pairs for routes")
    parser.add_argument("--matrix-points", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=float, default=90.0,
                        help="wall seconds per method and size for a single-route loop "
                             "(at least 3 pairs are run) and for the extended pilot matrix")
    parser.add_argument("--matrix-budget", type=float, default=240.0,
                        help="run our full extended matrix only if the pilot predicts at "
                             "most this many wall seconds")
    parser.add_argument("--mmp-subset-above", type=int, default=50_000,
                        help="above this many vertices MMP runs only --mmp-subset sources")
    parser.add_argument("--mmp-subset", type=int, default=3)
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    if args.matrix_points < PILOT_POINTS or args.pairs < 1 or not sizes or min(sizes) < 3:
        parser.error(f"need --matrix-points >= {PILOT_POINTS}, --pairs >= 1, sizes >= 3")

    t_start = time.perf_counter()
    env = environment()
    log(env)
    warm_up()
    results = []
    for n in sizes:
        results.append(bench_size(n, args))
        log(f"{n}x{n} done; {time.perf_counter() - t_start:.0f} s elapsed")

    cmd = " ".join(sys.argv[1:] if argv is None else argv)
    print("# Surfplan geodesic benchmark: ours (planner.geodesic) vs exact MMP (pygeodesic) "
          "vs the heat method (potpourri3d)")
    print(f"# env: {env}")
    print(f"# command: python bench/geodesic.py {cmd}".rstrip())
    print(f"# terrain: n x n grid, {WIDTH:g} m wide, z = {RELIEF:g} m * peaks(x, y) on "
          f"[-3, 3]^2 + N(0, {NOISE:g} m) noise (seed {args.seed}); {args.pairs} route pairs "
          f"and {args.matrix_points} matrix points, random vertices")
    for res in results:
        print(f"# {res.n_side}x{res.n_side}: {res.n_vertices:,} vertices, {res.n_faces:,} faces, "
              f"spacing {WIDTH / (res.n_side - 1):.4f} m, mesh build {res.mesh_s:.2f} s; "
              f"1-min load {res.load[0]:.2f} -> {res.load[1]:.2f}")
    report(results, args)
    print(f"\ntotal wall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
