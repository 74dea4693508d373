"""End to end: a mixed fleet planned by the real server, then re-planned with fixed targets.

Two robot profiles on a terrain with a steep ridge and a rock: the map's own robots
climb the ridge, the hauler (slope limit, clearance) goes round it.  Windows,
capacities and one shipment; every answer passes the shared plan checker.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from plan_checker import check_plan_answer

Server = Any  # the ``server`` fixture's class lives in conftest.py

SIZE = 20
RIDGE_X = 14  # a wall 3 m high along x = 14 for y <= 12: about 70 degrees on both flanks
RIDGE_TOP = 3.0


def ridge_terrain() -> dict[str, Any]:
    x = np.arange(SIZE, dtype=float)
    z = 0.3 * np.sin(x[None, :] / 3.0) * np.cos(x[:, None] / 4.0)
    z[: 13, RIDGE_X] = RIDGE_TOP
    return {"name": "e2e-ridge",
            "heightmap": {"z": np.round(z, 6).tolist(), "spacing": 1.0, "origin": [0.0, 0.0]},
            "obstacles": [{"id": "rock", "polygon": [[5, 8], [8, 8], [8, 11], [5, 11]]}]}


PROFILES = [{"id": "hauler", "max_slope_deg": 20.0, "clearance": 1.0}]
ROBOTS = [
    {"id": "climber", "start": [1.0, 1.0], "capacity": [3], "speed": 1.5},
    {"id": "hauler", "start": [1.0, 17.0], "profile": "hauler", "capacity": [5],
     "shift": [0.0, 600.0], "return_to_start": True, "skills": ["crane"]},
    {"id": "east", "start": [18.0, 2.0], "capacity": [2], "shift": [10.0, 500.0]},
]
TARGETS = [
    {"id": "west", "location": [3.0, 4.0], "delivery": [1], "time_windows": [[0, 200]]},
    {"id": "north", "location": [10.0, 17.0], "delivery": [2], "service_time": 5.0},
    {"id": "beyond", "location": [17.0, 6.0], "delivery": [1],
     "time_windows": [[40, 120], [200, 400]]},
    {"id": "ridge-foot", "location": [16.0, 8.0], "pickup": [1], "skills": ["crane"]},
    {"id": "far", "location": [18.0, 18.0], "time_windows": [[60, 500]]},
    {"id": "in-rock", "location": [6.5, 9.5]},
]
SHIPMENTS = [{"id": "sample", "pickup": {"location": [2.0, 12.0], "service_time": 3.0},
              "delivery": {"location": [17.0, 14.0], "time_windows": [[0, 550]]},
              "amount": [1]}]


def test_mixed_fleet_plan_and_replan(server: Server) -> None:
    with server.client() as c:
        made = c.post("/v1/maps", json=ridge_terrain())
        assert made.status_code == 201, made.text
        body = {"map_id": made.json()["map_id"], "robots": ROBOTS, "targets": TARGETS,
                "shipments": SHIPMENTS, "profiles": PROFILES, "time_limit_ms": 4000}
        r = c.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text
        answer = r.json()
        check_plan_answer(body, answer)
        assert [route["profile"] for route in answer["routes"]] == [None, "hauler", None]
        assert {"target": "in-rock", "reason": "in_obstacle",
                "cause": "obstacle"} in answer["unassigned"]
        served = [t for route in answer["routes"] for t in route["targets"]]
        assert "sample:pickup" in served  # the shipment fits
        assert "ridge-foot" in answer["routes"][1]["targets"]  # only the hauler has a crane
        for leg in answer["routes"][1]["legs"]:  # it goes round the ridge, never over it
            z = np.asarray(leg["geometry"]["coordinates"])[:, 2]
            assert z.max() < 1.0, (leg["from"], leg["to"])

        # re-plan: each robot keeps its first target (the shipment's pickup with its
        # robot), the rest is planned again after it
        fixed_body = {**body, "robots": [
            {**robot, "fixed": route["targets"][:1]}
            for robot, route in zip(ROBOTS, answer["routes"], strict=True)]}
        again = c.post("/v1/plan", json=fixed_body)
        assert again.status_code == 200, again.text
        replanned = again.json()
        check_plan_answer(fixed_body, replanned)
        for robot, route in zip(fixed_body["robots"], replanned["routes"], strict=True):
            assert route["targets"][:len(robot["fixed"])] == robot["fixed"]

        # a fixed target listed twice is refused
        twice = {**body, "robots": [{**ROBOTS[0], "fixed": ["west"]},
                                    {**ROBOTS[1], "fixed": ["west"]}, ROBOTS[2]]}
        bad = c.post("/v1/plan", json=twice)
        assert bad.status_code == 422 and bad.json()["code"] == "InvalidInput"
