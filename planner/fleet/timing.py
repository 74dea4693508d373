"""Route arithmetic: distance, schedule, duration and the rules a route may break.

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
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.fleet.model import FleetProblem

__all__ = ["TOLERANCE", "Schedule", "plan_key", "repair", "route_distance", "route_duration",
           "schedule", "timeline", "violations"]


TOLERANCE = 1e-9  # relative slack of float comparisons of times and loads


def route_distance(prob: FleetProblem, r: int, route: Sequence[int]) -> float:
    """Float distance of ``route`` for robot ``r`` (0 when empty)."""
    if not route:
        return 0.0
    dist = prob.dist_of(r)
    total = prob.start_dist[r, route[0]]
    for a, b in itertools.pairwise(route):
        total += dist[a, b]
    return float(total + prob.end_dist[route[-1], r])


@dataclass(frozen=True)
class Schedule:
    """Times and loads of one route (see the module docstring)."""

    start_time: float
    end_time: float
    arrival: NDArray[np.float64]  # (n,) service starts
    waiting: NDArray[np.float64]  # (n,)
    load: NDArray[np.float64]  # (n, D) after each service
    departure_load: NDArray[np.float64]  # (D,)
    late: bool  # some service start is outside every window


def schedule(prob: FleetProblem, r: int, route: Sequence[int]) -> Schedule:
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
    return Schedule(start, end, arrival, waiting, load, departure, late)


def _timeline(legs: NDArray[np.float64], speed: float, service: NDArray[np.float64],
              windows: NDArray[np.float64], shift_start: float, shift_end: float = math.inf
              ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64], bool]:
    """Start, end, service starts (n,), waiting (n,) and whether a window is missed.

    ``legs`` has ``n`` entries (open route) or ``n + 1`` (the last one to the end);
    ``windows`` is ``(n, K, 2)`` in the padded layout of :class:`FleetProblem`.  The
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
        ok = np.flatnonzero(windows[k, :, 1] * (1 + TOLERANCE) + TOLERANCE >= come)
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


def violations(prob: FleetProblem, r: int, route: Sequence[int], *,
                final: bool = True) -> tuple[str, ...]:
    """The rules of :data:`RULES` that ``route`` breaks for robot ``r``, in that order.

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
    sched = schedule(prob, r, idx)
    if prob.n_dims and idx:
        cap = prob.capacity[r] * (1 + TOLERANCE) + TOLERANCE
        if (sched.departure_load > cap).any() or (sched.load > cap).any():
            broken.append("capacity")
    if sched.late:
        broken.append("time_window")
    if sched.end_time > prob.shift[r, 1] * (1 + TOLERANCE) + TOLERANCE:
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


def route_duration(prob: FleetProblem, r: int, route: Sequence[int], distance: float) -> float:
    """``end_time - start_time`` of the route (``distance`` when nothing is timed)."""
    if not prob.timed:
        return float(distance / prob.speed[r] + prob.service[list(route)].sum())
    sched = schedule(prob, r, route)
    return sched.end_time - sched.start_time


def repair(prob: FleetProblem, routes: Sequence[Sequence[int]]) -> list[list[int]]:
    """``routes`` with stops taken off the end of each route that breaks a rule (never
    its fixed prefix; a shipment's other target goes with it) until none does.

    Engines work on rounded numbers; this keeps a route accepted in integers but
    over a bound in floats out of the answer.
    """
    out = []
    for r, route in enumerate(routes):
        kept = [int(t) for t in route]
        keep = len(prob.fixed[r])
        while len(kept) > keep and violations(prob, r, kept):
            t = kept.pop()
            if prob.partner[t] >= 0 and prob.partner[t] in kept[keep:]:
                kept.remove(int(prob.partner[t]))
        out.append(kept)
    return out


def plan_key(prob: FleetProblem, routes: Sequence[Sequence[int]],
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
    distance = [route_distance(prob, r, route) for r, route in enumerate(routes)]
    total = float(sum(distance))
    if objective == "makespan":
        span = max((route_duration(prob, r, route, d)
                    for r, (route, d) in enumerate(zip(routes, distance, strict=True))),
                   default=0.0)
        return counts, span, total
    return counts, total, total
