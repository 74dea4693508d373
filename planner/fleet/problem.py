"""The fleet problem: robots, targets, shipments, the validation gate and route arithmetic.

Conventions
-----------
``R`` robots, ``T`` targets, ``P`` terrain profiles, ``D`` capacity dimensions.
Every distance is a ``float64`` surface length and unreachable is ``np.inf``:

- ``robot_to_target`` is ``(R, T)``: start of robot ``r`` -> target ``t`` (over the
  robot's own profile);
- ``target_to_target`` is ``(T, T)`` (one surface for every robot) or ``(P, T, T)``:
  robot ``r`` uses ``target_to_target[robot.profile]``; target ``i`` -> target
  ``j`` (the diagonal is ignored; the matrix may be asymmetric);
- ``target_to_end`` is ``(T, R)``: target ``t`` -> end point of robot ``r``; only
  the columns of robots with ``has_end`` are read.

A route is a list of target indices in visiting order.  Its distance is
start -> targets -> end (the end leg only when the robot ``has_end``); an empty
route has distance 0, because an idle robot does not move.

Time is seconds from the plan's start, speed distance units per second.  A route
leaves at its shift start (0 without a shift); at each target the robot arrives,
waits for the first time window that is still open, and serves for the target's
service time; service must start inside a window.  The route ends on arrival at
its end point, or at the last service end when it is open.  The departure is then
delayed as far as the waiting allows without pushing a service start out of its
window or the end past the shift (that keeps the end and removes as much waiting
as can be removed); the duration is end minus start: ``distance / speed`` plus
service plus waiting.

Loads: what a route delivers is on board when it leaves; each target drops its
``delivery`` and loads its ``pickup``; a shipment's ``amount`` is loaded at its
pickup target and dropped at its delivery target.  The load after every stop, and
at departure, may not exceed the robot's ``capacity`` in any dimension (missing
dimensions count as 0).

This module is the bottom of the package's ladder: every other fleet module may
import it, it imports none of them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidProblem

__all__ = ["OBJECTIVES", "REASONS", "FleetPlan", "Robot", "RoutePlan", "Shipment", "Stop",
           "Target", "timeline"]


OBJECTIVES = ("total_distance", "makespan")


# Every reason a target may be unassigned for, in the order they are decided (see
# plan_fleet's Notes).
REASONS = ("skills", "unreachable", "max_targets", "capacity", "time_window", "shift",
           "max_distance", "time_limit")


# Route rules in the order a violation is reported (the constraint names of _violations).
_RULES = ("unreachable", "max_targets", "capacity", "time_window", "shift", "max_distance")


_TIME_MARGIN_S = 0.02  # kept back from the time limit for building and reading the answer


_TOL = 1e-9  # relative slack of float comparisons of times and loads


@dataclass(frozen=True)
class Robot:
    """One robot of the fleet.

    Attributes
    ----------
    id : str
        Unique robot id.
    speed : float
        Distance units per second, ``> 0``.
    max_targets : int or None
        At most this many targets (stops) on the route.
    max_distance : float or None
        Route distance bound (including the end leg when ``has_end``).
    skills : frozenset of str
        Skills the robot holds.
    has_end : bool
        True when the route must finish at a fixed end point (``end`` given or
        ``return_to_start``); the distances to it are the robot's column of
        ``target_to_end``.
    profile : int
        Index into the profile axis of ``target_to_target`` (0 with one surface).
    shift : (float, float) or None
        ``(earliest_start, latest_end)`` in seconds; None: from 0, unbounded.
    capacity : tuple of float
        Capacity per dimension; missing dimensions are 0.
    fixed : tuple of str
        Target ids the robot is committed to, visited first and in this order.
    """

    id: str
    speed: float = 1.0
    max_targets: int | None = None
    max_distance: float | None = None
    skills: frozenset[str] = frozenset()
    has_end: bool = False
    profile: int = 0
    shift: tuple[float, float] | None = None
    capacity: tuple[float, ...] = ()
    fixed: tuple[str, ...] = ()


@dataclass(frozen=True)
class Target:
    """One target to visit.

    Attributes
    ----------
    id : str
        Unique target id.
    service_time : float
        Seconds spent at the target, ``>= 0``; counts in the route duration.
    priority : int
        Higher priority targets are dropped last when not everything fits.
    skills : frozenset of str
        Skills a robot needs, all of them, to serve the target.
    time_windows : tuple of (float, float)
        Service starts inside one of them; empty: any time.
    delivery : tuple of float
        Amount per dimension on board from the start and dropped here.
    pickup : tuple of float
        Amount per dimension loaded here and kept to the end.
    """

    id: str
    service_time: float = 0.0
    priority: int = 0
    skills: frozenset[str] = frozenset()
    time_windows: tuple[tuple[float, float], ...] = ()
    delivery: tuple[float, ...] = ()
    pickup: tuple[float, ...] = ()


@dataclass(frozen=True)
class Shipment:
    """A load carried from one target to another by one robot.

    Attributes
    ----------
    id : str
        Unique shipment id.
    pickup : int
        Index of the target where ``amount`` is loaded.
    delivery : int
        Index of the target where it is dropped; after ``pickup``, same robot.
    amount : tuple of float
        Amount per dimension.

    Notes
    -----
    Both targets are served or both are unassigned.
    """

    id: str
    pickup: int
    delivery: int
    amount: tuple[float, ...] = ()


@dataclass(frozen=True)
class Stop:
    """Schedule of one visit of a route.

    Attributes
    ----------
    arrival : float
        Service start at the target, seconds.
    waiting : float
        Seconds waited before it.
    load : tuple of float
        Load after the service, per dimension.
    """

    arrival: float
    waiting: float
    load: tuple[float, ...]


@dataclass(frozen=True)
class RoutePlan:
    """The route of one robot.

    Attributes
    ----------
    robot : str
        Robot id.
    targets : list of str
        Target ids in visiting order (empty when idle).
    target_indices : list of int
        The same targets as indices into the ``targets`` input.
    distance : float
        start -> targets -> (end if ``has_end``); 0 when idle.
    duration : float
        ``end_time - start_time``: ``distance / speed`` plus service and waiting.
    start_time, end_time : float
        Departure and end of the route, seconds (both the shift start when idle).
    stops : list of Stop
        One per target, in order.
    """

    robot: str
    targets: list[str]
    target_indices: list[int]
    distance: float
    duration: float
    start_time: float = 0.0
    end_time: float = 0.0
    stops: list[Stop] = field(default_factory=list)


@dataclass(frozen=True)
class FleetPlan:
    """The answer of :func:`plan_fleet`.

    Attributes
    ----------
    routes : list of RoutePlan
        One per robot, in input order.
    unassigned : list of (str, str)
        ``(target id, reason)`` for every target left out, in input order; the
        reason is one of :data:`REASONS`.  Both targets of an unassigned shipment
        are listed, with the same reason.
    total_distance : float
        Sum of the route distances.
    makespan : float
        Longest route duration (0 when every robot is idle).
    solve_ms : float
        Wall time of the whole call, in milliseconds.
    method : str
        The engine that produced the routes.
    """

    routes: list[RoutePlan]
    unassigned: list[tuple[str, str]]
    total_distance: float
    makespan: float
    solve_ms: float
    method: str = "ortools"


@dataclass(frozen=True)
class _Problem:
    """A validated problem; downstream code trusts these arrays."""

    start_dist: NDArray[np.float64]  # (R, T)
    dists: NDArray[np.float64]  # (P, T, T), diagonal 0
    end_dist: NDArray[np.float64]  # (T, R), column 0 for open robots
    profile: NDArray[np.int64]  # (R,) index into dists
    speed: NDArray[np.float64]  # (R,)
    service: NDArray[np.float64]  # (T,)
    priority: NDArray[np.int64]  # (T,)
    max_targets: list[int | None]  # per robot
    max_distance: list[float | None]  # per robot, None when unbounded
    has_end: NDArray[np.bool_]  # (R,)
    skilled: NDArray[np.bool_]  # (R, T) robot holds every skill of the target
    reachable: NDArray[np.bool_]  # (R, T) skilled and on some finite route of the robot
    shift: NDArray[np.float64]  # (R, 2) earliest start, latest end (inf)
    windows: NDArray[np.float64]  # (T, K, 2) sorted by open, padded with (inf, -inf); K >= 1
    capacity: NDArray[np.float64]  # (R, D)
    delivery: NDArray[np.float64]  # (T, D) on board from the start, dropped at t
    pickup: NDArray[np.float64]  # (T, D) loaded at t (the target's own, not shipments)
    change: NDArray[np.float64]  # (T, D) load change at t: pickup - delivery +- shipments
    partner: NDArray[np.int64]  # (T,) the other target of t's shipment, -1 if none
    is_pickup: NDArray[np.bool_]  # (T,) t is the pickup target of a shipment
    shipments: tuple[Shipment, ...]
    fixed: tuple[tuple[int, ...], ...]  # per robot, target indices
    timed: bool  # some window or shift binds
    loaded: bool  # some amount is non-zero

    @property
    def n_robots(self) -> int:
        return int(self.start_dist.shape[0])

    @property
    def n_targets(self) -> int:
        return int(self.start_dist.shape[1])

    @property
    def n_dims(self) -> int:
        return int(self.capacity.shape[1])

    def dist_of(self, r: int) -> NDArray[np.float64]:
        """(T, T) target distances over robot ``r``'s profile."""
        return self.dists[self.profile[r]]

    @property
    def fixed_owner(self) -> NDArray[np.int64]:
        """(T,) the robot a target is fixed to, -1 if none."""
        owner = np.full(self.n_targets, -1, dtype=np.int64)
        for r, prefix in enumerate(self.fixed):
            owner[list(prefix)] = r
        return owner

    @property
    def plain(self) -> bool:
        """No window, shift, load, shipment or fixed prefix: the v1 model."""
        return not (self.timed or self.loaded or self.shipments or any(self.fixed))


def _validate(robot_to_target: ArrayLike, target_to_target: ArrayLike,
              target_to_end: ArrayLike | None, robots: Sequence[Robot],
              targets: Sequence[Target], shipments: Sequence[Shipment] = ()) -> _Problem:
    """The one validation gate: check the problem and convert it to arrays."""
    n_r, n_t = len(robots), len(targets)
    if n_r == 0:
        raise InvalidProblem("at least one robot is required", {"field": "robots"})
    _unique_ids([r.id for r in robots], "robot")
    _unique_ids([t.id for t in targets], "target")
    _unique_ids([s.id for s in shipments], "shipment")

    speed = np.empty(n_r)
    max_targets: list[int | None] = []
    max_distance: list[float | None] = []
    shift = np.zeros((n_r, 2))
    shift[:, 1] = np.inf
    for r, robot in enumerate(robots):
        where = {"robot": robot.id, "index": r}
        s = _number(robot.speed, f"robot {robot.id!r}: speed", where)
        if not (math.isfinite(s) and s > 0):
            raise InvalidProblem(f"robot {robot.id!r}: speed must be positive and finite, got {s}",
                                 where)
        speed[r] = s
        mt = robot.max_targets
        if mt is not None and (isinstance(mt, bool) or not isinstance(mt, int | np.integer)
                               or mt < 0):
            raise InvalidProblem(f"robot {robot.id!r}: max_targets must be an integer >= 0, "
                                 f"got {mt!r}", where)
        max_targets.append(None if mt is None else int(mt))
        md = robot.max_distance
        if md is not None:
            md = _number(md, f"robot {robot.id!r}: max_distance", where)
            if math.isnan(md) or md < 0:
                raise InvalidProblem(f"robot {robot.id!r}: max_distance must be >= 0, got {md}",
                                     where)
        max_distance.append(None if md is None or math.isinf(md) else md)
        if robot.shift is not None:
            shift[r] = _interval(robot.shift, f"robot {robot.id!r}: shift", where)

    service = np.empty(n_t)
    priority = np.empty(n_t, dtype=np.int64)
    window_lists: list[list[tuple[float, float]]] = []
    for t, target in enumerate(targets):
        where = {"target": target.id, "index": t}
        st = _number(target.service_time, f"target {target.id!r}: service_time", where)
        if not (math.isfinite(st) and st >= 0):
            raise InvalidProblem(f"target {target.id!r}: service_time must be finite and >= 0, "
                                 f"got {st}", where)
        service[t] = st
        p = target.priority
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or abs(int(p)) > 2**62:
            raise InvalidProblem(f"target {target.id!r}: priority must be an integer, got {p!r}",
                                 where)
        priority[t] = int(p)
        if isinstance(target.time_windows, str | bytes):
            raise InvalidProblem(f"target {target.id!r}: time_windows must be pairs", where)
        window_lists.append(sorted(_interval(w, f"target {target.id!r}: time window", where)
                                   for w in target.time_windows))
    k_max = max((len(w) for w in window_lists), default=0)
    windows = np.empty((n_t, max(k_max, 1), 2))
    windows[..., 0], windows[..., 1] = np.inf, -np.inf  # padding: never open
    for t, wl in enumerate(window_lists):
        if wl:
            windows[t, :len(wl)] = wl
        else:
            windows[t, 0] = (-np.inf, np.inf)

    profile = np.array([_profile(robot, r) for r, robot in enumerate(robots)], dtype=np.int64)
    has_end = np.array([bool(r.has_end) for r in robots], dtype=bool)
    start_dist = _distances(robot_to_target, "robot_to_target", (n_r, n_t))
    raw_dist = _as_float(target_to_target, "target_to_target")
    if raw_dist.ndim != 3 and raw_dist.shape != (n_t, n_t):
        raise InvalidProblem(f"target_to_target must have shape {(n_t, n_t)} or (P, {n_t}, "
                             f"{n_t}), got {raw_dist.shape}",
                             {"field": "target_to_target", "shape": list(raw_dist.shape)})
    if raw_dist.ndim == 2:
        raw_dist = raw_dist[None]
    if raw_dist.shape[1:] != (n_t, n_t):
        raise InvalidProblem(f"target_to_target must have shape (P, {n_t}, {n_t}), got "
                             f"{raw_dist.shape}",
                             {"field": "target_to_target", "shape": list(raw_dist.shape)})
    n_p = raw_dist.shape[0]
    bad_profile = np.flatnonzero(profile >= n_p)
    if bad_profile.size:
        r = int(bad_profile[0])
        raise InvalidProblem(f"robot {robots[r].id!r}: profile {int(profile[r])} is not an "
                             f"index of the {n_p} target_to_target matrices",
                             {"robot": robots[r].id, "field": "profile"})
    idx = np.arange(n_t)
    raw_dist[:, idx, idx] = 0.0  # ignored, whatever it holds
    dists = np.stack([_distances(raw_dist[p], "target_to_target", (n_t, n_t))
                      for p in range(n_p)]) if n_p else np.zeros((0, n_t, n_t))
    end_dist = np.zeros((n_t, n_r))
    if has_end.any():
        if target_to_end is None:
            first = robots[int(np.argmax(has_end))].id
            raise InvalidProblem(f"robot {first!r} has an end point but target_to_end is None",
                                 {"field": "target_to_end", "robot": first})
        raw = _as_float(target_to_end, "target_to_end")
        if raw.shape != (n_t, n_r):
            raise InvalidProblem(f"target_to_end must have shape {(n_t, n_r)}, got {raw.shape}",
                                 {"field": "target_to_end", "shape": list(raw.shape)})
        end_dist[:, has_end] = _distances(raw[:, has_end], "target_to_end", (n_t, -1),
                                          columns=np.flatnonzero(has_end))
    used = dists[np.unique(profile)]
    _check_magnitude(start_dist, used, end_dist, speed, service)

    skill_sets = [_skills(r.skills, f"robot {r.id!r}") for r in robots]
    needs = [_skills(t.skills, f"target {t.id!r}") for t in targets]
    skilled = np.array([[need <= have for need in needs] for have in skill_sets],
                       dtype=bool).reshape(n_r, n_t)

    capacity, delivery, pickup, change, partner, is_pickup = _loads(robots, targets, shipments)
    fixed = _fixed(robots, targets, partner, is_pickup, skilled)
    for ship in shipments:  # a shipment takes a robot skilled for both ends that can carry it
        can = skilled[:, ship.pickup] & skilled[:, ship.delivery] & np.all(
            capacity + _TOL >= np.maximum(change[ship.pickup], 0.0)[None], axis=1)
        if not can.any():
            raise InvalidProblem(f"shipment {ship.id!r}: no robot has the skills and the "
                                 "capacity to serve both its pickup and its delivery",
                                 {"shipment": ship.id})
    reachable = _reachable(start_dist, dists, profile, end_dist, has_end, skilled)
    timed = bool(np.isfinite(windows).any() or (shift[:, 0] > 0).any()
                 or np.isfinite(shift[:, 1]).any())
    loaded = bool(np.any(delivery != 0) or np.any(change != 0))
    prob = _Problem(start_dist, dists, end_dist, profile, speed, service, priority, max_targets,
                    max_distance, has_end, skilled, reachable, shift, windows, capacity,
                    delivery, pickup, change, partner, is_pickup, tuple(shipments), fixed, timed,
                    loaded)
    for r, prefix in enumerate(fixed):
        if prefix:
            broken = _violations(prob, r, list(prefix), final=False)
            if broken:
                raise InvalidProblem(f"robot {robots[r].id!r}: its fixed targets alone break "
                                     f"{broken[0]}", {"robot": robots[r].id, "field": "fixed",
                                                      "rule": broken[0]})
    return prob


def _interval(pair: object, what: str, where: dict[str, object]) -> tuple[float, float]:
    """A ``(start, end)`` pair of finite times with ``start <= end``."""
    if isinstance(pair, str | bytes) or not isinstance(pair, Sequence) or len(pair) != 2:
        raise InvalidProblem(f"{what} must be a pair [start, end], got {pair!r}", where)
    lo, hi = (_number(v, what, where) for v in pair)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0:
        raise InvalidProblem(f"{what} must be finite times >= 0, got {[lo, hi]}", where)
    if hi < lo:
        raise InvalidProblem(f"{what} closes before it opens: {[lo, hi]}", where)
    return lo, hi


def _profile(robot: Robot, r: int) -> int:
    p = robot.profile
    if isinstance(p, bool) or not isinstance(p, int | np.integer) or p < 0:
        raise InvalidProblem(f"robot {robot.id!r}: profile must be an integer >= 0, got {p!r}",
                             {"robot": robot.id, "index": r, "field": "profile"})
    return int(p)


def _amounts(values: object, what: str, where: dict[str, object]) -> list[float]:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | np.ndarray):
        raise InvalidProblem(f"{what} must be a list of amounts, got {values!r}", where)
    out = [_number(v, what, where) for v in values]
    if not all(math.isfinite(v) and v >= 0 for v in out):
        raise InvalidProblem(f"{what} must be finite amounts >= 0, got {out}", where)
    return out


def _loads(robots: Sequence[Robot], targets: Sequence[Target], shipments: Sequence[Shipment]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                      NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """Capacity (R, D), delivery, pickup and load change (T, D), partner and is_pickup (T,)."""
    n_t = len(targets)
    cap = [_amounts(r.capacity, f"robot {r.id!r}: capacity", {"robot": r.id}) for r in robots]
    dl = [_amounts(t.delivery, f"target {t.id!r}: delivery", {"target": t.id}) for t in targets]
    pk = [_amounts(t.pickup, f"target {t.id!r}: pickup", {"target": t.id}) for t in targets]
    am = [_amounts(s.amount, f"shipment {s.id!r}: amount", {"shipment": s.id})
          for s in shipments]
    n_d = max((len(a) for a in (*cap, *dl, *pk, *am)), default=0)

    def pad(rows: list[list[float]]) -> NDArray[np.float64]:
        out = np.zeros((len(rows), n_d))
        for i, row in enumerate(rows):
            out[i, :len(row)] = row
        return out

    capacity, delivery, pickup, amount = pad(cap), pad(dl), pad(pk), pad(am)
    change = pickup - delivery
    partner = np.full(n_t, -1, dtype=np.int64)
    is_pickup = np.zeros(n_t, dtype=bool)
    for k, s in enumerate(shipments):
        where = {"shipment": s.id, "index": k}
        for end in (s.pickup, s.delivery):
            if isinstance(end, bool) or not isinstance(end, int | np.integer) \
                    or not 0 <= end < n_t:
                raise InvalidProblem(f"shipment {s.id!r}: target index {end!r} is not one of "
                                     f"the {n_t} targets", where)
        if s.pickup == s.delivery:
            raise InvalidProblem(f"shipment {s.id!r}: pickup and delivery are the same target",
                                 where)
        for end in (s.pickup, s.delivery):
            if partner[end] >= 0:
                raise InvalidProblem(f"shipment {s.id!r}: target {targets[end].id!r} belongs "
                                     "to another shipment", where)
        partner[s.pickup], partner[s.delivery] = s.delivery, s.pickup
        is_pickup[s.pickup] = True
        change[s.pickup] += amount[k]
        change[s.delivery] -= amount[k]
    return capacity, delivery, pickup, change, partner, is_pickup


def _fixed(robots: Sequence[Robot], targets: Sequence[Target], partner: NDArray[np.int64],
           is_pickup: NDArray[np.bool_], skilled: NDArray[np.bool_]
           ) -> tuple[tuple[int, ...], ...]:
    """Each robot's fixed prefix as target indices; unknown, repeated or unskilled ids fail."""
    index = {t.id: i for i, t in enumerate(targets)}
    owner: dict[int, str] = {}
    out = []
    for r, robot in enumerate(robots):
        if isinstance(robot.fixed, str | bytes):
            raise InvalidProblem(f"robot {robot.id!r}: fixed must be a list of target ids",
                                 {"robot": robot.id, "field": "fixed"})
        prefix = []
        for tid in robot.fixed:
            where = {"robot": robot.id, "field": "fixed", "target": tid}
            if tid not in index:
                raise InvalidProblem(f"robot {robot.id!r}: fixed target {tid!r} is not a target",
                                     where)
            t = index[tid]
            if t in owner:
                raise InvalidProblem(f"robot {robot.id!r}: fixed target {tid!r} is already "
                                     f"fixed to robot {owner[t]!r}", where)
            if not skilled[r, t]:
                raise InvalidProblem(f"robot {robot.id!r}: fixed target {tid!r} needs skills "
                                     "the robot does not have", where)
            owner[t] = robot.id
            prefix.append(t)
        for k, t in enumerate(prefix):  # a fixed delivery needs its pickup fixed before it
            if partner[t] >= 0 and not is_pickup[t] and partner[t] not in prefix[:k]:
                raise InvalidProblem(f"robot {robot.id!r}: fixed target {targets[t].id!r} is a "
                                     "shipment delivery whose pickup is not fixed before it",
                                     {"robot": robot.id, "field": "fixed",
                                      "target": targets[t].id})
        out.append(tuple(prefix))
    return tuple(out)


def _unique_ids(ids: list[str], kind: str) -> None:
    seen: set[str] = set()
    for i, item in enumerate(ids):
        if not isinstance(item, str):
            raise InvalidProblem(f"{kind} {i}: id must be a string, got {item!r}",
                                 {kind: item, "index": i})
        if item in seen:
            raise InvalidProblem(f"duplicate {kind} id {item!r}", {kind: item, "index": i})
        seen.add(item)


def _number(value: object, what: str, where: dict[str, object]) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidProblem(f"{what} must be a number, got {value!r}", where)
    return float(value)


def _skills(skills: object, owner: str) -> frozenset[str]:
    if isinstance(skills, str) or not isinstance(skills, frozenset | set | list | tuple) \
            or not all(isinstance(s, str) for s in skills):
        raise InvalidProblem(f"{owner}: skills must be a set of strings, got {skills!r}",
                             {"field": "skills"})
    return frozenset(skills)


def _as_float(values: ArrayLike, what: str) -> NDArray[np.float64]:
    try:
        return np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidProblem(f"{what} must be a numeric array", {"field": what}) from exc


def _distances(values: ArrayLike, what: str, shape: tuple[int, int],
               columns: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
    arr = _as_float(values, what)
    if arr.ndim != 2 or arr.shape[0] != shape[0] or (shape[1] >= 0 and arr.shape[1] != shape[1]):
        raise InvalidProblem(f"{what} must have shape {shape}, got {arr.shape}",
                             {"field": what, "shape": list(arr.shape)})
    bad = np.isnan(arr) | (arr < 0)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        col = j if columns is None else int(columns[j])
        raise InvalidProblem(f"{what}[{i}, {col}] is {arr[i, j]}: distances must be >= 0 "
                             "(np.inf for unreachable)", {"field": what, "index": [i, col]})
    return arr


def _check_magnitude(start_dist: NDArray[np.float64], dists: NDArray[np.float64],
                     end_dist: NDArray[np.float64], speed: NDArray[np.float64],
                     service: NDArray[np.float64]) -> None:
    """Reject finite values so large that a route length overflows float64."""
    finite = [a[np.isfinite(a)] for a in (start_dist, dists, end_dist)]
    d_max = max((float(a.max()) for a in finite if a.size), default=0.0)
    n_legs = dists.shape[-1] + 1
    with np.errstate(over="ignore"):
        worst = n_legs * (d_max / float(speed.min()) + float(service.max(initial=0.0)))
    if not math.isfinite(worst) or not math.isfinite(n_legs * d_max):
        raise InvalidProblem(f"distances up to {d_max:g} (or speeds down to {speed.min():g}) "
                             "are too large: a route duration would overflow",
                             {"field": "robot_to_target"})


def _reachable(start_dist: NDArray[np.float64], dists: NDArray[np.float64],
               profile: NDArray[np.int64], end_dist: NDArray[np.float64],
               has_end: NDArray[np.bool_], skilled: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(R, T): targets a robot can serve on some route of finite legs.

    A target counts when it is reachable from the robot's start over finite
    legs (of the robot's profile) through targets the robot is skilled for, and
    (with an end point) can reach the end the same way.
    """
    forward = np.isfinite(start_dist) & skilled
    backward = np.isfinite(end_dist.T) & skilled
    for p in np.unique(profile):
        rows = profile == p
        arc = np.isfinite(dists[p]).astype(np.float64)
        if not arc.all():
            forward[rows] = _closure(forward[rows], arc, skilled[rows])
            backward[rows] = _closure(backward[rows], arc.T.copy(), skilled[rows])
    return forward & (backward | ~has_end[:, None])


def _closure(seed: NDArray[np.bool_], arc: NDArray[np.float64],
             allowed: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Grow ``seed`` (R, T) along ``arc`` (T, T) inside ``allowed`` until stable."""
    reach = seed.copy()
    while True:
        grown = reach | (((reach.astype(np.float64) @ arc) > 0) & allowed)
        if (grown == reach).all():
            return reach
        reach = grown


def _route_distance(prob: _Problem, r: int, route: Sequence[int]) -> float:
    """Float distance of ``route`` for robot ``r`` (0 when empty)."""
    if not route:
        return 0.0
    dist = prob.dist_of(r)
    total = prob.start_dist[r, route[0]]
    for a, b in itertools.pairwise(route):
        total += dist[a, b]
    return float(total + prob.end_dist[route[-1], r])


@dataclass(frozen=True)
class _Schedule:
    """Times and loads of one route (see the module docstring)."""

    start_time: float
    end_time: float
    arrival: NDArray[np.float64]  # (n,) service starts
    waiting: NDArray[np.float64]  # (n,)
    load: NDArray[np.float64]  # (n, D) after each service
    departure_load: NDArray[np.float64]  # (D,)
    late: bool  # some service start is outside every window


def _schedule(prob: _Problem, r: int, route: Sequence[int]) -> _Schedule:
    """The schedule of ``route`` for robot ``r`` (windows may be missed: ``late``)."""
    n = len(route)
    idx = list(route)
    dist = prob.dist_of(r)
    legs = [prob.start_dist[r, idx[0]]] if n else []
    legs += [dist[a, b] for a, b in itertools.pairwise(idx)]
    if n and prob.has_end[r]:
        legs.append(prob.end_dist[idx[-1], r])
    start, end, arrival, waiting, late = _timeline(
        np.asarray(legs, dtype=np.float64), float(prob.speed[r]), prob.service[idx],
        prob.windows[idx], float(prob.shift[r, 0]), float(prob.shift[r, 1]))
    departure = prob.delivery[idx].sum(axis=0) if n else np.zeros(prob.n_dims)
    load = departure[None, :] + np.cumsum(prob.change[idx], axis=0) if n \
        else np.zeros((0, prob.n_dims))
    return _Schedule(start, end, arrival, waiting, load, departure, late)


def _timeline(legs: NDArray[np.float64], speed: float, service: NDArray[np.float64],
              windows: NDArray[np.float64], shift_start: float, shift_end: float = math.inf
              ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64], bool]:
    """Start, end, service starts (n,), waiting (n,) and whether a window is missed.

    ``legs`` has ``n`` entries (open route) or ``n + 1`` (the last one to the end);
    ``windows`` is ``(n, K, 2)`` in the padded layout of :class:`_Problem`.  The
    earliest schedule is computed first; the departure is then delayed as far as the
    waiting allows without pushing any service start out of its window (nor the end
    past ``shift_end``), which removes that much waiting and leaves the end as it was.
    """
    n = service.size
    arrival, waiting, close = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    now, late = shift_start, False
    for k in range(n):
        come = now + legs[k] / speed
        if not math.isfinite(come):
            arrival[k:], late = np.inf, True
            return shift_start, math.inf, arrival, waiting, late
        ok = np.flatnonzero(windows[k, :, 1] * (1 + _TOL) + _TOL >= come)
        if ok.size:
            begin = max(come, float(windows[k, ok[0], 0]))
            close[k] = float(windows[k, ok[0], 1])
        else:
            begin, late = come, True
        arrival[k], waiting[k] = begin, begin - come
        now = begin + float(service[k])
    if n and legs.size > n:
        now += float(legs[n]) / speed
    if not n:
        return shift_start, shift_start, arrival, waiting, late
    # delaying the departure by d moves service k by max(0, d - W_k), W_k the waiting
    # up to and including k: d <= W_k + (close_k - start_k) keeps every window
    before = np.cumsum(waiting)
    delay = float(before[-1])
    if not late:
        delay = min(delay, float(np.min(before + np.maximum(close - arrival, 0.0))),
                    float(before[-1]) + max(shift_end - now, 0.0))
    delay = max(delay, 0.0)
    shift = np.maximum(delay - before, 0.0)
    came = np.concatenate([[delay], shift[:-1]])  # delay of each arrival
    waiting = waiting - (came - shift)
    arrival = arrival + shift
    return shift_start + delay, float(now), arrival, np.maximum(waiting, 0.0), late


def timeline(leg_distances: ArrayLike, speed: float, service_times: ArrayLike,
             time_windows: Sequence[Sequence[Sequence[float]]], shift_start: float = 0.0,
             shift_end: float = math.inf
             ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64]]:
    """The schedule of one route from its leg distances (the rule of the module docstring).

    Parameters
    ----------
    leg_distances : (n,) or (n + 1,) array_like of float
        start -> first target, ..., and the leg to the end point if the route has one.
    speed : float
        Distance units per second.
    service_times : (n,) array_like of float
        Seconds at each target.
    time_windows : sequence of n lists of (open, close)
        Each target's windows (empty: any time).
    shift_start, shift_end : float
        Earliest departure, latest end.

    Returns
    -------
    start_time, end_time : float
    arrival : (n,) ndarray of float
        Service start at each target.
    waiting : (n,) ndarray of float

    Examples
    --------
    >>> start, end, arrival, waiting = timeline([10.0, 5.0], 1.0, [2.0, 0.0],
    ...                                         [[], [[20.0, 30.0]]])
    >>> start, end, arrival.tolist(), waiting.tolist()  # leaves at 3 instead of waiting
    (3.0, 20.0, [13.0, 20.0], [0.0, 0.0])
    """
    service = np.asarray(service_times, dtype=np.float64).reshape(-1)
    k_max = max((len(w) for w in time_windows), default=0)
    windows = np.empty((service.size, max(k_max, 1), 2))
    windows[..., 0], windows[..., 1] = np.inf, -np.inf
    for i, wl in enumerate(time_windows):
        if len(wl):
            windows[i, :len(wl)] = sorted((float(o), float(c)) for o, c in wl)
        else:
            windows[i, 0] = (-np.inf, np.inf)
    start, end, arrival, waiting, _ = _timeline(np.asarray(leg_distances, dtype=np.float64),
                                                float(speed), service, windows,
                                                float(shift_start), float(shift_end))
    return start, end, arrival, waiting


def _violations(prob: _Problem, r: int, route: Sequence[int], *,
                final: bool = True) -> tuple[str, ...]:
    """The rules of :data:`_RULES` that ``route`` breaks for robot ``r``, in that order.

    ``final=False`` checks a route that may still grow (a fixed prefix): the
    shipments it opens need not be closed.
    Shipment structure (both ends on the route, pickup first) is reported as
    ``"precedence"`` after the rules.
    """
    broken: list[str] = []
    idx = list(route)
    dist = prob.dist_of(r)
    legs = [prob.start_dist[r, idx[0]]] if idx else []
    legs += [dist[a, b] for a, b in itertools.pairwise(idx)]
    if idx and prob.has_end[r]:
        legs.append(prob.end_dist[idx[-1], r])
    distance = float(sum(legs))
    if not all(math.isfinite(x) for x in legs) or not all(prob.skilled[r, t] for t in idx):
        broken.append("unreachable")
    mt = prob.max_targets[r]
    if mt is not None and len(idx) > mt:
        broken.append("max_targets")
    sched = _schedule(prob, r, idx)
    if prob.n_dims and idx:
        cap = prob.capacity[r] * (1 + _TOL) + _TOL
        if (sched.departure_load > cap).any() or (sched.load > cap).any():
            broken.append("capacity")
    if sched.late:
        broken.append("time_window")
    if sched.end_time > prob.shift[r, 1] * (1 + _TOL) + _TOL:
        broken.append("shift")
    md = prob.max_distance[r]
    if md is not None and distance > md:
        broken.append("max_distance")
    position = {t: k for k, t in enumerate(idx)}
    for t in idx:
        other = int(prob.partner[t])
        if other < 0:
            continue
        if other not in position:
            if final or not prob.is_pickup[t]:
                broken.append("precedence")
                break
        elif prob.is_pickup[t] != (position[t] < position[other]):
            broken.append("precedence")
            break
    return tuple(broken)


def _route_duration(prob: _Problem, r: int, route: Sequence[int], distance: float) -> float:
    """``end_time - start_time`` of the route (``distance`` when nothing is timed)."""
    if not prob.timed:
        return float(distance / prob.speed[r] + prob.service[list(route)].sum())
    sched = _schedule(prob, r, route)
    return sched.end_time - sched.start_time


def _repair(prob: _Problem, routes: Sequence[Sequence[int]]) -> list[list[int]]:
    """``routes`` with stops taken off the end of each route that breaks a rule (never
    its fixed prefix; a shipment's other target goes with it) until none does.

    Engines work on rounded numbers; this keeps a route accepted in integers but
    over a bound in floats out of the answer.
    """
    out = []
    for r, route in enumerate(routes):
        kept = [int(t) for t in route]
        keep = len(prob.fixed[r])
        while len(kept) > keep and _violations(prob, r, kept):
            t = kept.pop()
            if prob.partner[t] >= 0 and prob.partner[t] in kept[keep:]:
                kept.remove(int(prob.partner[t]))
        out.append(kept)
    return out


def _plan_key(prob: _Problem, routes: Sequence[Sequence[int]],
              objective: str) -> tuple[tuple[int, ...], float, float]:
    """Sort key of a plan, smaller is better.

    Served targets per priority level (highest level first, negated), then the
    objective (total distance or makespan), then the total distance.
    """
    served = np.zeros(prob.n_targets, dtype=bool)
    for route in routes:
        served[list(route)] = True
    levels = np.unique(prob.priority)[::-1]
    counts = tuple(-int(np.count_nonzero(served & (prob.priority == level))) for level in levels)
    distance = [_route_distance(prob, r, route) for r, route in enumerate(routes)]
    total = float(sum(distance))
    if objective == "makespan":
        span = max((_route_duration(prob, r, route, d)
                    for r, (route, d) in enumerate(zip(routes, distance, strict=True))),
                   default=0.0)
        return counts, span, total
    return counts, total, total
