"""``/v1/plan`` on a real stored map with the real fleet solver."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

FAST = 1500  # ms: small problems, short solver budget


def plan(client: TestClient, map_id: str, **fields: Any) -> Any:
    body = {"map_id": map_id, "time_limit_ms": FAST, **fields}
    return client.post("/v1/plan", json=body)


def check_plan(answer: dict[str, Any], robots: list[dict], targets: list[dict]) -> None:
    """Invariants of every plan answer (and every v1.1 rule of the shared checker)."""
    from plan_checker import check_plan_answer

    check_plan_answer({"robots": robots, "targets": targets}, answer)
    assert [r["robot"] for r in answer["routes"]] == [r["id"] for r in robots]
    seen = [t for r in answer["routes"] for t in r["targets"]]
    seen += [u["target"] for u in answer["unassigned"]]
    assert sorted(seen) == sorted(t["id"] for t in targets)  # each target exactly once
    total = 0.0
    for route, robot in zip(answer["routes"], robots, strict=True):
        legs = route["legs"]
        if not route["targets"]:
            assert legs == [] and route["distance"] == 0.0
            continue
        names = [robot["id"], *route["targets"]]
        if robot.get("end") is not None or robot.get("return_to_start"):
            names.append(f"{robot['id']}:end")
        assert [leg["from"] for leg in legs] == names[:-1]
        assert [leg["to"] for leg in legs] == names[1:]
        assert_allclose(sum(leg["distance"] for leg in legs), route["distance"], rtol=1e-9)
        for a, b in itertools.pairwise(legs):
            assert a["geometry"]["coordinates"][-1] == b["geometry"]["coordinates"][0]
        for leg in legs:
            coords = np.asarray(leg["geometry"]["coordinates"])
            length = float(np.linalg.norm(np.diff(coords, axis=0), axis=1).sum())
            assert_allclose(length, leg["distance"], rtol=1e-6, atol=1e-9)
        total += route["distance"]
    summary = answer["summary"]
    assert_allclose(summary["total_distance"], total, rtol=1e-9)
    assert summary["assigned"] + summary["unassigned"] == len(targets)
    assert set(summary["timings_ms"]) >= {"matrix", "solve", "geometry"}


TARGETS = [
    {"id": "t1", "location": [3.0, 16.0]},
    {"id": "t2", "location": [16.0, 3.0], "service_time": 2.0},
    {"id": "t3", "location": [15.0, 15.0], "priority": 2},
    {"id": "t4", "location": [5.0, 5.0]},
]


def test_plan_covers_every_target_and_robot(client: TestClient, map_id: str) -> None:
    robots = [{"id": "r1", "start": [1, 1]},
              {"id": "r2", "start": [18, 18], "return_to_start": True},
              {"id": "r3", "start": [1, 18], "end": [10, 18]}]
    r = plan(client, map_id, robots=robots, targets=TARGETS)
    assert r.status_code == 200, r.text
    answer = r.json()
    assert (answer["map_id"], answer["objective"], answer["method"]) == (
        map_id, "total_distance", "extended")
    assert answer["unassigned"] == []
    check_plan(answer, robots, TARGETS)


def test_open_route_of_one_robot(client: TestClient, map_id: str) -> None:
    robots = [{"id": "solo", "start": [0, 0], "speed": 2.0}]
    answer = plan(client, map_id, robots=robots, targets=TARGETS, objective="makespan").json()
    check_plan(answer, robots, TARGETS)
    route = answer["routes"][0]
    assert sorted(route["targets"]) == ["t1", "t2", "t3", "t4"]
    assert_allclose(route["duration"], route["distance"] / 2.0 + 2.0, rtol=1e-9)
    assert_allclose(answer["summary"]["makespan"], route["duration"], rtol=1e-9)


def test_unassigned_reasons(client: TestClient, map_id: str) -> None:
    robots = [{"id": "r1", "start": [1, 1], "max_targets": 1, "skills": ["lift"]}]
    targets = [
        {"id": "in-rock", "location": [9.5, 9.5]},
        {"id": "off-map", "location": [50.0, 2.0]},
        {"id": "needs-drill", "location": [4.0, 4.0], "skills": ["drill"]},
        {"id": "near", "location": [2.0, 2.0], "priority": 5},
        {"id": "far", "location": [18.0, 18.0]},
    ]
    answer = plan(client, map_id, robots=robots, targets=targets).json()
    check_plan(answer, robots, targets)
    reasons = {u["target"]: u["reason"] for u in answer["unassigned"]}
    assert reasons == {"in-rock": "in_obstacle", "off-map": "outside_map",
                       "needs-drill": "skills", "far": "max_targets"}
    assert answer["routes"][0]["targets"] == ["near"]


def test_no_geometry_and_no_targets(client: TestClient, map_id: str) -> None:
    robots = [{"id": "r1", "start": [1, 1]}, {"id": "idle", "start": [2, 2]}]
    answer = plan(client, map_id, robots=robots, targets=TARGETS[:1], geometry=False).json()
    legs = [leg for route in answer["routes"] for leg in route["legs"]]
    assert legs and all(leg["geometry"] is None for leg in legs)
    empty = plan(client, map_id, robots=robots, targets=[]).json()
    assert [r["targets"] for r in empty["routes"]] == [[], []]
    assert empty["summary"]["total_distance"] == 0.0


@pytest.mark.parametrize(
    ("robot", "code", "field"),
    [({"id": "lost", "start": [-1, 5]}, "OutsideMap", "start"),
     ({"id": "stuck", "start": [1, 1], "end": [9.5, 9.5]}, "InObstacle", "end")],
)
def test_bad_robot_fails_the_request(client: TestClient, map_id: str, robot, code, field,
                                     error) -> None:
    robots = [{"id": "ok", "start": [1, 1]}, robot]
    body = error(plan(client, map_id, robots=robots, targets=TARGETS), 422, code)
    assert body["detail"]["robot"] == robot["id"] and body["detail"]["field"] == field
    assert robot["id"] in body["message"]


@pytest.mark.parametrize(
    "fields",
    [
        {"robots": []},
        {"robots": [{"id": "a", "start": [1, 1]}, {"id": "a", "start": [2, 2]}]},
        {"robots": [{"id": "a", "start": [1, 1]}],
         "targets": [{"id": "t", "location": [2, 2]}, {"id": "t", "location": [3, 3]}]},
        {"robots": [{"id": "a", "start": [1, 1], "speed": 0}]},
        {"robots": [{"id": "a", "start": [1, 1], "max_targets": -1}]},
        {"robots": [{"id": "a", "start": [1, 1], "max_distance": -1.0}]},
        {"robots": [{"id": "a", "start": [1, 1]}],
         "targets": [{"id": "t", "location": [2, 2], "service_time": -1}]},
        {"robots": [{"id": "a", "start": [1, 1], "end": [2, 2], "return_to_start": True}]},
        {"robots": [{"id": "a", "start": [1, 1]}], "time_limit_ms": 0},
        {"robots": [{"id": "a", "start": [1, 1]}], "objective": "fastest"},
        {"robots": [{"id": "", "start": [1, 1]}]},
    ],
)
def test_plan_validation(client: TestClient, map_id: str, fields, error) -> None:
    error(plan(client, map_id, **fields), 422, "InvalidInput")


def test_plan_limits(make_app, body, error) -> None:
    with TestClient(make_app(max_plan_robots=2, max_plan_targets=3,
                             max_time_limit_ms=1000)) as c:
        mid = c.post("/v1/maps", json=body()).json()["map_id"]
        three = [{"id": f"r{i}", "start": [1, 1 + i]} for i in range(3)]
        detail = error(plan(c, mid, robots=three), 413, "TooBig")["detail"]
        assert detail["limit"] == "max_plan_robots"
        detail = error(plan(c, mid, robots=three[:1], targets=TARGETS), 413, "TooBig")["detail"]
        assert detail["limit"] == "max_plan_targets"
        detail = error(plan(c, mid, robots=three[:1], time_limit_ms=1001), 413, "TooBig")["detail"]
        assert detail == {"limit": "max_time_limit_ms", "max": 1000, "got": 1001}


def test_unknown_map(client: TestClient, error) -> None:
    error(plan(client, "m_0123456789ab", robots=[{"id": "a", "start": [1, 1]}]),
          404, "MapNotFound")


def test_time_limit_too_short_is_a_timeout(client: TestClient, map_id: str, error) -> None:
    targets = [{"id": f"t{i}", "location": [1.0 + i, 17.0 - i]} for i in range(6)]
    body = error(plan(client, map_id, robots=[{"id": "a", "start": [1, 1]}], targets=targets,
                      time_limit_ms=1), 503, "Timeout")
    assert body["detail"]["reason"] == "time_limit"


@pytest.mark.parametrize("neighbours", [8, 0])  # 0: no leg is exact before the solve
@pytest.mark.parametrize("geometry", [True, False])
def test_every_leg_is_exact(client: TestClient, map_id: str, monkeypatch: pytest.MonkeyPatch,
                            geometry: bool, neighbours: int) -> None:
    """The solver ranks on upper bounds; each leg of the answer is the exact distance."""
    import service.usecases.plan

    monkeypatch.setattr(service.usecases.plan, "EXACT_NEIGHBOURS", neighbours)
    rng = np.random.default_rng(21)
    spots = [p for p in rng.uniform(0.5, 18.5, (60, 2)).tolist()
             if not (7.5 <= p[0] <= 11.5 and 7.5 <= p[1] <= 11.5)][:27]  # not on the rock
    robots = [{"id": f"r{i}", "start": spots[i]} for i in range(3)]
    robots[0]["return_to_start"] = True
    targets = [{"id": f"t{i}", "location": p} for i, p in enumerate(spots[3:])]
    # every leg is routed exactly after the solve: a limit that holds on a busy machine
    res = plan(client, map_id, robots=robots, targets=targets, geometry=geometry,
               time_limit_ms=20000)
    assert res.status_code == 200, res.text
    answer = res.json()
    where = {r["id"]: r["start"] for r in robots} | {t["id"]: t["location"] for t in targets}
    where |= {f"{r['id']}:end": r["start"] for r in robots}
    legs = [leg for route in answer["routes"] for leg in route["legs"]]
    assert len(legs) >= len(targets) and not answer["unassigned"]
    exact = client.post(f"/v1/maps/{map_id}/matrix", json={
        "sources": [where[leg["from"]] for leg in legs],
        "destinations": [where[leg["to"]] for leg in legs]}).json()["distances"]
    assert_allclose([leg["distance"] for leg in legs],
                    [exact[k][k] for k in range(len(legs))], rtol=1e-9)
    assert all((leg["geometry"] is not None) == geometry for leg in legs)


# ------------------------------------------------------------------- v1.1


def plan_checked(client: TestClient, map_id: str, **fields: Any) -> dict[str, Any]:
    """A plan answer (200) that passes every v1.1 rule of the checker."""
    from plan_checker import check_plan_answer

    body = {"map_id": map_id, "time_limit_ms": FAST, **fields}
    r = client.post("/v1/plan", json=body)
    assert r.status_code == 200, r.text
    answer = r.json()
    check_plan_answer(body, answer)
    return answer


def test_plan_v1_answers_pass_the_checker(client: TestClient, map_id: str) -> None:
    robots = [{"id": "a", "start": [1.0, 1.0]}, {"id": "b", "start": [18.0, 18.0],
                                                  "return_to_start": True}]
    answer = plan_checked(client, map_id, robots=robots, targets=TARGETS)
    assert all(r["profile"] is None for r in answer["routes"])
    for route in answer["routes"]:
        for leg in route["legs"]:
            assert leg["waiting"] == 0.0 and leg["load"] == []


def test_plan_with_windows_capacities_and_a_shipment(client: TestClient, map_id: str) -> None:
    robots = [{"id": "a", "start": [1.0, 1.0], "capacity": [3], "shift": [5.0, 400.0]},
              {"id": "b", "start": [18.0, 18.0], "capacity": [2], "speed": 2.0,
               "return_to_start": True}]
    targets = [
        {"id": "t1", "location": [3.0, 16.0], "time_windows": [[30.0, 60.0], [100.0, 140.0]],
         "delivery": [1]},
        {"id": "t2", "location": [16.0, 3.0], "service_time": 2.0, "delivery": [2]},
        {"id": "t3", "location": [15.0, 15.0], "pickup": [1], "time_windows": [[0.0, 200.0]]},
        {"id": "t4", "location": [5.0, 5.0], "delivery": [1]},
    ]
    shipments = [{"id": "box", "pickup": {"location": [2.0, 9.0], "service_time": 1.0},
                  "delivery": {"location": [17.0, 9.0], "time_windows": [[0.0, 300.0]]},
                  "amount": [1]}]
    answer = plan_checked(client, map_id, robots=robots, targets=targets,
                          shipments=shipments)
    placed = [t for r in answer["routes"] for t in r["targets"]]
    assert "box:pickup" in placed and "box:delivery" in placed
    assert answer["summary"]["unassigned"] == len(answer["unassigned"])
    # re-plan: robot a is committed to the pickup, then t4
    robots[0]["fixed"] = ["box:pickup", "t4"]
    again = plan_checked(client, map_id, robots=robots, targets=targets, shipments=shipments)
    assert again["routes"][0]["targets"][:2] == ["box:pickup", "t4"]


def test_plan_capacity_and_window_reasons(client: TestClient, map_id: str) -> None:
    robots = [{"id": "a", "start": [1.0, 1.0], "capacity": [1], "shift": [0.0, 100.0]}]
    targets = [{"id": "heavy", "location": [3.0, 3.0], "delivery": [2]},
               {"id": "late", "location": [4.0, 1.0], "time_windows": [[150.0, 160.0]]},
               {"id": "gone", "location": [5.0, 1.0], "time_windows": [[0.0, 0.5]]},
               {"id": "far", "location": [18.0, 18.0], "service_time": 90.0}]
    shipments = [{"id": "off", "pickup": {"location": [2.0, 2.0]},
                  "delivery": {"location": [50.0, 2.0]}}]
    answer = plan_checked(client, map_id, robots=robots, targets=targets, shipments=shipments)
    assert {u["target"]: u["reason"] for u in answer["unassigned"]} == {
        "heavy": "capacity", "late": "shift", "gone": "time_window", "far": "shift",
        "off": "outside_map"}


def test_plan_with_robot_profiles(client: TestClient, map_id: str) -> None:
    robots = [{"id": "wide", "start": [1.0, 1.0], "profile": "wide"},
              {"id": "plain", "start": [18.0, 1.0]}]
    targets = [{"id": "near-rock", "location": [12.0, 9.5]},
               {"id": "open", "location": [3.0, 16.0]}]
    profiles = [{"id": "wide", "clearance": 1.5}, {"id": "unused", "max_slope_deg": 5}]
    answer = plan_checked(client, map_id, robots=robots, targets=targets, profiles=profiles)
    assert [r["profile"] for r in answer["routes"]] == ["wide", None]
    # the target within the clearance of the rock can only go to the plain robot
    assert "near-rock" in answer["routes"][1]["targets"]
    only_wide = plan_checked(client, map_id, robots=robots[:1], targets=targets,
                             profiles=profiles)
    assert only_wide["unassigned"] == [{"target": "near-rock", "reason": "unreachable"}]


def test_plan_start_closed_by_the_profile(client: TestClient, map_id: str, error) -> None:
    robots = [{"id": "wide", "start": [12.0, 9.5], "profile": "wide"}]
    body = error(plan(client, map_id, robots=robots, targets=TARGETS,
                      profiles=[{"id": "wide", "clearance": 1.5}]), 422, "InObstacle")
    assert body["detail"]["robot"] == "wide" and body["detail"]["profile"] is True


@pytest.mark.parametrize(("change", "words"), [
    ({"targets": [{"id": "t", "location": [3, 3], "time_windows": [[5, 4]]}]},
     "closes before it opens"),
    ({"targets": [{"id": "t", "location": [3, 3], "delivery": [-1]}]}, ">= 0"),
    ({"robots": [{"id": "a", "start": [1, 1], "fixed": ["nope"]}]}, "not a target"),
    ({"robots": [{"id": "a", "start": [1, 1], "fixed": ["t", "t"]}]}, "already fixed"),
    ({"robots": [{"id": "a", "start": [1, 1], "profile": "ghost"}]}, "profile"),
    ({"shipments": [{"id": "s", "pickup": {"location": [2, 2]}, "delivery": {"location": [3, 2]},
                     "amount": [5]}]}, "no robot"),
    ({"shipments": [{"id": "t", "pickup": {"location": [2, 2]},
                     "delivery": {"location": [3, 2]}}]}, "duplicate"),
])
def test_plan_degenerate_v1_1_inputs(client: TestClient, map_id: str, error,
                                     change: dict[str, Any], words: str) -> None:
    fields = {"robots": [{"id": "a", "start": [1, 1]}],
              "targets": [{"id": "t", "location": [3, 3]}], **change}
    body = error(plan(client, map_id, **fields), 422, "InvalidInput")
    assert words in body["message"] or words in str(body.get("detail"))


def test_fixed_targets_a_profile_cannot_reach_are_named_in_a_sentence(client: TestClient,
                                                                      error) -> None:
    from schemas.maps import QUICK_START_MAP

    map_id = client.post("/v1/maps", json=QUICK_START_MAP).json()["map_id"]
    # 12 degrees and 1.5 m of clearance close every way from [0, 0] to [0, 3] on that map
    body = error(plan(client, map_id,
                      profiles=[{"id": "hauler", "max_slope_deg": 12, "clearance": 1.5}],
                      robots=[{"id": "r1", "start": [0, 0], "profile": "hauler",
                               "fixed": ["t1"]}],
                      targets=[{"id": "t1", "location": [0, 3]}]), 422, "InvalidInput")
    assert body["message"].startswith("robot 'r1': its fixed targets t1 cannot be reached: ")
    assert body["detail"] == {"robot": "r1", "field": "fixed", "targets": ["t1"],
                              "rule": "unreachable"}
