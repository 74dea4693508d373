"""The fleet model: robots, targets, shipments, plans and the validated problem.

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

:class:`FleetProblem` is a problem that passed the one validation gate
(:func:`planner.fleet.validation.validate_problem`): immutable arrays that every
engine, the oracle and the reasons trust without checking again.  The time and load
rules of a route are in :mod:`planner.fleet.timing`.

This module is the bottom of the package's ladder: every other fleet module may
import it, it imports none of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["OBJECTIVES", "REASONS", "RULES", "TIME_MARGIN_S", "FleetPlan", "FleetProblem",
           "Robot", "RoutePlan", "Shipment", "Stop", "Target"]


OBJECTIVES = ("total_distance", "makespan")


# Every reason a target may be unassigned for, in the order they are decided (see
# plan_fleet's Notes).
REASONS = ("skills", "unreachable", "max_targets", "capacity", "time_window", "shift",
           "max_distance", "time_limit")


# Route rules in the order a violation is reported (the constraint names of timing.violations).
RULES = ("unreachable", "max_targets", "capacity", "time_window", "shift", "max_distance")


TIME_MARGIN_S = 0.02  # kept back from the time limit for building and reading the answer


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
class FleetProblem:
    """A validated problem; downstream code trusts these arrays.

    Built only by :func:`planner.fleet.validation.validate_problem`; frozen, as are its
    arrays by convention (no engine writes to them).
    """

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

