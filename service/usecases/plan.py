"""``/plan``: snap robots and stops, one bounded distance matrix per robot profile, the
fleet solver, exact legs and their schedule.

Runs in a worker thread.  ``time_limit_ms`` bounds the whole answer: the matrices get
part of it (their exact searches stop early when they must), the fleet solver what is
left less a reserve for the legs, and every leg of the answer is then made exact (with
its geometry when asked), up to 5 % past the limit.

The fleet solver ranks on certified upper bounds of the surface distances
(:meth:`planner.geodesic.SurfaceSolver.bounded_matrix`): exact for each point's nearest
others, the traditional Dijkstra or chains of known pairs beyond.  A plan that keeps
``max_distance``, windows and shifts on upper bounds keeps them on the exact lengths,
and every distance the answer reports is exact.

Two seams hold the geodesic work: :func:`_matrices` computes every distance the
solver ranks on (one matrix per profile), and :func:`_legs` makes the answered legs
exact (their distance and geometry).  Times are derived from the answered leg
distances, so arrivals, waiting and ends always agree with them.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner import cancel
from planner.errors import InObstacle, InvalidProblem, OutsideMap, SolveTimeout
from planner.fleet import FleetPlan, Robot, Shipment, Target, plan_fleet, timeline
from planner.geodesic import SurfacePath, SurfaceSolver
from planner.geodesic.elevation import Elevation, path_elevation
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
from schemas.terrain import SnappedPoint
from service.compute.progress import NO_PROGRESS, Progress
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.core.errors import Timeout, TooBig
from service.core.settings import Settings
from service.usecases.budget import EXACT_SHARE, LEG_RESERVE, LEG_SLACK, legs_needed_ms, needed_ms
from service.usecases.geo import plan_answer, plan_in_frame, request_view
from service.usecases.paths import point_error, profile_of, xy, xyz_list

__all__ = ["EXACT_NEIGHBOURS", "check_plan_size", "compute_plan"]

_CLASSIFY_REASON: dict[str, UnassignedReason] = {"outside_map": "outside_map",
                                                 "in_obstacle": "in_obstacle"}
EXACT_NEIGHBOURS = 8  # each point's nearest others searched exactly for the ranking
# how long a plan waits for the cluster's workers to prepare its surfaces (beyond it
# the plan goes on: its pair tasks queue behind the preparation and may answer nothing)
_PREPARE_WAIT_S = 60.0
# exact distance of each pair (a[k], b[k]) elsewhere, nan for those unanswered once the
# token is set (SurfaceSolver.bounded_matrix's pair_search)
_PairSearch = Callable[[NDArray[np.float64], NDArray[np.float64], cancel.CancelToken],
                       NDArray[np.float64]]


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
    causes: dict[int, str] = field(default_factory=dict)  # stop index -> why in_obstacle
    snapped: list[SnappedPoint] = field(default_factory=list)  # every point moved


def compute_plan(solvers: SolverCache, request: PlanRequest, *, started: float,
                 pool: WorkerPool, plan_workers: int = 1,
                 progress: Progress = NO_PROGRESS) -> PlanResponse:
    """Solve ``request``; ``started`` is the ``time.monotonic()`` of its arrival.

    The time limit runs from arrival, not counting the preparation of the solvers
    (the map's and each robot profile's) when the cache had to build them, nor the
    start of the solver process (a cold cache is not the request's solving time).
    The fleet solve runs in ``pool``'s process pool: the engines hold the GIL for
    their whole time limit.  It may use ``plan_workers`` processes when this plan is
    the only computation in flight and the cores allow (under load a second search
    would only slow the others).  ``progress`` hears of the phases ``preparing``,
    ``matrix``, ``solving`` and ``geometry``.
    """
    view = request_view(solvers.store.get(request.map_id), request.crs)
    request = plan_in_frame(request, view)
    progress.phase("preparing")
    before = time.monotonic()
    profiles, robot_profile = _profiles(request)
    surfaces = [solvers.get(request.map_id, profile_of(spec)) for spec in profiles]
    pool.warm_processes()
    limit_s = request.time_limit_ms / 1000.0
    searches = _pair_searches(solvers, request, profiles, limit_s)
    deadline = started + (time.monotonic() - before) + limit_s
    progress.phase("matrix")
    t0 = time.perf_counter()
    stops = _stops(request)
    pts = _snap(surfaces, robot_profile, request, stops)
    r2t, t2t, t2e = _matrices(surfaces, robot_profile, request, pts, deadline, searches)
    matrix_ms = (time.perf_counter() - t0) * 1000.0
    remaining = deadline - time.monotonic() - LEG_RESERVE * limit_s
    if remaining <= 0:
        prepared_ms = (time.monotonic() - before) * 1000.0 - matrix_ms
        needed = needed_ms(prepared_ms + matrix_ms, request.time_limit_ms)
        raise Timeout(f"the distance matrix alone took {matrix_ms:.0f} ms of the "
                      f"{request.time_limit_ms} ms time limit; about {needed} ms would do",
                      {"reason": "time_limit", "phase": "matrix", "matrix_ms": matrix_ms,
                       "needed_ms": needed})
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
    progress.phase("solving", expected_s=remaining)
    t1 = time.perf_counter()
    alone = pool.in_flight <= 1
    workers = max(1, min(plan_workers, usable_cpus())) if alone else 1
    fleet = pool.in_process(plan_fleet, r2t, t2t, t2e, robots, targets,
                            objective=request.objective, time_limit_s=remaining, seed=0,
                            workers=workers, shipments=shipments)
    solve_ms = (time.perf_counter() - t1) * 1000.0
    progress.phase("geometry")
    t2 = time.perf_counter()
    routes = _routes(surfaces, robot_profile, profiles, request, stops, pts, fleet, r2t, t2t,
                     t2e, deadline=max(deadline, time.monotonic()) + LEG_SLACK * limit_s,
                     progress=progress)
    geometry_ms = (time.perf_counter() - t2) * 1000.0
    unassigned = _unassigned(request, stops, pts, fleet)
    return plan_answer(PlanResponse(
        map_id=request.map_id, objective=request.objective, method=request.method,
        routes=routes, unassigned=unassigned,
        summary=PlanSummary(
            total_distance=float(sum(r.distance for r in routes)),
            makespan=float(max((r.duration for r in routes), default=0.0)),
            assigned=sum(len(r.targets) for r in fleet.routes),
            unassigned=len(unassigned),
            timings_ms=Timings(matrix=matrix_ms, solve=solve_ms, geometry=geometry_ms),
            snapped=pts.snapped if request.snap_radius > 0 else None,
        ),
    ), view)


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
    """Every point on its surface: robots on their profile's (a robot off it fails the
    plan), stops on the map's (a stop off it is rejected with its reason), each moved
    off closed ground within the request's ``snap_radius`` (and listed when it was)."""
    n_r = len(request.robots)
    radius = request.snap_radius
    starts = np.zeros((n_r, 3))
    ends: list[NDArray[np.float64] | None] = [None] * n_r
    moved: list[tuple[int, SnappedPoint]] = []  # (order, point): robots, then stops
    for p, solver in enumerate(surfaces):
        mine = [i for i in range(n_r) if robot_profile[i] == p]
        if not mine:
            continue
        starts[mine] = _locate_robots(solver, request, "start", mine, moved)
        with_end = [i for i in mine if request.robots[i].end is not None]
        if with_end:
            snapped = _locate_robots(solver, request, "end", with_end, moved)
            for k, i in enumerate(with_end):
                ends[i] = snapped[k]
    for i, r in enumerate(request.robots):
        if r.return_to_start:
            ends[i] = starts[i]
    valid: list[int] = []
    rejected: dict[int, UnassignedReason] = {}
    causes: dict[int, str] = {}
    located = np.zeros((0, 3))
    if stops:
        asked = xy([s.location for s in stops])
        placed = surfaces[0].place(asked, snap_radius=radius)
        status = placed.status
        bad_shipments = {stops[i].shipment for i, st in enumerate(status)
                         if st != "ok" and stops[i].shipment >= 0}
        for i, st in enumerate(status):
            if st == "ok" and stops[i].shipment not in bad_shipments:
                valid.append(i)
                continue
            why = i
            if st == "ok":  # the shipment's other end is off the surface
                why = next(j for j, s in enumerate(stops)
                           if s.shipment == stops[i].shipment and j != i)
            rejected[i] = _CLASSIFY_REASON.get(status[why], "outside_map")
            cause = placed.cause[why]
            if rejected[i] == "in_obstacle" and cause is not None:
                causes[i] = cause
        for i in np.flatnonzero(placed.moved).tolist():
            if i in valid:
                moved.append((n_r * 2 + i, _moved(stops[i].id, asked[i], placed.xyz[i],
                                                  float(placed.distance[i]))))
        located = np.asarray(placed.xyz, dtype=np.float64)[valid].reshape(-1, 3)
    on_profile = [located]
    for solver in surfaces[1:]:
        if not valid:
            on_profile.append(located)
            continue
        raw, status = solver.classify(np.ascontiguousarray(located[:, :2]))
        pts = np.asarray(raw, dtype=np.float64).reshape(-1, 3).copy()
        pts[[st != "ok" for st in status]] = np.nan
        on_profile.append(pts)
    return _Points(starts=starts, ends=ends, stops=located, valid=valid, rejected=rejected,
                   on_profile=on_profile, causes=causes,
                   snapped=[point for _, point in sorted(moved, key=lambda m: m[0])])


def _moved(name: str, asked: NDArray[np.float64], to: NDArray[np.float64],
           distance: float) -> SnappedPoint:
    return SnappedPoint(id=name, from_=[float(v) for v in asked[:2]],
                        to=xyz_list(to.reshape(1, 3))[0], distance=distance)


def _locate_robots(solver: SurfaceSolver, request: PlanRequest, which: str,
                   indices: list[int], moved: list[tuple[int, SnappedPoint]]
                   ) -> NDArray[np.float64]:
    """The robots' ``which`` ("start" or "end") points on ``solver``'s surface; those
    moved off closed ground are added to ``moved``."""
    raw = xy([getattr(request.robots[i], which) for i in indices])
    placed = solver.place(raw, snap_radius=request.snap_radius)
    try:
        placed.check("points", raw)
    except (OutsideMap, InObstacle) as exc:
        detail = dict(exc.detail) if isinstance(exc.detail, dict) else {}
        k = detail.get("index")
        k = k if isinstance(k, int) and 0 <= k < len(indices) else 0
        robot = request.robots[indices[k]].id
        raise point_error(exc, f"robot {robot!r} {which}", raw[k],
                          {**detail, "index": indices[k], "robot": robot,
                           "field": which}) from None
    for k in np.flatnonzero(placed.moved).tolist():
        i = indices[k]
        name = request.robots[i].id + ("" if which == "start" else ":end")
        moved.append((2 * i + (which != "start"),
                      _moved(name, raw[k], placed.xyz[k], float(placed.distance[k]))))
    return np.asarray(placed.xyz, dtype=np.float64).reshape(-1, 3)


def _pair_searches(solvers: SolverCache, request: PlanRequest,
                   profiles: list[PlanProfile | None], limit_s: float
                   ) -> list[_PairSearch | None]:
    """Per surface, where its bounded matrix runs its exact searches: on the Dask cluster
    when one is configured and the plan's matrix has its threshold of cells, else here
    (None).  The cluster's workers prepare the plan's surfaces first (not counted in
    the time limit, as the replica's own preparation is not; waiting at most the time
    limit or ``_PREPARE_WAIT_S``, whichever is longer)."""
    cluster = solvers.cluster
    n = len(request.robots) + len(request.targets) + 2 * len(request.shipments) + sum(
        r.end is not None or r.return_to_start for r in request.robots)
    if cluster is None or request.method == "dijkstra" or not cluster.wants(n, n):
        return [None] * len(profiles)
    wanted = [profile_of(spec) for spec in profiles]
    cluster.prepare(request.map_id, wanted, timeout_s=max(limit_s, _PREPARE_WAIT_S))
    return [cluster.pairs(request.map_id, profile) for profile in wanted]


def _matrices(surfaces: list[SurfaceSolver], robot_profile: list[int], request: PlanRequest,
              pts: _Points, deadline: float, searches: list[_PairSearch | None]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Every distance the solver ranks on: per profile, upper bounds between its robots'
    starts, the stops and its robots' ends (the answered legs are routed exactly
    afterwards).  ``searches``: per profile, where its exact searches run (None: this
    process).

    Returns ``robot_to_target (R, S)``, ``target_to_target (P, S, S)`` (``inf`` into
    and out of a stop the profile closes) and ``target_to_end (S, R)`` or None.
    """
    n_r, n_s = len(request.robots), len(pts.valid)
    r2t = np.full((n_r, n_s), np.inf)
    t2t = np.full((len(surfaces), n_s, n_s), np.inf)
    t2e = np.full((n_s, n_r), np.inf)
    used = [p for p in range(len(surfaces)) if p == 0 or p in robot_profile]
    now = time.monotonic()
    # every profile's exact searches share the exact part of the time limit
    share = EXACT_SHARE * max(deadline - now, 0.0) / max(len(used), 1)
    for p in used:
        solver = surfaces[p]
        mine = [i for i in range(n_r) if robot_profile[i] == p]
        on = np.flatnonzero(~np.isnan(pts.on_profile[p][:, 0])) if n_s else np.zeros(0, int)
        here = pts.on_profile[p][on]
        with_end = [i for i in mine if pts.ends[i] is not None]
        ends = [e.reshape(1, 3) for e in (pts.ends[i] for i in with_end) if e is not None]
        points = np.vstack([pts.starts[mine].reshape(-1, 3), here, *ends]).reshape(-1, 3)
        k, m = len(mine), on.size
        if k + m == 0 or (m == 0 and not with_end):
            continue
        try:
            if request.method == "dijkstra":
                full = solver.matrix(points, method="dijkstra", deadline=deadline)
            else:
                start = time.monotonic()
                bounded = solver.bounded_matrix(points, neighbours=EXACT_NEIGHBOURS,
                                                deadline=deadline, exact_until=start + share,
                                                pair_search=searches[p])
                full = bounded.upper
        except SolveTimeout:
            # the matrix searches do not say how far they got: it needed more than all
            # of the limit, so twice as much is a floor, not an estimate
            needed = needed_ms(2.0 * request.time_limit_ms)
            raise Timeout(f"the distance matrix did not finish within the "
                          f"{request.time_limit_ms} ms time limit; retry with at least "
                          f"{needed} ms (or as a job)",
                          {"reason": "time_limit", "phase": "matrix", "needed_ms": needed,
                           "estimate": "lower_bound"}) from None
        rows = np.asarray(mine, dtype=np.int64)
        stop_rows = k + np.arange(m)
        end_rows = k + m + np.arange(len(with_end))
        r2t[np.ix_(rows, on)] = full[:k, k:k + m]
        t2t[p][np.ix_(on, on)] = full[np.ix_(stop_rows, stop_rows)]
        for j, i in enumerate(with_end):
            t2e[on, i] = full[stop_rows, end_rows[j]]
    return r2t, t2t, (t2e if any(e is not None for e in pts.ends) else None)


@dataclass
class _Route:
    """One robot's answered legs while they are made exact."""

    robot: int
    solver: SurfaceSolver
    points: list[NDArray[np.float64]]
    dists: list[float]
    geometry: list[LineString | None]
    terrain: list[Elevation | None]  # climb, descent, steepest grade of each leg

def _legs(routes: list[_Route], request: PlanRequest, deadline: float,
          progress: Progress) -> None:
    """Make every answered leg ``points[k] -> points[k + 1]`` exact, in place, with the
    terrain along it.

    Each leg is routed on its robot's surface (the search answers its exact length and
    path), the legs side by side on the solver's threads; the climb, descent and
    steepest grade come from that path, and its geometry is kept when asked.
    """
    hops = [(q, k) for q, route in enumerate(routes) for k in range(len(route.points) - 1)]
    if not hops:
        return
    token = cancel.current().child(deadline)
    began = time.monotonic()
    finished = [0]  # legs routed, for the estimate of a timeout
    routed = itertools.count(1)

    def route(hop: tuple[int, int]) -> SurfacePath:
        q, k = hop
        token.check()  # past the deadline the legs still queued stop at once
        with cancel.scope(token):
            path = routes[q].solver.route(routes[q].points[k], routes[q].points[k + 1],
                                          method=request.method)
        done = next(routed)
        finished[0] = max(finished[0], done)
        progress.advance(done / len(hops))
        return path

    try:
        threads = max(1, min(routes[0].solver.threads, len(hops)))
        with ThreadPoolExecutor(max_workers=threads) as run:
            for (q, k), path in zip(hops, run.map(route, hops), strict=True):
                routes[q].dists[k] = float(path.distance)
                routes[q].terrain[k] = path_elevation(path.points)
                if request.geometry:
                    routes[q].geometry[k] = LineString(coordinates=xyz_list(path.points))
    except SolveTimeout:
        spent_ms = (time.monotonic() - began) * 1000.0
        detail: dict[str, Any] = {"reason": "time_limit", "phase": "geometry",
                                  "legs": len(hops), "legs_done": finished[0]}
        if finished[0] > 0:
            # the legs left at the rate the finished ones went
            needed = legs_needed_ms(spent_ms * len(hops) / finished[0], request.time_limit_ms)
        else:
            # no leg (or batch of legs) finished to measure a rate by: twice the time
            # they had is a floor, not an estimate
            needed = legs_needed_ms(2.0 * spent_ms, request.time_limit_ms)
            detail["estimate"] = "lower_bound"
        detail["needed_ms"] = needed
        raise Timeout(f"making the legs exact took too long ({finished[0]} of {len(hops)} "
                      f"in {spent_ms:.0f} ms); retry with about {needed} ms (or as a job)",
                      detail) from None
    finally:
        token.close()


def _routes(surfaces: list[SurfaceSolver], robot_profile: list[int],
            profiles: list[PlanProfile | None],
            request: PlanRequest, stops: list[_Stop], pts: _Points, fleet: FleetPlan,
            r2t: NDArray[np.float64], t2t: NDArray[np.float64],
            t2e: NDArray[np.float64] | None, *, deadline: float,
            progress: Progress = NO_PROGRESS) -> list[RoutePlan]:
    legs_of: list[_Route] = []
    names_of: list[list[str]] = []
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
        if not order:
            points = []
        legs_of.append(_Route(r, surfaces[p], points, dists, [None] * len(dists),
                              [None] * len(dists)))
        names_of.append(names)
    _legs(legs_of, request, deadline, progress)
    out: list[RoutePlan] = []
    for r, plan in enumerate(fleet.routes):
        robot = request.robots[r]
        p = robot_profile[r]
        order = list(plan.target_indices)
        names, built = names_of[r], legs_of[r]
        service = [stops[pts.valid[t]].service_time for t in order]
        windows = [stops[pts.valid[t]].time_windows for t in order]
        shift = (0.0, float("inf")) if robot.shift is None else robot.shift
        start, finish, arrival, waiting = timeline(built.dists, robot.speed, service,
                                                   windows, shift[0], shift[1])
        loads = [list(s.load) for s in plan.stops]
        final = loads[-1] if loads else []
        terrain = [e for e in built.terrain if e is not None]  # every leg's, once routed
        assert len(terrain) == len(built.dists)
        legs = [Leg(from_=names[k], to=names[k + 1], distance=d, geometry=g,
                    arrival=float(arrival[k]) if k < len(order) else finish,
                    waiting=float(waiting[k]) if k < len(order) else 0.0,
                    load=loads[k] if k < len(order) else final,
                    climb=e.climb, descent=e.descent, max_slope_deg=e.max_slope_deg)
                for k, (d, g, e) in enumerate(zip(built.dists, built.geometry, terrain,
                                                  strict=True))]
        distance = float(sum(leg.distance for leg in legs))
        spec = profiles[p]
        out.append(RoutePlan(robot=robot.id, targets=list(plan.targets), distance=distance,
                             duration=float(finish - start), legs=legs, start_time=start,
                             end_time=finish, profile=None if spec is None else spec.id,
                             climb=float(sum(e.climb for e in terrain)),
                             descent=float(sum(e.descent for e in terrain)),
                             max_slope_deg=max((e.max_slope_deg for e in terrain), default=0.0)))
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
        cause = pts.causes.get(i) if reasons[i] == "in_obstacle" else None
        if stops[i].shipment < 0:
            out.append(Unassigned(target=stops[i].id, reason=reasons[i],
                                  cause=cause))  # type: ignore[arg-type]
        elif stops[i].shipment not in seen:
            seen.add(stops[i].shipment)
            out.append(Unassigned(target=named(i), reason=reasons[i],
                                  cause=cause))  # type: ignore[arg-type]
    return out
