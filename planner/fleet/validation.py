"""The one validation gate of the fleet planner: inputs -> :class:`FleetProblem`.

:func:`validate_problem` checks every input once (per-entity checks of robots,
targets and shipments, then the arrays and the checks across entities) and returns
the immutable problem every engine trusts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import InvalidProblem
from planner.fleet.model import FleetProblem, Robot, Shipment, Target
from planner.fleet.timing import TOLERANCE, violations

__all__ = ["validate_problem"]


def validate_problem(robot_to_target: ArrayLike, target_to_target: ArrayLike,
                     target_to_end: ArrayLike | None, robots: Sequence[Robot],
                     targets: Sequence[Target], shipments: Sequence[Shipment] = ()
                     ) -> FleetProblem:
    """The one validation gate: check the problem and convert it to arrays.

    Parameters
    ----------
    robot_to_target, target_to_target, target_to_end, robots, targets, shipments
        As :func:`planner.fleet.plan_fleet` takes them.

    Returns
    -------
    FleetProblem
        The problem every engine trusts.

    Raises
    ------
    InvalidProblem
        The first check that fails, in the order: ids, robots, targets, distance
        arrays, skills, loads and shipments, fixed prefixes.
    """
    if len(robots) == 0:
        raise InvalidProblem("at least one robot is required", {"field": "robots"})
    _unique_ids([r.id for r in robots], "robot")
    _unique_ids([t.id for t in targets], "target")
    _unique_ids([s.id for s in shipments], "shipment")
    speed, max_targets, max_distance, shift = _robot_limits(robots)
    service, priority, windows = _target_fields(targets)
    profile = np.array([_profile(robot, r) for r, robot in enumerate(robots)], dtype=np.int64)
    has_end = np.array([bool(r.has_end) for r in robots], dtype=bool)
    start_dist, dists, end_dist = _distance_arrays(robot_to_target, target_to_target,
                                                   target_to_end, robots, len(targets),
                                                   profile, has_end)
    _check_magnitude(start_dist, dists[np.unique(profile)], end_dist, speed, service)
    skilled = _skilled(robots, targets)
    capacity, delivery, pickup, change, partner, is_pickup = _loads(robots, targets, shipments)
    fixed = _fixed(robots, targets, partner, is_pickup, skilled)
    _check_shipments_servable(shipments, skilled, capacity, change)
    reachable = _reachable(start_dist, dists, profile, end_dist, has_end, skilled)
    timed = bool(np.isfinite(windows).any() or (shift[:, 0] > 0).any()
                 or np.isfinite(shift[:, 1]).any())
    loaded = bool(np.any(delivery != 0) or np.any(change != 0))
    prob = FleetProblem(start_dist, dists, end_dist, profile, speed, service, priority,
                        max_targets, max_distance, has_end, skilled, reachable, shift, windows,
                        capacity, delivery, pickup, change, partner, is_pickup,
                        tuple(shipments), fixed, timed, loaded)
    _check_fixed_prefixes(prob, robots)
    return prob


def _robot_limits(robots: Sequence[Robot]
                  ) -> tuple[NDArray[np.float64], list[int | None], list[float | None],
                             NDArray[np.float64]]:
    """Speed (R,), max_targets, max_distance (None: unbounded) and shift (R, 2)."""
    n_r = len(robots)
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
    return speed, max_targets, max_distance, shift


def _target_fields(targets: Sequence[Target]
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """Service time (T,), priority (T,) and the padded windows (T, K, 2)."""
    n_t = len(targets)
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
    return service, priority, windows


def _distance_arrays(robot_to_target: ArrayLike, target_to_target: ArrayLike,
                     target_to_end: ArrayLike | None, robots: Sequence[Robot], n_t: int,
                     profile: NDArray[np.int64], has_end: NDArray[np.bool_]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Start (R, T), target (P, T, T, diagonal 0) and end (T, R) distances, checked."""
    n_r = len(robots)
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
    return start_dist, dists, end_dist


def _skilled(robots: Sequence[Robot], targets: Sequence[Target]) -> NDArray[np.bool_]:
    """(R, T): the robot holds every skill of the target."""
    skill_sets = [_skills(r.skills, f"robot {r.id!r}") for r in robots]
    needs = [_skills(t.skills, f"target {t.id!r}") for t in targets]
    return np.array([[need <= have for need in needs] for have in skill_sets],
                    dtype=bool).reshape(len(robots), len(targets))


def _check_shipments_servable(shipments: Sequence[Shipment], skilled: NDArray[np.bool_],
                              capacity: NDArray[np.float64],
                              change: NDArray[np.float64]) -> None:
    """A shipment takes a robot skilled for both ends that can carry it."""
    for ship in shipments:
        can = skilled[:, ship.pickup] & skilled[:, ship.delivery] & np.all(
            capacity + TOLERANCE >= np.maximum(change[ship.pickup], 0.0)[None], axis=1)
        if not can.any():
            raise InvalidProblem(f"shipment {ship.id!r}: no robot has the skills and the "
                                 "capacity to serve both its pickup and its delivery",
                                 {"shipment": ship.id})


def _check_fixed_prefixes(prob: FleetProblem, robots: Sequence[Robot]) -> None:
    """Each robot's fixed targets alone break no rule (shipments may stay open)."""
    for r, prefix in enumerate(prob.fixed):
        if prefix:
            broken = violations(prob, r, list(prefix), final=False)
            if broken:
                raise InvalidProblem(f"robot {robots[r].id!r}: its fixed targets alone break "
                                     f"{broken[0]}", {"robot": robots[r].id, "field": "fixed",
                                                      "rule": broken[0]})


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

