"""``/plan``: snap robots and targets, one distance matrix, the fleet solver, leg geometry.

Runs in a worker thread.  ``time_limit_ms`` bounds the matrix plus the solve: the
solver gets what the matrix left; the geometry of the legs afterwards is bounded by
``compute_timeout_s``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.errors import InObstacle, OutsideMap, SolveTimeout
from planner.fleet import FleetPlan, Robot, Target, plan_fleet
from planner.geodesic import SurfaceSolver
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
from service.queries import point_error, xy, xyz_list
from service.settings import Settings
from service.solvers import SolverCache
from service.workers import WorkerPool

__all__ = ["check_plan_size", "compute_plan"]

_CLASSIFY_REASON: dict[str, UnassignedReason] = {"outside_map": "outside_map",
                                                 "in_obstacle": "in_obstacle"}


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
                 geometry_timeout_s: float, pool: WorkerPool,
                 plan_workers: int = 1) -> PlanResponse:
    """Solve ``request``; ``started`` is the ``time.monotonic()`` of its arrival.

    The time limit runs from arrival, not counting the preparation of the map's solver
    when the cache had to build it, nor the start of the solver process (a cold cache
    is not the request's solving time).  The fleet solve runs in ``pool``'s process
    pool: OR-Tools holds the GIL for its whole time limit.  It may use
    ``plan_workers`` processes when this plan is the only computation in flight
    and the cores allow (under load a second search would only slow the others).
    """
    before = time.monotonic()
    solver = solvers.get(request.map_id)
    pool.warm_processes()
    deadline = started + (time.monotonic() - before) + request.time_limit_ms / 1000.0
    t0 = time.perf_counter()
    pts = _snap(solver, request)
    r2t, t2t, t2e = _distances(solvers, solver, request, pts, deadline)
    matrix_ms = (time.perf_counter() - t0) * 1000.0
    remaining = deadline - time.monotonic()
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
    t1 = time.perf_counter()
    alone = pool.in_flight <= 1
    workers = max(1, min(plan_workers, usable_cpus())) if alone else 1
    fleet = pool.in_process(plan_fleet, r2t, t2t, t2e, robots, targets,
                            objective=request.objective, time_limit_s=remaining, seed=0,
                            workers=workers)
    solve_ms = (time.perf_counter() - t1) * 1000.0
    t2 = time.perf_counter()
    routes = _routes(solver, request, pts, fleet, r2t, t2t, t2e,
                     deadline=time.monotonic() + geometry_timeout_s)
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


def _distances(solvers: SolverCache, solver: SurfaceSolver, request: PlanRequest, pts: _Points,
               deadline: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """One matrix from starts + targets to targets + ends, sliced for the fleet solver."""
    n_r, n_t = len(request.robots), len(pts.valid)
    end_robots = [i for i, e in enumerate(pts.ends) if e is not None]
    end_points = [pts.ends[i] for i in end_robots]
    sources = np.vstack([pts.starts, pts.targets]).reshape(-1, 3)
    destinations = np.vstack([pts.targets, *[e.reshape(1, 3) for e in end_points if e is not None]]
                             ).reshape(-1, 3)
    if len(destinations):
        try:
            # allocation needs ranking-quality distances: the fast effort (true surface
            # paths, usually exact); legs with geometry are then routed exactly
            dist = solvers.matrix(request.map_id, solver, sources, destinations,
                                  method=request.method, deadline=deadline, effort="fast")
        except SolveTimeout:
            raise Timeout(f"the distance matrix did not finish within the "
                          f"{request.time_limit_ms} ms time limit",
                          {"reason": "time_limit", "phase": "matrix"}) from None
        full = np.asarray(dist, dtype=np.float64).reshape(len(sources), len(destinations))
    else:
        full = np.zeros((len(sources), 0))
    r2t = full[:n_r, :n_t]
    t2t = full[n_r:, :n_t]
    if not end_robots:
        return r2t, t2t, None
    t2e = np.zeros((n_t, n_r))
    for k, i in enumerate(end_robots):
        t2e[:, i] = full[n_r:, n_t + k]
    return r2t, t2t, t2e


def _routes(solver: SurfaceSolver, request: PlanRequest, pts: _Points, fleet: FleetPlan,
            r2t: NDArray[np.float64], t2t: NDArray[np.float64],
            t2e: NDArray[np.float64] | None, *, deadline: float) -> list[RoutePlan]:
    out: list[RoutePlan] = []
    for r, plan in enumerate(fleet.routes):
        robot = request.robots[r]
        order = list(plan.target_indices)
        legs: list[Leg] = []
        if order:
            names = [robot.id, *plan.targets]
            points = [pts.starts[r], *[pts.targets[t] for t in order]]
            dists = [float(r2t[r, order[0]]),
                     *[float(t2t[a, b]) for a, b in itertools.pairwise(order)]]
            end = pts.ends[r]
            if end is not None and t2e is not None:
                names.append(f"{robot.id}:end")
                points.append(end)
                dists.append(float(t2e[order[-1], r]))
            for k in range(len(names) - 1):
                geometry = None
                if request.geometry:
                    if time.monotonic() > deadline:
                        raise Timeout("building the route geometry took too long",
                                      {"reason": "time_bound", "phase": "geometry"})
                    path = solver.route(points[k], points[k + 1], method=request.method)
                    geometry = LineString(coordinates=xyz_list(path.points))
                    dists[k] = min(dists[k], float(path.distance))
                legs.append(Leg(from_=names[k], to=names[k + 1], distance=dists[k],
                                geometry=geometry))
        distance = float(sum(leg.distance for leg in legs)) if legs else float(plan.distance)
        service = sum(request.targets[pts.valid[t]].service_time for t in order)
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
