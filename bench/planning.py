"""Benchmark of the fleet planner against OR-Tools anchors, VROOM and greedy.

Run ``python bench/planning.py`` from the repository root (``--quick`` for a
short smoke run).  It prints one table: for each instance size (robots x
targets) and objective, the cost and wall time of

- ``ours``: :func:`planner.fleet.plan_fleet` with its default search and
  time limit (2 s) and ``workers=2``, as the service runs a plan that is alone
  on the machine: on more than 12 targets a second search from another start
  runs in a helper process for the same time (the pool is started before the
  table);
- ``ortools-first``: OR-Tools' default first solution strategy, stopped at the
  first solution;
- ``ortools-gls-5s``: OR-Tools' default first solution plus guided local
  search for 5 s, on the same model (the span model for makespan);
- ``vroom``: pyvroom at exploration level 5 on the same distances scaled to
  integers (open routes: vehicles without an end); VROOM has no makespan
  objective, so its makespan column is ``n/a``;
- ``greedy``: the nearest-target baseline (``method="greedy"``).

Instances are terrain-like and seeded: robots and targets are random points
on a smooth random height field, and the distance between two points is their
3-D Euclidean distance times a symmetric random detour factor in [1, 1.15).
Routes are open (no end point), robots have speed 1 and no bounds.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner import parallel
from planner.fleet import FleetPlan, Robot, Target, plan_fleet

SIZES = ((3, 20), (5, 50), (10, 100))
OBJECTIVES = ("total_distance", "makespan")
SEED = 20261213
EXTENT = 100.0  # side of the square map
VROOM_UNITS = 1_000_000  # integer units of the longest leg for VROOM
ORTOOLS_UNITS = 1_000_000  # the same for the OR-Tools anchors
WORKERS = 2  # processes of "ours" (the service's plan_workers)


def terrain_instance(n_robots: int, n_targets: int,
                     seed: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Seeded terrain-like distances.

    Returns
    -------
    robot_to_target : (R, T) float64
    target_to_target : (T, T) float64, symmetric, zero diagonal
    """
    rng = np.random.default_rng(seed)
    n_bumps = 12
    centres = rng.uniform(0, EXTENT, (n_bumps, 2))
    heights = rng.normal(0.0, 8.0, n_bumps)
    widths = rng.uniform(8.0, 25.0, n_bumps)
    xy = rng.uniform(0, EXTENT, (n_robots + n_targets, 2))
    sq = ((xy[:, None, :] - centres[None]) ** 2).sum(axis=-1)
    z = (heights * np.exp(-sq / (2 * widths**2))).sum(axis=1)
    points = np.column_stack([xy, z])
    euclid = np.linalg.norm(points[:, None] - points[None], axis=-1)
    detour = 1.0 + 0.15 * rng.random(euclid.shape)
    detour = np.triu(detour, 1)
    detour = detour + detour.T + np.eye(len(points))
    dist = euclid * detour
    return dist[:n_robots, n_robots:], dist[n_robots:, n_robots:]


def _cost(plan: FleetPlan, objective: str) -> float:
    return plan.total_distance if objective == "total_distance" else plan.makespan


def _planner(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
             objective: str, **options: object) -> tuple[float, float]:
    n_r, n_t = robot_to_target.shape
    robots = [Robot(f"r{r}") for r in range(n_r)]
    targets = [Target(f"t{t}") for t in range(n_t)]
    t0 = time.perf_counter()
    if options.get("method", "ortools") == "ortools":
        options = {"workers": WORKERS, **options}
    plan = plan_fleet(robot_to_target, target_to_target, None, robots, targets,
                      objective=objective, **options)  # type: ignore[arg-type]
    elapsed = time.perf_counter() - t0
    assert not plan.unassigned, plan.unassigned
    return _cost(plan, objective), elapsed


def _ortools(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
             objective: str, *, seconds: float | None) -> tuple[float, float]:
    """OR-Tools routing set up the textbook way (independent of :mod:`planner.fleet`).

    Open routes through a free dummy end per vehicle, arc cost = distance in
    integer units; for makespan a distance dimension with global span cost
    coefficient 100 (the OR-Tools VRP guide's recipe; speed is 1).  Default
    first solution strategy; ``seconds=None`` stops at the first solution,
    otherwise guided local search runs for ``seconds``.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n_r, n_t = robot_to_target.shape
    n = n_t + 2 * n_r  # targets, starts, dummy ends
    legs = np.zeros((n, n))
    legs[:n_t, :n_t] = target_to_target
    legs[n_t:n_t + n_r, :n_t] = robot_to_target
    scale = ORTOOLS_UNITS / legs.max()
    t0 = time.perf_counter()
    manager = pywrapcp.RoutingIndexManager(n, n_r, list(range(n_t, n_t + n_r)),
                                           list(range(n_t + n_r, n)))
    model = pywrapcp.RoutingModel(manager)
    transit = model.RegisterTransitMatrix(np.rint(legs * scale).astype(np.int64).tolist())
    model.SetArcCostEvaluatorOfAllVehicles(transit)
    if objective == "makespan":
        model.AddDimension(transit, 0, n * ORTOOLS_UNITS, True, "distance")
        model.GetDimensionOrDie("distance").SetGlobalSpanCostCoefficient(100)
    params = pywrapcp.DefaultRoutingSearchParameters()
    if seconds is None:
        params.solution_limit = 1
    else:
        params.local_search_metaheuristic = (
            routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
        params.time_limit.FromMilliseconds(int(seconds * 1000))
    solution = model.SolveWithParameters(params)
    elapsed = time.perf_counter() - t0
    lengths = []
    for r in range(n_r):
        node, length = n_t + r, 0.0
        index = solution.Value(model.NextVar(model.Start(r)))
        while not model.IsEnd(index):
            nxt = manager.IndexToNode(index)
            length += legs[node, nxt]
            node, index = nxt, solution.Value(model.NextVar(index))
        lengths.append(length)
    return (sum(lengths) if objective == "total_distance" else max(lengths)), elapsed


def _vroom(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
           objective: str) -> tuple[float, float] | None:
    """VROOM at exploration level 5; cost recomputed from the float distances."""
    if objective != "total_distance":
        return None
    import vroom  # bench dependency (pyvroom)

    n_r, n_t = robot_to_target.shape
    n = n_r + n_t
    full = np.zeros((n, n))
    full[:n_r, n_r:] = robot_to_target
    full[n_r:, :n_r] = robot_to_target.T
    full[n_r:, n_r:] = target_to_target
    scale = VROOM_UNITS / full.max()
    t0 = time.perf_counter()
    problem = vroom.Input()
    problem.set_durations_matrix(profile="car",
                                 matrix_input=np.rint(full * scale).astype(np.uint32))
    problem.add_vehicle([vroom.Vehicle(r, start=r) for r in range(n_r)])
    problem.add_job([vroom.Job(1000 + t, location=n_r + t) for t in range(n_t)])
    solution = problem.solve(exploration_level=5, nb_threads=1)
    elapsed = time.perf_counter() - t0
    assert len(solution.unassigned) == 0, solution.unassigned
    steps = solution.routes
    total = 0.0
    for _, route in steps.groupby("vehicle_id"):
        stops = route["location_index"].tolist()
        kinds = route["type"].tolist()
        visited = [s for s, k in zip(stops, kinds, strict=True) if k in ("start", "job")]
        total += sum(full[a, b] for a, b in itertools.pairwise(visited))
    return total, elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 s anchor, first size only")
    parser.add_argument("--seeds", type=int, default=1, help="instances per size (default 1)")
    args = parser.parse_args(argv)
    anchor_s = 1.0 if args.quick else 5.0
    parallel.warm(WORKERS - 1)
    sizes = SIZES[:1] if args.quick else SIZES
    columns = ("ours", "ortools-first", f"ortools-gls-{anchor_s:g}s", "vroom-l5", "greedy")
    header = f"{'RxT':>8} {'seed':>5} {'objective':>14} " + " ".join(
        f"{c:>15} {'ms':>5}" for c in columns) + "     gap"
    print(header)
    print("-" * len(header))
    for k, (n_r, n_t) in enumerate(sizes):
        for extra in range(args.seeds):
            seed = SEED + k + 100 * extra
            robot_to_target, target_to_target = terrain_instance(n_r, n_t, seed)
            for objective in OBJECTIVES:
                _row(robot_to_target, target_to_target, objective, anchor_s, seed)
    print()
    print("cost: total distance or makespan (distance units; speed 1, no service time).")
    print("gap: ours vs the best of the other columns (total_distance) or vs ortools-gls "
          "(makespan).")
    print("targets: gap <= +1 % (total_distance), <= +3 % (makespan), ours <= 2000 ms on 10x100.")
    print(f"ours: {WORKERS} processes on more than 12 targets, 1 otherwise; "
          "the anchors and VROOM run on 1 core.")


def _row(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
         objective: str, anchor_s: float, seed: int) -> None:
    results = [
        _planner(robot_to_target, target_to_target, objective),
        _ortools(robot_to_target, target_to_target, objective, seconds=None),
        _ortools(robot_to_target, target_to_target, objective, seconds=anchor_s),
        _vroom(robot_to_target, target_to_target, objective),
        _planner(robot_to_target, target_to_target, objective, method="greedy"),
    ]
    cells = [f"{'n/a':>15} {'':>5}" if res is None else f"{res[0]:>15.3f} {res[1] * 1000:>5.0f}"
             for res in results]
    ours, anchor = results[0], results[2]
    assert ours is not None and anchor is not None
    if objective == "total_distance":
        best = min(r[0] for r in results[1:] if r is not None)
    else:
        best = anchor[0]
    gap = 100.0 * (ours[0] - best) / best
    n_r, n_t = robot_to_target.shape
    print(f"{f'{n_r}x{n_t}':>8} {seed % 10000:>5} {objective:>14} " + " ".join(cells)
          + f" {gap:+6.2f}%", flush=True)


if __name__ == "__main__":
    main()
