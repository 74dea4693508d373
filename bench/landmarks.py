"""In-process profile of a 30-point exact matrix, with and without landmark (ALT) bounds.

Prints, for each landmark count, the landmarks' build time (their full exact
propagations), the matrix's CPU time, its windows and what its searches counted (entries
taken from the queue, vertices among them, windows the filter dropped when taken, entries
keyed again towards a next goal), the key evaluations (windows made, vertices taken and
entries keyed again) and the CPU time per window; and the largest difference between the
matrices (they must be equal: every bound is a lower bound).

    python bench/landmarks.py dem 0 4        # the real DEM of bench/scale.py (seed 7 points)
    python bench/landmarks.py walls 0 4 8    # the 129 x 129 grid of bench/geodesic.py, 3 walls
    python bench/landmarks.py open 0 4 8     # the same grid without the walls
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from geodesic import WIDTH, peaks_heights

from planner.geodesic import SurfaceSolver
from planner.geodesic.landmarks import build_landmarks
from planner.geodesic.windows import SEARCH_COUNTS, SearchStore
from planner.terrain import terrain_from_heightmap

WALLS = [[[20, 10], [22, 10], [22, 80], [20, 80]], [[45, 30], [47, 30], [47, 99], [45, 99]],
         [[70, 5], [72, 5], [72, 70], [70, 70]]]


def counting() -> np.ndarray:
    """Sum what every search store of the process counts (see SearchStore.keep)."""
    total = np.zeros(len(SEARCH_COUNTS) + 1, dtype=np.int64)
    lock = threading.Lock()
    keep = SearchStore.keep

    def counted(self: SearchStore, grown: object, counts: np.ndarray | None = None,
                windows: int = 0) -> None:
        keep(self, grown, counts, windows)  # type: ignore[arg-type]
        with lock:
            if counts is not None:
                total[:-1] += counts
            total[-1] += windows

    SearchStore.keep = counted  # type: ignore[method-assign]
    return total


def points_on(solver: SurfaceSolver, seed: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < 30:
        xy = rng.uniform(lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo), (120, 2))
        out.extend(p for p, s in zip(xy, solver.classify(xy)[1], strict=True) if s == "ok")
    return np.round(np.array(out[:30]), 3)


def main() -> None:
    kind, counts = sys.argv[1], [int(k) for k in sys.argv[2:]] or [0, 4]
    if kind == "dem":
        from scale import DEM_SPACING, dem_heights

        solver = SurfaceSolver(terrain_from_heightmap(dem_heights(), DEM_SPACING), threads=2)
        seed = 7
    else:
        n = 129
        solver = SurfaceSolver(terrain_from_heightmap(
            peaks_heights(n, 0), WIDTH / (n - 1), obstacles=WALLS if kind == "walls" else []),
            threads=2)
        seed = 5
    v = solver.terrain.vertices[:, :2]
    pts = points_on(solver, seed, v.min(0), v.max(0))
    solver.route(pts[0], pts[1])  # compiles the kernels
    total = counting()
    print(f"# {kind}: {len(solver.terrain.vertices):,} vertices, 30 points, 2 threads")
    ref = None
    for k in counts:
        began = time.process_time()
        lm = build_landmarks(solver.topology, solver.vertex_graph, solver._piece, k,
                             max_windows=10**8, threads=2) if k else None
        build = time.process_time() - began
        solver.landmarks = lm
        total[:] = 0
        began, wall = time.process_time(), time.perf_counter()
        d = solver.matrix(pts)
        cpu, wall = time.process_time() - began, time.perf_counter() - wall
        ref = d if ref is None else ref
        w = int(total[-1])
        keys = w + int(total[1]) + int(total[3])
        print(f"K={k}: landmarks {build:.1f} s cpu; matrix {wall:.2f} s wall, {cpu:.2f} s cpu; "
              f"windows {w / 1e6:.2f} M; " +
              "; ".join(f"{name} {c / 1e6:.2f} M" for name, c in
                        zip(SEARCH_COUNTS, total[:-1], strict=True)) +
              f"; key evaluations {keys / 1e6:.2f} M; {cpu / max(w, 1) * 1e9:.0f} ns cpu a "
              f"window; largest difference {np.nanmax(np.abs(d - ref) / ref.clip(1e-9)):.1e}",
              flush=True)


if __name__ == "__main__":
    main()
