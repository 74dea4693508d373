"""Benchmark of the fleet planner against OR-Tools anchors, VROOM and greedy.

Run ``python bench/planning.py`` from the repository root (``--quick`` for a
short smoke run).  It prints one table: for each instance size (robots x
targets) and objective, the cost and wall time of

- ``ours``: :func:`planner.fleet.plan_fleet` with its default search and
  time limit (2 s) and ``workers=2``, as the service runs a plan that is alone
  on the machine: on more than 12 targets a second search from another start
  runs in a helper process for the same time (a throwaway plan before the
  table starts the pool and imports the planner in it, as a service that has
  planned once has it);
- ``ortools-first``: OR-Tools' default first solution strategy, stopped at the
  first solution;
- ``ortools-gls-5s``: OR-Tools' default first solution plus guided local
  search for 5 s, on the same model (the span model for makespan);
- ``vroom``: pyvroom at exploration level 5 on the same distances scaled to
  integers (open routes: vehicles without an end); VROOM has no makespan
  objective, so its makespan column is ``n/a``;
- ``pyvrp-2s`` / ``pyvrp-5s``: PyVRP 0.14 set up the textbook way (one vehicle
  type per robot at its own start depot, a free dummy end depot) for 2 s and 5 s;
  total distance only (it has no makespan objective);
- ``greedy``: the nearest-target baseline (``method="greedy"``).

``--windows`` adds instances with time windows and capacities in the three
Solomon styles on the same terrain distances: ``R`` (random target positions),
``C`` (clustered) and ``RC`` (half of each); each target has a demand of 1-5
(delivery), 10 s of service and one window (R, RC: 60-200 s wide, C: 120-300 s)
opening at random in the 1,200 s shift, robots carry 40 and travel at 1 m/s.  The
table compares ours (2 workers, 5 s) with PyVRP 5 s and OR-Tools guided local
search 5 s on the same model, by (targets served, total distance).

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
from typing import Any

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


def _pyvrp(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
           objective: str, *, seconds: float, windows: Any = None) -> tuple[float, float] | None:
    """PyVRP for ``seconds`` (total distance only); cost recomputed from the floats.

    ``windows``: ``(service, opens, closes, demand, capacity)`` of a windowed instance,
    then the answer is ``(served targets, total distance)`` as the first value packed
    as ``served * 1e9 + distance`` is not: the tuple is (distance, ms, served).
    """
    if objective != "total_distance":
        return None
    import pyvrp
    from pyvrp.stop import MaxRuntime

    n_r, n_t = robot_to_target.shape
    n_loc = n_r + 1 + n_t  # starts, dummy end, targets
    full = np.full((n_loc, n_loc), 0.0)
    full[:n_r, n_r + 1:] = robot_to_target
    full[n_r + 1:, n_r + 1:] = target_to_target
    full[n_r + 1:, :n_r] = robot_to_target.T
    scale = ORTOOLS_UNITS / full.max()
    dist = np.rint(full * scale).astype(np.int64)
    dist[n_r, :] = dist.max() * 10  # nothing leaves the dummy end
    dist[:, n_r] = 0
    t_scale = 100.0
    dur = np.rint(full * t_scale).astype(np.int64)
    dur[:, n_r] = 0
    t0 = time.perf_counter()
    clients = []
    for t in range(n_t):
        if windows is None:
            clients.append(pyvrp.Client(n_r + 1 + t))
        else:
            service, opens, closes, demand, _ = windows
            clients.append(pyvrp.Client(n_r + 1 + t, delivery=[int(demand[t])],
                                        service_duration=int(service * t_scale),
                                        tw_early=int(opens[t] * t_scale),
                                        tw_late=int(closes[t] * t_scale),
                                        required=False, prize=int(50 * ORTOOLS_UNITS)))
    capacity = [] if windows is None else [int(windows[4])]
    vehicles = [pyvrp.VehicleType(1, capacity=capacity, start_depot=r, end_depot=n_r)
                for r in range(n_r)]
    data = pyvrp.ProblemData([pyvrp.Location(0, 0) for _ in range(n_loc)], clients,
                             [pyvrp.Depot(i) for i in range(n_r + 1)], vehicles, [dist], [dur])
    best = pyvrp.solve(data, MaxRuntime(seconds), seed=0, display=False,
                       collect_stats=False).best
    elapsed = time.perf_counter() - t0
    total, served = 0.0, 0
    for route in best.routes():
        r = route.vehicle_type()
        visits = [n_r + 1 + int(a.idx) for a in route.schedule() if a.is_client()]
        served += len(visits)
        total += sum(full[a, b] for a, b in itertools.pairwise([r, *visits]))
    if windows is None:
        assert served == n_t
        return total, elapsed
    return total, elapsed, served  # type: ignore[return-value]


def windowed_instance(n_robots: int, n_targets: int, seed: int, style: str) -> dict[str, Any]:
    """A Solomon-style instance (R, C or RC) on terrain distances, speed 1 m/s."""
    rng = np.random.default_rng([seed, ("R", "C", "RC").index(style)])
    rt, tt = terrain_instance(n_robots, n_targets, seed)
    if style != "R":  # cluster the targets: distances from cluster centres plus jitter
        k = 8
        clustered = n_targets if style == "C" else n_targets // 2
        home = rng.integers(0, k, clustered)
        centre_rt, centre_tt = terrain_instance(n_robots, k, seed + 7)
        jitter = rng.uniform(1.0, 6.0, clustered)
        idx = np.arange(clustered)
        rt[:, idx] = centre_rt[:, home] + jitter
        same = home[:, None] == home[None, :]
        tt[np.ix_(idx, idx)] = np.where(same, jitter[:, None] + jitter[None, :],
                                        centre_tt[np.ix_(home, home)] + jitter[:, None]
                                        + jitter[None, :])
        np.fill_diagonal(tt, 0.0)
    shift = 1200.0
    width = rng.uniform(120.0, 300.0, n_targets) if style == "C" else \
        rng.uniform(60.0, 200.0, n_targets)
    earliest = rt.min(axis=0)
    opens = np.array([rng.uniform(earliest[t], max(earliest[t] + 1.0, shift - width[t] - 20))
                      for t in range(n_targets)])
    closes = opens + width
    demand = rng.integers(1, 6, n_targets)
    return {"rt": rt, "tt": tt, "service": 10.0, "opens": opens, "closes": closes,
            "demand": demand, "capacity": 40.0, "shift": shift}


def _windowed_ours(inst: dict[str, Any], seconds: float) -> tuple[float, float, int]:
    n_r, n_t = inst["rt"].shape
    robots = [Robot(f"r{r}", capacity=(inst["capacity"],), shift=(0.0, inst["shift"]))
              for r in range(n_r)]
    targets = [Target(f"t{t}", service_time=inst["service"],
                      time_windows=((float(inst["opens"][t]), float(inst["closes"][t])),),
                      delivery=(float(inst["demand"][t]),)) for t in range(n_t)]
    t0 = time.perf_counter()
    plan = plan_fleet(inst["rt"], inst["tt"], None, robots, targets, time_limit_s=seconds,
                      workers=WORKERS)
    return plan.total_distance, time.perf_counter() - t0, n_t - len(plan.unassigned)


def _windowed_ortools(inst: dict[str, Any], seconds: float) -> tuple[float, float, int]:
    """OR-Tools with time and capacity dimensions, guided local search for ``seconds``."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    rt, tt = inst["rt"], inst["tt"]
    n_r, n_t = rt.shape
    n = n_t + 2 * n_r
    legs = np.zeros((n, n))
    legs[:n_t, :n_t] = tt
    legs[n_t:n_t + n_r, :n_t] = rt
    scale = ORTOOLS_UNITS / legs.max()
    t0 = time.perf_counter()
    manager = pywrapcp.RoutingIndexManager(n, n_r, list(range(n_t, n_t + n_r)),
                                           list(range(n_t + n_r, n)))
    model = pywrapcp.RoutingModel(manager)
    model.SetArcCostEvaluatorOfAllVehicles(
        model.RegisterTransitMatrix(np.rint(legs * scale).astype(np.int64).tolist()))
    t_scale = 100
    service = np.zeros(n)
    service[:n_t] = inst["service"]
    timed = np.ceil((legs + service[:, None]) * t_scale).astype(np.int64)
    horizon = int(inst["shift"] * t_scale)
    model.AddDimension(model.RegisterTransitMatrix(timed.tolist()), horizon, horizon, False,
                       "time")
    time_dim = model.GetDimensionOrDie("time")
    demand = [int(d) for d in inst["demand"]] + [0] * (2 * n_r)
    model.AddDimensionWithVehicleCapacity(model.RegisterUnaryTransitVector(demand), 0,
                                          [int(inst["capacity"])] * n_r, True, "load")
    for t in range(n_t):
        index = manager.NodeToIndex(t)
        time_dim.CumulVar(index).SetRange(int(np.ceil(inst["opens"][t] * t_scale)),
                                          int(inst["closes"][t] * t_scale))
        model.AddDisjunction([index], 50 * ORTOOLS_UNITS)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(int(seconds * 1000))
    solution = model.SolveWithParameters(params)
    elapsed = time.perf_counter() - t0
    total, served = 0.0, 0
    for r in range(n_r):
        node = n_t + r
        index = solution.Value(model.NextVar(model.Start(r)))
        while not model.IsEnd(index):
            nxt = manager.IndexToNode(index)
            total += legs[node, nxt]
            served += 1
            node, index = nxt, solution.Value(model.NextVar(index))
    return total, elapsed, served


def windowed_table(seeds: int, size: tuple[int, int]) -> None:
    """Time windows and capacities: ours 5 s vs PyVRP 5 s and OR-Tools GLS 5 s."""
    header = (f"{'style':>5} {'seed':>5} " + " ".join(
        f"{c:>18} {'ms':>5}" for c in ("ours-5s", "pyvrp-5s", "ortools-gls-5s"))
        + "  vs pyvrp")
    print(header)
    print("-" * len(header))
    for style in ("R", "C", "RC"):
        for extra in range(seeds):
            seed = SEED + 500 + 100 * extra
            inst = windowed_instance(*size, seed, style)
            window = (inst["service"], inst["opens"], inst["closes"], inst["demand"],
                      inst["capacity"])
            ours = _windowed_ours(inst, 5.0)
            anchor = _pyvrp(inst["rt"], inst["tt"], "total_distance", seconds=5.0,
                            windows=window)
            ortools = _windowed_ortools(inst, 5.0)
            cells = [f"{int(res[2]):>4}/{res[0]:>12.3f} {res[1] * 1000:>5.0f}"  # type: ignore[misc]
                     for res in (ours, anchor, ortools)]
            ratio = ours[0] / anchor[0]  # type: ignore[index]
            note = "" if ours[2] == anchor[2] else "  (served differs)"  # type: ignore[misc]
            print(f"{style:>5} {seed % 10000:>5} " + " ".join(cells) + f"  {ratio:.4f}x{note}",
                  flush=True)
    print("cells: served targets / total distance; ratio: ours / pyvrp-5s total distance.")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 s anchor, first size only")
    parser.add_argument("--seeds", type=int, default=1, help="instances per size (default 1)")
    parser.add_argument("--sizes", default=None, help="e.g. 10x100,5x50 (default: all)")
    parser.add_argument("--objectives", default=",".join(OBJECTIVES))
    parser.add_argument("--windows", type=int, default=0,
                        help="seeds per style of the windowed table at the largest size")
    args = parser.parse_args(argv)
    anchor_s = 1.0 if args.quick else 5.0
    _warm_helper()
    sizes = SIZES[:1] if args.quick else SIZES
    if args.sizes:
        sizes = tuple(tuple(int(v) for v in s.split("x")) for s in args.sizes.split(","))
    objectives = tuple(args.objectives.split(","))
    columns = ("ours", "ortools-first", f"ortools-gls-{anchor_s:g}s", "vroom-l5", "pyvrp-2s",
               "pyvrp-5s", "greedy")
    header = f"{'RxT':>8} {'seed':>5} {'objective':>14} " + " ".join(
        f"{c:>15} {'ms':>5}" for c in columns) + "     gap"
    print(header)
    print("-" * len(header))
    for k, (n_r, n_t) in enumerate(sizes):
        for extra in range(args.seeds):
            seed = SEED + k + 100 * extra
            robot_to_target, target_to_target = terrain_instance(n_r, n_t, seed)
            for objective in objectives:
                _row(robot_to_target, target_to_target, objective, anchor_s, seed)
    print()
    print("cost: total distance or makespan (distance units; speed 1, no service time).")
    print("gap: ours vs the best of ortools-gls, vroom-l5 and pyvrp-2s (total_distance) or vs "
          "ortools-gls (makespan).")
    print("targets: gap median <= 0 %, worst <= +0.5 % (total_distance), <= 0 % (makespan), "
          "ours <= 2000 ms on 10x100.")
    print(f"ours: {WORKERS} processes on more than 12 targets, 1 otherwise; "
          "the anchors and VROOM run on 1 core.")
    if args.windows:
        print()
        windowed_table(args.windows, sizes[-1])


def _warm_helper() -> None:
    """Start the helper pool and import the planner (OR-Tools, PyVRP) in it: a throwaway
    plan of more than 12 targets with the helper's search in it."""
    parallel.warm(WORKERS - 1)
    rt, tt = terrain_instance(2, 20, SEED - 1)
    for method in ("pyvrp", "ortools"):
        _planner(rt, tt, "total_distance", method=method, time_limit_s=0.5, workers=WORKERS)


def _row(robot_to_target: NDArray[np.float64], target_to_target: NDArray[np.float64],
         objective: str, anchor_s: float, seed: int) -> None:
    results = [
        _planner(robot_to_target, target_to_target, objective),
        _ortools(robot_to_target, target_to_target, objective, seconds=None),
        _ortools(robot_to_target, target_to_target, objective, seconds=anchor_s),
        _vroom(robot_to_target, target_to_target, objective),
        _pyvrp(robot_to_target, target_to_target, objective, seconds=2.0),
        _pyvrp(robot_to_target, target_to_target, objective, seconds=5.0),
        _planner(robot_to_target, target_to_target, objective, method="greedy"),
    ]
    cells = [f"{'n/a':>15} {'':>5}" if res is None else f"{res[0]:>15.3f} {res[1] * 1000:>5.0f}"
             for res in results]
    ours, anchor = results[0], results[2]
    assert ours is not None and anchor is not None
    if objective == "total_distance":  # the best of OR-Tools GLS, VROOM and PyVRP 2 s
        best = min(r[0] for r in (results[2], results[3], results[4]) if r is not None)
    else:
        best = anchor[0]
    gap = 100.0 * (ours[0] - best) / best
    n_r, n_t = robot_to_target.shape
    print(f"{f'{n_r}x{n_t}':>8} {seed % 10000:>5} {objective:>14} " + " ".join(cells)
          + f" {gap:+6.2f}%", flush=True)


if __name__ == "__main__":
    main()
