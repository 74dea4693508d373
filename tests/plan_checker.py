"""Independent checks of fleet plans: every window, shift, load, precedence, profile and
fixed prefix, recomputed from the inputs without the planner's helpers.

:func:`check_fleet_plan` checks a :class:`planner.fleet.FleetPlan` against the arrays it
was planned on (and re-derives each unassigned reason from the rule documented in
:func:`planner.fleet.plan_fleet`); :func:`check_plan_answer` checks a ``/v1/plan`` JSON
answer against its request.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.testing import assert_allclose

TOL = 1e-7

RULES = ("unreachable", "max_targets", "capacity", "time_window", "shift", "max_distance")


def latest_departure(shift: tuple[float, float], come: list[float], begin: list[float],
                     close: list[float], end: float) -> tuple[float, list[float], list[float]]:
    """The documented schedule from the earliest one: delay the departure as long as the
    waiting allows, no service leaving its window, the end within the shift.

    Returns (start, service starts, waits) for earliest arrivals ``come``, service
    starts ``begin`` and the closes of their windows.
    """
    waits = [b - c for b, c in zip(begin, come, strict=True)]
    total = 0.0
    limit = math.inf
    acc = []
    for k, w in enumerate(waits):
        total += w
        acc.append(total)
        limit = min(limit, total + max(close[k] - begin[k], 0.0))
    d = max(0.0, min(total, limit, total + max(shift[1] - end, 0.0)))
    starts = [b + max(0.0, d - a) for b, a in zip(begin, acc, strict=True)]
    arrive = [c + max(0.0, d - (acc[k - 1] if k else 0.0)) for k, c in enumerate(come)]
    return shift[0] + d, starts, [max(s - a, 0.0) for s, a in zip(starts, arrive, strict=True)]


class Case:
    """A planner instance: arrays, robots, targets and shipments (see planner.fleet)."""

    def __init__(self, rt: Any, tt: Any, te: Any, robots: Sequence[Any], targets: Sequence[Any],
                 shipments: Sequence[Any] = ()) -> None:
        self.rt = np.asarray(rt, dtype=float)
        tt = np.array(tt, dtype=float)
        self.tt = tt[None] if tt.ndim == 2 else tt
        n_t = self.rt.shape[1]
        for p in range(self.tt.shape[0]):
            np.fill_diagonal(self.tt[p], 0.0)
        self.te = np.zeros((n_t, len(robots)))
        for r, robot in enumerate(robots):
            if robot.has_end:
                self.te[:, r] = np.asarray(te, dtype=float)[:, r]
        self.robots, self.targets, self.shipments = list(robots), list(targets), list(shipments)
        self.partner = {s.pickup: s.delivery for s in shipments}
        self.partner.update({s.delivery: s.pickup for s in shipments})
        self.pickups = {s.pickup for s in shipments}
        dims = [len(x) for x in (*(r.capacity for r in robots), *(t.delivery for t in targets),
                                 *(t.pickup for t in targets), *(s.amount for s in shipments))]
        self.n_d = max(dims, default=0)

    def vec(self, values: Sequence[float]) -> np.ndarray:
        out = np.zeros(self.n_d)
        out[:len(values)] = values
        return out

    def legs(self, r: int, route: Sequence[int]) -> list[float]:
        if not route:
            return []
        tt = self.tt[self.robots[r].profile]
        out = [float(self.rt[r, route[0]])] + [float(tt[a, b]) for a, b in
                                               itertools.pairwise(route)]
        if self.robots[r].has_end:
            out.append(float(self.te[route[-1], r]))
        return out

    def change(self, t: int) -> np.ndarray:
        c = self.vec(self.targets[t].pickup) - self.vec(self.targets[t].delivery)
        for s in self.shipments:
            if s.pickup == t:
                c += self.vec(s.amount)
            if s.delivery == t:
                c -= self.vec(s.amount)
        return c

    def schedule(self, r: int, route: Sequence[int]) -> tuple[float, float, list[float],
                                                               list[float], bool]:
        """(start, end, service starts, waits, every service inside a window)."""
        robot = self.robots[r]
        legs = self.legs(r, route)
        shift0 = robot.shift[0] if robot.shift else 0.0
        now, ok = shift0, True
        comes, begins, closes = [], [], []
        for k, t in enumerate(route):
            come = now + legs[k] / robot.speed
            windows = sorted(self.targets[t].time_windows) or [(-math.inf, math.inf)]
            begin, close = None, math.inf
            for o, c in windows:
                if come <= c * (1 + 1e-9) + 1e-9:
                    begin, close = max(come, o), c
                    break
            if begin is None:
                ok, begin = False, come
            comes.append(come)
            begins.append(begin)
            closes.append(close)
            now = begin + self.targets[t].service_time
        if not route:
            return shift0, shift0, [], [], True
        if robot.has_end:
            now += legs[-1] / robot.speed
        shift = robot.shift if robot.shift else (0.0, math.inf)
        if not ok:
            return shift0, now, begins, [b - c for b, c in zip(begins, comes, strict=True)], ok
        start, starts, waits = latest_departure(shift, comes, begins, closes, now)
        return start, now, starts, waits, ok

    def loads(self, r: int, route: Sequence[int]) -> tuple[np.ndarray, list[np.ndarray]]:
        departure = sum((self.vec(self.targets[t].delivery) for t in route), self.vec([]))
        out, load = [], departure.copy()
        for t in route:
            load = load + self.change(t)
            out.append(load.copy())
        return departure, out

    def violations(self, r: int, route: Sequence[int]) -> list[str]:
        """Rules of RULES that ``route`` breaks, plus "precedence" / "fixed"."""
        robot = self.robots[r]
        broken = []
        legs = self.legs(r, route)
        skilled = all(set(self.targets[t].skills) <= set(robot.skills) for t in route)
        if not all(math.isfinite(x) for x in legs) or not skilled:
            broken.append("unreachable")
        if robot.max_targets is not None and len(route) > robot.max_targets:
            broken.append("max_targets")
        departure, loads = self.loads(r, route)
        cap = self.vec(robot.capacity)
        if route and any((x > cap * (1 + 1e-9) + 1e-9).any() for x in [departure, *loads]):
            broken.append("capacity")
        if "unreachable" not in broken:
            _, end, _, _, in_window = self.schedule(r, route)
            if not in_window:
                broken.append("time_window")
            if robot.shift is not None and end > robot.shift[1] * (1 + 1e-9) + 1e-9:
                broken.append("shift")
        if robot.max_distance is not None and sum(legs) > robot.max_distance:
            broken.append("max_distance")
        where = {t: k for k, t in enumerate(route)}
        for t in route:
            other = self.partner.get(t)
            if other is not None and (other not in where
                                      or (t in self.pickups) != (where[t] < where[other])):
                broken.append("precedence")
                break
        ids = [self.targets[t].id for t in route[:len(robot.fixed)]]
        if ids != list(robot.fixed):
            broken.append("fixed")
        return broken

    def reachable(self, r: int, t: int) -> bool:
        """A route of finite legs through ``t`` over targets the robot is skilled for."""
        robot = self.robots[r]
        tt = self.tt[robot.profile]
        allowed = [set(x.skills) <= set(robot.skills) for x in self.targets]
        if not allowed[t]:
            return False

        def grow(seed: set[int], step: Any) -> set[int]:
            seen, todo = set(seed), list(seed)
            while todo:
                a = todo.pop()
                for b in range(len(self.targets)):
                    if allowed[b] and b not in seen and step(a, b):
                        seen.add(b)
                        todo.append(b)
            return seen

        n = len(self.targets)
        forward = grow({b for b in range(n) if allowed[b] and np.isfinite(self.rt[r, b])},
                       lambda a, b: bool(np.isfinite(tt[a, b])))
        if t not in forward:
            return False
        if not robot.has_end:
            return True
        backward = grow({b for b in range(n) if allowed[b] and np.isfinite(self.te[b, r])},
                        lambda a, b: bool(np.isfinite(tt[b, a])))
        return t in backward

    def expected_reason(self, routes: list[list[int]], stops: list[int]) -> str:
        """The documented rule, from scratch."""
        if not all(any(set(self.targets[s].skills) <= set(r.skills) for r in self.robots)
                   for s in stops):
            return "skills"
        candidates = [r for r in range(len(self.robots))
                      if all(self.reachable(r, s) for s in stops)]
        if not candidates:
            return "unreachable"
        best: tuple[float, int] | None = None
        tried: dict[int, list[tuple[float, list[str]]]] = {}
        for r in candidates:
            route = routes[r]
            keep = len(self.robots[r].fixed)
            base = sum(self.legs(r, route))
            if len(stops) == 1:
                options = [[*route[:p], stops[0], *route[p:]] for p in range(keep, len(route) + 1)]
            else:
                a, b = stops
                options = [[*route[:p], a, *route[p:q], b, *route[q:]]
                           for p in range(keep, len(route) + 1) for q in range(p, len(route) + 1)]
            tried[r] = []
            for new in options:
                broken = self.violations(r, new)
                if not broken:
                    return "time_limit"
                if "unreachable" in broken:
                    continue
                delta = sum(self.legs(r, new)) - base
                tried[r].append((delta, broken))
                if best is None or (delta, r) < best:
                    best = (delta, r)
        if best is None:
            return "unreachable"
        options_r = tried[best[1]]
        for rule in RULES[1:]:
            if all(rule in broken for _, broken in options_r):
                return rule
        cheapest = min(options_r, key=lambda x: x[0])[1]
        return next(rule for rule in RULES if rule in cheapest)


def check_fleet_plan(plan: Any, case: Case, *, reasons: bool = True
                     ) -> tuple[tuple[int, ...], float, float]:
    """Assert every rule on ``plan``; return (served per level, total, makespan)."""
    robots, targets = case.robots, case.targets
    assert [route.robot for route in plan.routes] == [r.id for r in robots]
    seen: list[int] = []
    spans = []
    for r, (route, robot) in enumerate(zip(plan.routes, robots, strict=True)):
        idx = list(route.target_indices)
        assert route.targets == [targets[t].id for t in idx]
        seen += idx
        broken = case.violations(r, idx)
        assert broken == [], (robot.id, idx, broken)
        assert_allclose(route.distance, sum(case.legs(r, idx)), rtol=1e-12, atol=1e-12)
        start, end, starts, waits, _ = case.schedule(r, idx)
        assert_allclose([route.start_time, route.end_time], [start, end], rtol=TOL, atol=TOL)
        assert_allclose(route.duration, end - start, rtol=TOL, atol=TOL)
        assert len(route.stops) == len(idx)
        if idx:
            assert_allclose([s.arrival for s in route.stops], starts, rtol=TOL, atol=TOL)
            assert_allclose([s.waiting for s in route.stops], waits, rtol=TOL, atol=TOL)
            _, loads = case.loads(r, idx)
            if case.n_d:
                assert_allclose([list(s.load) for s in route.stops], loads, rtol=TOL, atol=TOL)
        spans.append(end - start)
    index_of = {x.id: t for t, x in enumerate(targets)}
    unassigned = {index_of[tid]: reason for tid, reason in plan.unassigned}
    assert len(unassigned) == len(plan.unassigned)
    assert sorted(seen + list(unassigned)) == list(range(len(targets)))
    for t in unassigned:
        assert targets[t].id not in {f for r in robots for f in r.fixed}
        if t in case.partner:
            assert unassigned.get(case.partner[t]) == unassigned[t]  # both ends, one reason
    if reasons:
        routes = [list(route.target_indices) for route in plan.routes]
        for t, reason in unassigned.items():
            stops = [t] if t not in case.partner else sorted(
                (t, case.partner[t]), key=lambda s: s not in case.pickups)
            assert reason == case.expected_reason(routes, stops), (targets[t].id, reason)
    assert_allclose(plan.total_distance, sum(r.distance for r in plan.routes), rtol=1e-12)
    assert_allclose(plan.makespan, max(spans, default=0.0), rtol=TOL, atol=TOL)
    levels = sorted({x.priority for x in targets}, reverse=True)
    served = tuple(sum(1 for t in seen if targets[t].priority == level) for level in levels)
    return served, plan.total_distance, plan.makespan


# ------------------------------------------------------------------ HTTP answers


def check_plan_answer(request: dict[str, Any], answer: dict[str, Any]) -> None:
    """Every v1.1 rule on a ``/v1/plan`` answer, recomputed from the request and the
    answered leg distances: windows, shifts, loads, precedence, profiles, fixed prefixes,
    and arrivals consistent with the legs."""
    robots = request["robots"]
    targets = {t["id"]: t for t in request.get("targets", [])}
    stops: dict[str, dict[str, Any]] = dict(targets)
    shipment_of: dict[str, tuple[str, str]] = {}
    for s in request.get("shipments", []):
        for end in ("pickup", "delivery"):
            stops[f"{s['id']}:{end}"] = {**s[end], "skills": s.get("skills", []),
                                          "_amount": s.get("amount", []), "_end": end}
            shipment_of[f"{s['id']}:{end}"] = (s["id"], end)
    assert [r["robot"] for r in answer["routes"]] == [r["id"] for r in robots]
    placed = [t for r in answer["routes"] for t in r["targets"]]
    assert len(placed) == len(set(placed))
    unassigned = [u["target"] for u in answer["unassigned"]]
    assert len(unassigned) == len(set(unassigned))
    expected = set(targets) | {s["id"] for s in request.get("shipments", [])}
    got = {t for t in placed if t in targets} | {shipment_of[t][0] for t in placed
                                                 if t in shipment_of} | set(unassigned)
    assert got == expected and not (set(unassigned) & {shipment_of[t][0] for t in placed
                                                          if t in shipment_of})
    n_d = max([len(r.get("capacity", [])) for r in robots]
              + [len(s.get("delivery", [])) for s in targets.values()]
              + [len(s.get("pickup", [])) for s in targets.values()]
              + [len(s.get("amount", [])) for s in request.get("shipments", [])] + [0])

    def vec(values: Sequence[float]) -> np.ndarray:
        out = np.zeros(n_d)
        out[:len(values)] = values
        return out

    total = 0.0
    for route, robot in zip(answer["routes"], robots, strict=True):
        assert route["profile"] == robot.get("profile")
        names = route["targets"]
        fixed = robot.get("fixed", [])
        assert names[:len(fixed)] == fixed, (robot["id"], names, fixed)
        for skill_stop in names:
            assert set(stops[skill_stop].get("skills", [])) <= set(robot.get("skills", []))
        where = {n: k for k, n in enumerate(names)}
        for n in names:
            if n in shipment_of:
                sid, end = shipment_of[n]
                other = f"{sid}:{'delivery' if end == 'pickup' else 'pickup'}"
                assert other in where, (n, "its other end is on the same route")
                assert (where[n] < where[other]) == (end == "pickup")
        shift = robot.get("shift") or [0.0, math.inf]
        legs = route["legs"]
        if not names:
            assert legs == [] and route["distance"] == 0.0
            assert_allclose([route["start_time"], route["end_time"]], [shift[0], shift[0]])
            continue
        has_end = robot.get("end") is not None or robot.get("return_to_start")
        assert len(legs) == len(names) + (1 if has_end else 0)
        assert_allclose(sum(leg["distance"] for leg in legs), route["distance"], rtol=1e-9)
        speed = robot.get("speed", 1.0)
        now = shift[0]
        departure = sum((vec(stops[n].get("delivery", [])) for n in names), vec([]))
        load = departure.copy()
        cap = vec(robot.get("capacity", []))
        assert (departure <= cap + 1e-9).all(), (robot["id"], "departure load")
        comes, begins, closes = [], [], []
        for k, n in enumerate(names):
            leg = legs[k]
            come = now + leg["distance"] / speed
            stop = stops[n]
            windows = sorted(stop.get("time_windows", [])) or [[-math.inf, math.inf]]
            pick = next(((max(come, o), c) for o, c in windows if come <= c + 1e-6), None)
            assert pick is not None, (n, "arrives after every window")
            comes.append(come)
            begins.append(pick[0])
            closes.append(pick[1])
            if n in shipment_of:
                amount = vec(stop["_amount"])
                load = load + (amount if stop["_end"] == "pickup" else -amount)
            else:
                load = load - vec(stop.get("delivery", [])) + vec(stop.get("pickup", []))
            assert (load <= cap + 1e-9).all() and (load >= -1e-9).all(), (robot["id"], n)
            assert_allclose(leg["load"], load.tolist(), atol=1e-9)
            now = pick[0] + stop.get("service_time", 0.0)
        end_now = now + (legs[-1]["distance"] / speed if has_end else 0.0)
        start, starts, waits = latest_departure((shift[0], shift[1]), comes, begins, closes,
                                                end_now)
        assert_allclose(route["start_time"], start, rtol=1e-9, atol=1e-6)
        for k, n in enumerate(names):
            windows = sorted(stops[n].get("time_windows", [])) or [[-math.inf, math.inf]]
            assert_allclose(legs[k]["arrival"], starts[k], rtol=1e-9, atol=1e-6)
            assert_allclose(legs[k]["waiting"], waits[k], rtol=1e-9, atol=1e-6)
            assert any(o - 1e-6 <= legs[k]["arrival"] <= c + 1e-6 for o, c in windows)
        if has_end:
            now += legs[-1]["distance"] / speed
            assert_allclose(legs[-1]["arrival"], now, rtol=1e-9, atol=1e-6)
        assert_allclose(route["end_time"], now, rtol=1e-9, atol=1e-6)
        assert route["end_time"] <= shift[1] + 1e-6, (robot["id"], "shift")
        assert_allclose(route["duration"], route["end_time"] - route["start_time"],
                        rtol=1e-9, atol=1e-6)
        if robot.get("max_targets") is not None:
            assert len(names) <= robot["max_targets"]
        if robot.get("max_distance") is not None:
            assert route["distance"] <= robot["max_distance"] * (1 + 1e-9)
        total += route["distance"]
    assert_allclose(answer["summary"]["total_distance"], total, rtol=1e-9)
    assert_allclose(answer["summary"]["makespan"],
                    max((r["duration"] for r in answer["routes"]), default=0.0), rtol=1e-9)
