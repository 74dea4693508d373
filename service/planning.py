"""``/plan``: snap robots and targets, one bounded distance matrix, the fleet solver, exact legs.

Runs in a worker thread.  ``time_limit_ms`` bounds the whole answer: the matrix gets
part of it (its exact searches stop early when they must), the fleet solver what is
left less a reserve for the legs, and every leg of the answer is then made exact
(with its geometry when asked).

The fleet solver ranks on certified upper bounds of the surface distances
(:meth:`planner.geodesic.SurfaceSolver.bounded_matrix`): exact for each point's nearest
others, the traditional Dijkstra or chains of known pairs beyond.  A plan that keeps
``max_distance`` on upper bounds keeps it on the exact lengths, and every distance the
answer reports is exact.
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner import cancel
from planner.errors import InObstacle, OutsideMap, SolveTimeout
from planner.fleet import FleetPlan, Robot, Target, plan_fleet
from planner.geodesic import SurfacePath, SurfaceSolver
from planner.parallel import usable_cpus
from schemas.common import LineString
from schemas.plan import (
    Leg,
    PlanRequest,
    PlanResponse,
    PlanSummary,
    RoutePlan,
    Timings,
    Unassigned,
    UnassignedReason,
)
from service.errors import Timeout, TooBig
from service.progress import NO_PROGRESS, Progress
from service.queries import point_error, xy, xyz_list
from service.settings import Settings
from service.solvers import SolverCache
from service.workers import WorkerPool

__all__ = ["check_plan_size", "compute_plan"]

_CLASSIFY_REASON: dict[str, UnassignedReason] = {"outside_map": "outside_map",
                                                 "in_obstacle": "in_obstacle"}
# Shares of the time limit: the matrix's exact searches stop after _EXACT_SHARE of it,
# the fleet solver leaves _LEG_RESERVE of it to the exact legs, which may run
# _LEG_SLACK past the limit (the contract allows 10 %).
_EXACT_SHARE = 0.3
_LEG_RESERVE = 0.15
_LEG_SLACK = 0.05
_NEIGHBOURS = 8  # each point's nearest others searched exactly for the ranking


def check_plan_size(request: PlanRequest, settings: Settings) -> None:
    """Refuse a plan above the configured limits before any work is queued."""
    for what, got, limit in (
        ("max_plan_robots", len(request.robots), settings.max_plan_robots),
        ("max_plan_targets", len(request.targets), settings.max_plan_targets),
        ("max_time_limit_ms", request.time_limit_ms, settings.max_time_limit_ms),
    ):
        if got > limit:
            raise TooBig(f"{what.removeprefix('max_').replace('_', ' ')}: {got} is above the "
                         f"limit {limit}", {"limit": what, "max": limit, "got": got})


@dataclass(frozen=True)
class _Points:
    """Every point the plan needs, snapped onto the surface."""

    starts: NDArray[np.float64]  # (R, 3)
    ends: list[NDArray[np.float64] | None]  # per robot, (3,) or None (open route)
    targets: NDArray[np.float64]  # (T', 3) the targets that lie on the passable surface
    valid: list[int]  # request index of each of those targets
    rejected: dict[int, UnassignedReason]  # request index -> outside_map / in_obstacle


def compute_plan(solvers: SolverCache, request: PlanRequest, *, started: float,
                 pool: WorkerPool, plan_workers: int = 1,
                 progress: Progress = NO_PROGRESS) -> PlanResponse:
    """Solve ``request``; ``started`` is the ``time.monotonic()`` of its arrival.

    The time limit runs from arrival, not counting the preparation of the map's solver
    when the cache had to build it, nor the start of the solver process (a cold cache
    is not the request's solving time).  The fleet solve runs in ``pool``'s process
    pool: OR-Tools holds the GIL for its whole time limit.  It may use
    ``plan_workers`` processes when this plan is the only computation in flight
    and the cores allow (under load a second search would only slow the others).
    ``progress`` hears of the phases ``preparing``, ``matrix``, ``solving`` and
    ``geometry``.
    """
    progress.phase("preparing")
    before = time.monotonic()
    solver = solvers.get(request.map_id)
    pool.warm_processes()
    limit_s = request.time_limit_ms / 1000.0
    deadline = started + (time.monotonic() - before) + limit_s
    progress.phase("matrix")
    t0 = time.perf_counter()
    pts = _snap(solver, request)
    r2t, t2t, t2e, exact = _distances(solver, request, pts, deadline)
    matrix_ms = (time.perf_counter() - t0) * 1000.0
    remaining = deadline - time.monotonic() - _LEG_RESERVE * limit_s
    if remaining <= 0:
        raise Timeout(f"the distance matrix alone took {matrix_ms:.0f} ms of the "
                      f"{request.time_limit_ms} ms time limit",
                      {"reason": "time_limit", "phase": "matrix", "matrix_ms": matrix_ms})
    robots = [Robot(id=r.id, speed=r.speed, max_targets=r.max_targets,
                    max_distance=r.max_distance, skills=frozenset(r.skills),
                    has_end=pts.ends[i] is not None) for i, r in enumerate(request.robots)]
    targets = [Target(id=request.targets[i].id, service_time=request.targets[i].service_time,
                      priority=request.targets[i].priority,
                      skills=frozenset(request.targets[i].skills)) for i in pts.valid]
    progress.phase("solving", expected_s=remaining)
    t1 = time.perf_counter()
    alone = pool.in_flight <= 1
    workers = max(1, min(plan_workers, usable_cpus())) if alone else 1
    fleet = pool.in_process(plan_fleet, r2t, t2t, t2e, robots, targets,
                            objective=request.objective, time_limit_s=remaining, seed=0,
                            workers=workers)
    solve_ms = (time.perf_counter() - t1) * 1000.0
    progress.phase("geometry")
    t2 = time.perf_counter()
    routes = _routes(solver, request, pts, fleet, r2t, t2t, t2e, exact,
                     deadline=max(deadline, time.monotonic()) + _LEG_SLACK * limit_s,
                     progress=progress)
    geometry_ms = (time.perf_counter() - t2) * 1000.0
    return PlanResponse(
        map_id=request.map_id, objective=request.objective, method=request.method,
        routes=routes, unassigned=_unassigned(request, pts, fleet),
        summary=PlanSummary(
            total_distance=float(sum(r.distance for r in routes)),
            makespan=float(max((r.duration for r in routes), default=0.0)),
            assigned=sum(len(r.targets) for r in fleet.routes),
            unassigned=len(fleet.unassigned) + len(pts.rejected),
            timings_ms=Timings(matrix=matrix_ms, solve=solve_ms, geometry=geometry_ms),
        ),
    )


def _snap(solver: SurfaceSolver, request: PlanRequest) -> _Points:
    starts = _locate_robots(solver, request, "start")
    ends: list[NDArray[np.float64] | None] = [None] * len(request.robots)
    with_end = [i for i, r in enumerate(request.robots) if r.end is not None]
    if with_end:
        snapped = _locate_robots(solver, request, "end", with_end)
        for k, i in enumerate(with_end):
            ends[i] = snapped[k]
    for i, r in enumerate(request.robots):
        if r.return_to_start:
            ends[i] = starts[i]
    valid: list[int] = []
    rejected: dict[int, UnassignedReason] = {}
    targets = np.zeros((0, 3))
    if request.targets:
        located, status = solver.classify(xy([t.location for t in request.targets]))
        for i, s in enumerate(status):
            if s == "ok":
                valid.append(i)
            else:
                rejected[i] = _CLASSIFY_REASON.get(s, "outside_map")
        targets = np.asarray(located, dtype=np.float64)[valid].reshape(-1, 3)
    return _Points(starts=starts, ends=ends, targets=targets, valid=valid, rejected=rejected)


def _locate_robots(solver: SurfaceSolver, request: PlanRequest, which: str,
                   indices: list[int] | None = None) -> NDArray[np.float64]:
    idx = list(range(len(request.robots))) if indices is None else indices
    raw = [getattr(request.robots[i], which) for i in idx]
    try:
        return np.asarray(solver.locate(xy(raw)), dtype=np.float64).reshape(-1, 3)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        k = detail.get("index")
        robot = request.robots[idx[k]].id if isinstance(k, int) and 0 <= k < len(idx) else None
        point = xy(raw)[k if isinstance(k, int) else 0]
        raise point_error(exc, f"robot {robot!r} {which}", point,
                          {**detail, "robot": robot, "field": which}) from None


def _distances(solver: SurfaceSolver, request: PlanRequest, pts: _Points, deadline: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None,
                          NDArray[np.bool_]]:
    """Upper bounds from starts + targets to targets + ends, sliced for the fleet solver.

    Also answers which entries of the points' matrix (starts, targets, ends) are exact.
    """
    n_r, n_t = len(request.robots), len(pts.valid)
    end_robots = [i for i, e in enumerate(pts.ends) if e is not None]
    end_points = [e.reshape(1, 3) for e in pts.ends if e is not None]
    points = np.vstack([pts.starts, pts.targets, *end_points]).reshape(-1, 3)
    try:
        if request.method == "dijkstra":
            full = solver.matrix(points, method="dijkstra", deadline=deadline)
            exact = np.ones(full.shape, dtype=bool)
        else:
            now = time.monotonic()
            bounded = solver.bounded_matrix(
                points, neighbours=_NEIGHBOURS, deadline=deadline,
                exact_until=now + _EXACT_SHARE * max(deadline - now, 0.0))
            full, exact = bounded.upper, bounded.exact
    except SolveTimeout:
        raise Timeout(f"the distance matrix did not finish within the "
                      f"{request.time_limit_ms} ms time limit",
                      {"reason": "time_limit", "phase": "matrix"}) from None
    r2t = full[:n_r, n_r:n_r + n_t]
    t2t = full[n_r:n_r + n_t, n_r:n_r + n_t]
    if not end_robots:
        return r2t, t2t, None, exact
    t2e = np.zeros((n_t, n_r))
    for k, i in enumerate(end_robots):
        t2e[:, i] = full[n_r:n_r + n_t, n_r + n_t + k]
    return r2t, t2t, t2e, exact


def _routes(solver: SurfaceSolver, request: PlanRequest, pts: _Points, fleet: FleetPlan,
            r2t: NDArray[np.float64], t2t: NDArray[np.float64],
            t2e: NDArray[np.float64] | None, exact: NDArray[np.bool_], *,
            deadline: float, progress: Progress = NO_PROGRESS) -> list[RoutePlan]:
    """Every route's legs with exact distances (and geometry when asked).

    ``exact`` is :func:`_distances`' mask over the points (starts, targets, ends): a
    leg ranked on an upper bound is searched exactly here; with geometry every leg is
    routed, which answers its exact length too.
    """
    n_r, n_t = len(request.robots), len(pts.valid)
    end_node = {i: n_r + n_t + k for k, i in enumerate(
        [i for i, e in enumerate(pts.ends) if e is not None])}
    plans: list[tuple[list[str], list[NDArray[np.float64]], list[int], list[float]]] = []
    for r, plan in enumerate(fleet.routes):
        robot = request.robots[r]
        order = list(plan.target_indices)
        names: list[str] = []
        points: list[NDArray[np.float64]] = []
        nodes: list[int] = []
        dists: list[float] = []
        if order:
            names = [robot.id, *plan.targets]
            points = [pts.starts[r], *[pts.targets[t] for t in order]]
            nodes = [r, *[n_r + t for t in order]]
            dists = [float(r2t[r, order[0]]),
                     *[float(t2t[a, b]) for a, b in itertools.pairwise(order)]]
            end = pts.ends[r]
            if end is not None and t2e is not None:
                names.append(f"{robot.id}:end")
                points.append(end)
                nodes.append(end_node[r])
                dists.append(float(t2e[order[-1], r]))
        plans.append((names, points, nodes, dists))
    geometry: dict[tuple[int, int], LineString] = {}
    if request.geometry:
        hops = [(r, k) for r, (_, points, _, _) in enumerate(plans)
                for k in range(len(points) - 1)]
        token = cancel.current().child(deadline)
        routed = itertools.count(1)

        def route(leg: tuple[int, int]) -> SurfacePath:
            r, k = leg
            with cancel.scope(token):
                path = solver.route(plans[r][1][k], plans[r][1][k + 1], method=request.method)
            progress.advance(next(routed) / max(len(hops), 1))
            return path

        try:
            # the searches release the GIL: the legs are routed side by side
            with ThreadPoolExecutor(max_workers=max(1, min(solver.threads, len(hops)))) as run:
                paths = list(run.map(route, hops))
        except SolveTimeout:
            raise Timeout("building the route geometry took too long",
                          {"reason": "time_limit", "phase": "geometry"}) from None
        finally:
            token.close()
        for (r, k), path in zip(hops, paths, strict=True):
            geometry[r, k] = LineString(coordinates=xyz_list(path.points))
            plans[r][3][k] = float(path.distance)
    elif request.method != "dijkstra":
        todo = [(r, k) for r, (_, _, nodes, _) in enumerate(plans)
                for k in range(len(nodes) - 1) if not exact[nodes[k], nodes[k + 1]]]
        if todo:
            a = np.array([plans[r][1][k] for r, k in todo])
            b = np.array([plans[r][1][k + 1] for r, k in todo])
            try:
                values = solver.pair_distances(a, b, deadline=deadline)
            except SolveTimeout:
                raise Timeout("making the legs exact took too long",
                              {"reason": "time_limit", "phase": "legs"}) from None
            for (r, k), value in zip(todo, values.tolist(), strict=True):
                plans[r][3][k] = value
    out: list[RoutePlan] = []
    for r, plan in enumerate(fleet.routes):
        robot = request.robots[r]
        names, _, _, dists = plans[r]
        legs = [Leg(from_=names[k], to=names[k + 1], distance=dists[k],
                    geometry=geometry.get((r, k))) for k in range(len(names) - 1)]
        distance = float(sum(leg.distance for leg in legs)) if legs else float(plan.distance)
        service = sum(request.targets[pts.valid[t]].service_time for t in plan.target_indices)
        duration = distance / robot.speed + service if legs else float(plan.duration)
        out.append(RoutePlan(robot=robot.id, targets=list(plan.targets),
                             distance=distance, duration=duration, legs=legs))
    return out


def _unassigned(request: PlanRequest, pts: _Points, fleet: FleetPlan) -> list[Unassigned]:
    index = {t.id: i for i, t in enumerate(request.targets)}
    reasons: dict[int, UnassignedReason] = dict(pts.rejected)
    for target_id, reason in fleet.unassigned:
        reasons[index[target_id]] = reason  # type: ignore[assignment]
    return [Unassigned(target=request.targets[i].id, reason=reasons[i]) for i in sorted(reasons)]
