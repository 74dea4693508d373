"""``/plan``: snap robots and stops, one distance matrix per robot profile, the fleet
solver, legs and their schedule.

Runs in a worker thread.  ``time_limit_ms`` bounds the matrices plus the solve: the
solver gets what the matrices left; the legs afterwards are bounded by
``compute_timeout_s``.

Two seams hold the geodesic work: :func:`_matrices` computes every distance the
solver ranks on (one matrix per profile), and :func:`_legs` builds each answered leg
(its distance and geometry).  Times are derived from the answered leg distances, so
arrivals, waiting and ends always agree with them.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.errors import InObstacle, InvalidProblem, OutsideMap, SolveTimeout
from planner.fleet import FleetPlan, Robot, Shipment, Target, plan_fleet, timeline
from planner.geodesic import SurfaceSolver
from planner.parallel import usable_cpus
from schemas.common import LineString
from schemas.plan import (
    Leg,
    PlanProfile,
    PlanRequest,
    PlanResponse,
    PlanSummary,
    RoutePlan,
    Timings,
    Unassigned,
    UnassignedReason,
)
from service.errors import Timeout, TooBig
from service.queries import point_error, profile_of, xy, xyz_list
from service.settings import Settings
from service.solvers import SolverCache
from service.workers import WorkerPool

__all__ = ["check_plan_size", "compute_plan"]

_CLASSIFY_REASON: dict[str, UnassignedReason] = {"outside_map": "outside_map",
                                                 "in_obstacle": "in_obstacle"}


def check_plan_size(request: PlanRequest, settings: Settings) -> None:
    """Refuse a plan above the configured limits before any work is queued."""
    stops = len(request.targets) + 2 * len(request.shipments)
    for what, got, limit in (
        ("max_plan_robots", len(request.robots), settings.max_plan_robots),
        ("max_plan_targets", stops, settings.max_plan_targets),
        ("max_time_limit_ms", request.time_limit_ms, settings.max_time_limit_ms),
    ):
        if got > limit:
            raise TooBig(f"{what.removeprefix('max_').replace('_', ' ')}: {got} is above the "
                         f"limit {limit}", {"limit": what, "max": limit, "got": got})


@dataclass(frozen=True)
class _Stop:
    """A place a robot serves: a target, or one end of a shipment."""

    id: str  # target id, or "<shipment>:pickup" / "<shipment>:delivery"
    location: list[float]
    service_time: float
    time_windows: list[list[float]]
    priority: int = 0
    skills: frozenset[str] = frozenset()
    delivery: tuple[float, ...] = ()
    pickup: tuple[float, ...] = ()
    shipment: int = -1  # index into request.shipments, -1 for a target


def _stops(request: PlanRequest) -> list[_Stop]:
    """Targets in request order, then each shipment's pickup and delivery."""
    out = [_Stop(t.id, list(t.location), t.service_time, [list(w) for w in t.time_windows],
                 t.priority, frozenset(t.skills), tuple(t.delivery), tuple(t.pickup))
           for t in request.targets]
    for k, s in enumerate(request.shipments):
        for end, step in (("pickup", s.pickup), ("delivery", s.delivery)):
            out.append(_Stop(f"{s.id}:{end}", list(step.location), step.service_time,
                             [list(w) for w in step.time_windows], s.priority,
                             frozenset(s.skills), shipment=k))
    return out


@dataclass(frozen=True)
class _Points:
    """Every point the plan needs, snapped onto the surfaces."""

    starts: NDArray[np.float64]  # (R, 3) on each robot's profile surface
    ends: list[NDArray[np.float64] | None]  # per robot, (3,) or None (open route)
    stops: NDArray[np.float64]  # (S', 3) the stops that lie on the map's passable surface
    valid: list[int]  # index into _stops(request) of each of those
    rejected: dict[int, UnassignedReason]  # stop index -> outside_map / in_obstacle
    # per profile: (S', 3) the stops snapped on that surface, nan where it closes them
    on_profile: list[NDArray[np.float64]] = field(default_factory=list)


def compute_plan(solvers: SolverCache, request: PlanRequest, *, started: float,
                 geometry_timeout_s: float, pool: WorkerPool,
                 plan_workers: int = 1) -> PlanResponse:
    """Solve ``request``; ``started`` is the ``time.monotonic()`` of its arrival.

    The time limit runs from arrival, not counting the preparation of the solvers
    (the map's and each robot profile's) when the cache had to build them, nor the
    start of the solver process (a cold cache is not the request's solving time).
    The fleet solve runs in ``pool``'s process pool: the engines hold the GIL for
    their whole time limit.  It may use ``plan_workers`` processes when this plan is
    the only computation in flight and the cores allow (under load a second search
    would only slow the others).
    """
    before = time.monotonic()
    profiles, robot_profile = _profiles(request)
    surfaces = [solvers.get(request.map_id, profile_of(spec)) for spec in profiles]
    pool.warm_processes()
    deadline = started + (time.monotonic() - before) + request.time_limit_ms / 1000.0
    t0 = time.perf_counter()
    stops = _stops(request)
    pts = _snap(surfaces, robot_profile, request, stops)
    r2t, t2t, t2e = _matrices(surfaces, robot_profile, request, pts, deadline)
    matrix_ms = (time.perf_counter() - t0) * 1000.0
    remaining = deadline - time.monotonic()
    if remaining <= 0:
        raise Timeout(f"the distance matrix alone took {matrix_ms:.0f} ms of the "
                      f"{request.time_limit_ms} ms time limit",
                      {"reason": "time_limit", "phase": "matrix", "matrix_ms": matrix_ms})
    rejected_ids = {stops[i].id for i in pts.rejected}
    for r in request.robots:
        for fid in r.fixed:
            if fid in rejected_ids:
                raise InvalidProblem(f"robot {r.id!r}: fixed target {fid!r} is not on the "
                                     "map's passable surface", {"robot": r.id, "field": "fixed",
                                                                "target": fid})
    robots = [Robot(id=r.id, speed=r.speed, max_targets=r.max_targets,
                    max_distance=r.max_distance, skills=frozenset(r.skills),
                    has_end=pts.ends[i] is not None, profile=robot_profile[i],
                    shift=None if r.shift is None else (r.shift[0], r.shift[1]),
                    capacity=tuple(r.capacity), fixed=tuple(r.fixed))
              for i, r in enumerate(request.robots)]
    targets = [Target(id=stops[i].id, service_time=stops[i].service_time,
                      priority=stops[i].priority, skills=stops[i].skills,
                      time_windows=tuple((w[0], w[1]) for w in stops[i].time_windows),
                      delivery=stops[i].delivery, pickup=stops[i].pickup) for i in pts.valid]
    position = {i: k for k, i in enumerate(pts.valid)}
    shipments = []
    for k, s in enumerate(request.shipments):
        ends = [i for i, stop in enumerate(stops) if stop.shipment == k]
        if all(i in position for i in ends):
            shipments.append(Shipment(id=s.id, pickup=position[ends[0]],
                                      delivery=position[ends[1]], amount=tuple(s.amount)))
    t1 = time.perf_counter()
    alone = pool.in_flight <= 1
    workers = max(1, min(plan_workers, usable_cpus())) if alone else 1
    fleet = pool.in_process(plan_fleet, r2t, t2t, t2e, robots, targets,
                            objective=request.objective, time_limit_s=remaining, seed=0,
                            workers=workers, shipments=shipments)
    solve_ms = (time.perf_counter() - t1) * 1000.0
    t2 = time.perf_counter()
    routes = _routes(surfaces, robot_profile, profiles, request, stops, pts, fleet, r2t, t2t,
                     t2e, deadline=time.monotonic() + geometry_timeout_s)
    geometry_ms = (time.perf_counter() - t2) * 1000.0
    unassigned = _unassigned(request, stops, pts, fleet)
    return PlanResponse(
        map_id=request.map_id, objective=request.objective, method=request.method,
        routes=routes, unassigned=unassigned,
        summary=PlanSummary(
            total_distance=float(sum(r.distance for r in routes)),
            makespan=float(max((r.duration for r in routes), default=0.0)),
            assigned=sum(len(r.targets) for r in fleet.routes),
            unassigned=len(unassigned),
            timings_ms=Timings(matrix=matrix_ms, solve=solve_ms, geometry=geometry_ms),
        ),
    )


def _profiles(request: PlanRequest) -> tuple[list[PlanProfile | None], list[int]]:
    """The surfaces the plan uses (index 0: the map as stored; then each profile a robot
    names, in the order of ``request.profiles``) and each robot's index into them."""
    named = {r.profile for r in request.robots if r.profile is not None}
    specs: list[PlanProfile | None] = [None]
    index: dict[str, int] = {}
    for spec in request.profiles:
        if spec.id in named:
            index[spec.id] = len(specs)
            specs.append(spec)
    return specs, [0 if r.profile is None else index[r.profile] for r in request.robots]


def _snap(surfaces: list[SurfaceSolver], robot_profile: list[int], request: PlanRequest,
          stops: list[_Stop]) -> _Points:
    n_r = len(request.robots)
    starts = np.zeros((n_r, 3))
    ends: list[NDArray[np.float64] | None] = [None] * n_r
    for p, solver in enumerate(surfaces):
        mine = [i for i in range(n_r) if robot_profile[i] == p]
        if not mine:
            continue
        own = None if p == 0 else surfaces[0]
        starts[mine] = _locate_robots(solver, request, "start", mine, own)
        with_end = [i for i in mine if request.robots[i].end is not None]
        if with_end:
            snapped = _locate_robots(solver, request, "end", with_end, own)
            for k, i in enumerate(with_end):
                ends[i] = snapped[k]
    for i, r in enumerate(request.robots):
        if r.return_to_start:
            ends[i] = starts[i]
    valid: list[int] = []
    rejected: dict[int, UnassignedReason] = {}
    located = np.zeros((0, 3))
    if stops:
        raw, status = surfaces[0].classify(xy([s.location for s in stops]))
        bad_shipments = {stops[i].shipment for i, st in enumerate(status)
                         if st != "ok" and stops[i].shipment >= 0}
        for i, st in enumerate(status):
            if st == "ok" and stops[i].shipment not in bad_shipments:
                valid.append(i)
            elif st == "ok":  # the shipment's other end is off the surface
                other = next(j for j, s in enumerate(stops)
                             if s.shipment == stops[i].shipment and j != i)
                rejected[i] = _CLASSIFY_REASON.get(status[other], "outside_map")
            else:
                rejected[i] = _CLASSIFY_REASON.get(st, "outside_map")
        located = np.asarray(raw, dtype=np.float64)[valid].reshape(-1, 3)
    on_profile = [located]
    for solver in surfaces[1:]:
        if not valid:
            on_profile.append(located)
            continue
        raw, status = solver.classify(xy([stops[i].location for i in valid]))
        pts = np.asarray(raw, dtype=np.float64).reshape(-1, 3).copy()
        pts[[st != "ok" for st in status]] = np.nan
        on_profile.append(pts)
    return _Points(starts=starts, ends=ends, stops=located, valid=valid, rejected=rejected,
                   on_profile=on_profile)


def _locate_robots(solver: SurfaceSolver, request: PlanRequest, which: str,
                   indices: list[int], own: SurfaceSolver | None) -> NDArray[np.float64]:
    raw = [getattr(request.robots[i], which) for i in indices]
    try:
        return np.asarray(solver.locate(xy(raw)), dtype=np.float64).reshape(-1, 3)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        k = detail.get("index")
        k = k if isinstance(k, int) and 0 <= k < len(indices) else 0
        robot = request.robots[indices[k]].id
        point = xy(raw)[k]
        closed = isinstance(exc, InObstacle) and own is not None and \
            own.classify(point[None, :2])[1][0] == "ok"
        raise point_error(exc, f"robot {robot!r} {which}", point,
                          {**detail, "index": indices[k], "robot": robot, "field": which},
                          profile_closed=closed) from None


def _matrices(surfaces: list[SurfaceSolver], robot_profile: list[int], request: PlanRequest,
              pts: _Points, deadline: float
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Every distance the solver ranks on: per profile one matrix from its robots'
    starts and the stops to the stops and its robots' ends.

    Returns ``robot_to_target (R, S)``, ``target_to_target (P, S, S)`` (``inf`` into
    and out of a stop the profile closes) and ``target_to_end (S, R)`` or None.
    """
    n_r, n_s = len(request.robots), len(pts.valid)
    r2t = np.full((n_r, n_s), np.inf)
    t2t = np.full((len(surfaces), n_s, n_s), np.inf)
    t2e = np.full((n_s, n_r), np.inf)
    for p, solver in enumerate(surfaces):
        mine = [i for i in range(n_r) if robot_profile[i] == p]
        if not mine and p > 0:
            continue
        on = np.flatnonzero(~np.isnan(pts.on_profile[p][:, 0])) if n_s else np.zeros(0, int)
        here = pts.on_profile[p][on]
        with_end = [i for i in mine if pts.ends[i] is not None]
        sources = np.vstack([pts.starts[mine].reshape(-1, 3), here]).reshape(-1, 3)
        ends = [e.reshape(1, 3) for e in (pts.ends[i] for i in with_end) if e is not None]
        destinations = np.vstack([here, *ends]).reshape(-1, 3)
        if not len(destinations) or not len(sources):
            continue
        try:
            # allocation needs ranking-quality distances: the fast effort (true surface
            # paths, usually exact); the answered legs are routed by _legs
            dist = solver.matrix(sources, destinations, method=request.method,
                                 deadline=deadline, effort="fast")
        except SolveTimeout:
            raise Timeout(f"the distance matrix did not finish within the "
                          f"{request.time_limit_ms} ms time limit",
                          {"reason": "time_limit", "phase": "matrix"}) from None
        full = np.asarray(dist, dtype=np.float64).reshape(len(sources), len(destinations))
        k = len(mine)
        rows = np.asarray(mine, dtype=np.int64)
        r2t[np.ix_(rows, on)] = full[:k, :on.size]
        t2t[p][np.ix_(on, on)] = full[k:, :on.size]
        for j, i in enumerate(with_end):
            t2e[on, i] = full[k:, on.size + j]
    return r2t, t2t, (t2e if any(e is not None for e in pts.ends) else None)


def _legs(solver: SurfaceSolver, points: list[NDArray[np.float64]], dists: list[float],
          request: PlanRequest, deadline: float
          ) -> list[tuple[float, LineString | None]]:
    """Distance and geometry of each answered leg ``points[k] -> points[k + 1]``.

    ``dists`` are the matrix distances; with geometry each leg is routed on the robot's
    surface and the shorter of the two is answered.
    """
    out: list[tuple[float, LineString | None]] = []
    for k in range(len(points) - 1):
        geometry = None
        distance = dists[k]
        if request.geometry:
            if time.monotonic() > deadline:
                raise Timeout("building the route geometry took too long",
                              {"reason": "time_bound", "phase": "geometry"})
            path = solver.route(points[k], points[k + 1], method=request.method)
            geometry = LineString(coordinates=xyz_list(path.points))
            distance = min(distance, float(path.distance))
        out.append((distance, geometry))
    return out


def _routes(surfaces: list[SurfaceSolver], robot_profile: list[int],
            profiles: list[PlanProfile | None],
            request: PlanRequest, stops: list[_Stop], pts: _Points, fleet: FleetPlan,
            r2t: NDArray[np.float64], t2t: NDArray[np.float64],
            t2e: NDArray[np.float64] | None, *, deadline: float) -> list[RoutePlan]:
    out: list[RoutePlan] = []
    for r, plan in enumerate(fleet.routes):
        robot = request.robots[r]
        p = robot_profile[r]
        order = list(plan.target_indices)
        names = [robot.id, *plan.targets]
        on = pts.on_profile[p]
        points = [pts.starts[r], *[on[t] for t in order]]
        dists = [float(r2t[r, order[0]])] if order else []
        dists += [float(t2t[p, a, b]) for a, b in itertools.pairwise(order)]
        end = pts.ends[r]
        if order and end is not None and t2e is not None:
            names.append(f"{robot.id}:end")
            points.append(end)
            dists.append(float(t2e[order[-1], r]))
        built = _legs(surfaces[p], points, dists, request, deadline) if order else []
        service = [stops[pts.valid[t]].service_time for t in order]
        windows = [stops[pts.valid[t]].time_windows for t in order]
        shift = (0.0, float("inf")) if robot.shift is None else robot.shift
        start, finish, arrival, waiting = timeline([d for d, _ in built], robot.speed, service,
                                                   windows, shift[0], shift[1])
        loads = [list(s.load) for s in plan.stops]
        final = loads[-1] if loads else []
        legs = [Leg(from_=names[k], to=names[k + 1], distance=d, geometry=g,
                    arrival=float(arrival[k]) if k < len(order) else finish,
                    waiting=float(waiting[k]) if k < len(order) else 0.0,
                    load=loads[k] if k < len(order) else final)
                for k, (d, g) in enumerate(built)]
        distance = float(sum(leg.distance for leg in legs))
        spec = profiles[p]
        out.append(RoutePlan(robot=robot.id, targets=list(plan.targets), distance=distance,
                             duration=float(finish - start), legs=legs, start_time=start,
                             end_time=finish, profile=None if spec is None else spec.id))
    return out


def _unassigned(request: PlanRequest, stops: list[_Stop], pts: _Points,
                fleet: FleetPlan) -> list[Unassigned]:
    """Targets in request order, then shipments (by shipment id), each with its reason."""
    index = {s.id: i for i, s in enumerate(stops)}
    reasons: dict[int, UnassignedReason] = dict(pts.rejected)
    for stop_id, reason in fleet.unassigned:
        reasons[index[stop_id]] = reason  # type: ignore[assignment]
    out = []
    named: Callable[[int], str] = lambda i: request.shipments[stops[i].shipment].id  # noqa: E731
    seen: set[int] = set()
    for i in sorted(reasons):
        if stops[i].shipment < 0:
            out.append(Unassigned(target=stops[i].id, reason=reasons[i]))
        elif stops[i].shipment not in seen:
            seen.add(stops[i].shipment)
            out.append(Unassigned(target=named(i), reason=reasons[i]))
    return out
