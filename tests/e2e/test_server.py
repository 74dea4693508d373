"""End to end: the real server process, real sockets, real files, restarts and crashes."""

from __future__ import annotations

import json
import os
import socket
import time
from typing import Any

Server = Any  # the ``server`` fixture's class lives in conftest.py

ROUTE = {"from": [1.0, 1.0], "to": [18.0, 17.0]}
MATRIX = {"sources": [[1, 1], [2, 15]], "destinations": [[17, 3], [15, 16], [9.5, 12]]}
PLAN_ROBOTS = [{"id": "r1", "start": [1, 1]}, {"id": "r2", "start": [18, 18],
                                                 "return_to_start": True}]
PLAN_TARGETS = [{"id": "t1", "location": [3, 16]}, {"id": "t2", "location": [16, 3]},
                {"id": "t3", "location": [15, 15]}, {"id": "in-rock", "location": [9.5, 9.5]}]


def test_serve_route_matrix_plan_and_restart(server: Server, terrain: dict) -> None:
    with server.client() as c:
        assert c.get("/readyz").json()["status"] == "ready"
        first = c.post("/v1/maps", json=terrain)
        assert first.status_code == 201, first.text
        meta = first.json()
        mid = meta["map_id"]
        again = c.post("/v1/maps", json=terrain)
        assert again.status_code == 200 and again.json() == meta

        route = c.post(f"/v1/maps/{mid}/route", json=ROUTE)
        assert route.status_code == 200, route.text
        assert route.json()["distance"] > 0
        matrix = c.post(f"/v1/maps/{mid}/matrix", json=MATRIX)
        assert matrix.status_code == 200, matrix.text
        plan = c.post("/v1/plan", json={"map_id": mid, "robots": PLAN_ROBOTS,
                                        "targets": PLAN_TARGETS, "time_limit_ms": 3000})
        assert plan.status_code == 200, plan.text
        answer = plan.json()
        assert [r["robot"] for r in answer["routes"]] == ["r1", "r2"]
        assert answer["unassigned"] == [{"target": "in-rock", "reason": "in_obstacle",
                                        "cause": "obstacle"}]
        assert sorted(t for r in answer["routes"] for t in r["targets"]) == ["t1", "t2", "t3"]
        bad = c.post(f"/v1/maps/{mid}/route", json={"from": [-5, 1], "to": [2, 2]})
        assert bad.status_code == 422 and bad.json()["code"] == "OutsideMap"
        assert "surfplan_maps 1.0" in c.get("/metrics").text

    server.stop()
    log_lines = [json.loads(line) for line in server.log_path.read_text().splitlines() if line]
    requests = [line for line in log_lines if line["logger"] == "surfplan.request"]
    assert {"method", "path", "status", "duration_ms"} <= set(requests[0])
    assert any(r["path"] == "/v1/maps/{map_id}/route" and r["status"] == 200 for r in requests)

    server.start()
    with server.client() as c:
        assert c.get("/v1/maps").json() == {"maps": [meta]}
        assert c.post(f"/v1/maps/{mid}/route", json=ROUTE).json() == route.json()
        assert c.post(f"/v1/maps/{mid}/matrix", json=MATRIX).json() == matrix.json()
        assert c.post("/v1/maps", json=terrain).status_code == 200


def _start_upload(server: Server, body: bytes) -> socket.socket:
    """Open a raw HTTP upload of ``body`` and send the headers only."""
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    head = (f"POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n").encode()
    sock.sendall(head)
    return sock


def _assert_store_intact(server: Server, meta: dict, terrain: dict) -> None:
    maps_dir = server.data_dir / "maps"
    with server.client() as c:
        assert c.get("/v1/maps").json() == {"maps": [meta]}
        mid = meta["map_id"]
        assert c.post(f"/v1/maps/{mid}/route", json=ROUTE).status_code == 200
        assert c.post("/v1/maps", json=terrain).status_code == 200
    leftovers = [n for n in os.listdir(maps_dir) if n.startswith(".tmp-")]
    assert leftovers == []  # unfinished writes of the dead process were removed


def test_sigkill_during_uploads_leaves_the_store_intact(server: Server, terrain: dict,
                                                        big_terrain: dict) -> None:
    with server.client() as c:
        meta = c.post("/v1/maps", json=terrain).json()
    big = big_terrain
    body = json.dumps(big).encode()

    # 1. Killed in the middle of receiving a large body, sent slowly.
    sock = _start_upload(server, body)
    for i in range(0, len(body) // 2, 16 * 1024):
        sock.sendall(body[i:i + 16 * 1024])
        time.sleep(0.01)
    server.kill()
    sock.close()
    server.start()
    _assert_store_intact(server, meta, terrain)

    # 2. Killed after the whole body arrived: while parsing, meshing or writing.
    for delay in (0.05, 0.6):
        sock = _start_upload(server, body)
        sock.sendall(body)
        time.sleep(delay)
        server.kill()
        sock.close()
        server.start()
        with server.client() as c:
            listed = c.get("/v1/maps").json()["maps"]
        # Either the write committed before the kill (then the map is whole) or it is absent.
        ids = [m["map_id"] for m in listed]
        assert meta["map_id"] in ids and len(ids) <= 2
        with server.client() as c:
            for m in listed:
                assert c.get(f"/v1/maps/{m['map_id']}").json() == m
        leftovers = [n for n in os.listdir(server.data_dir / "maps") if n.startswith(".tmp-")]
        assert leftovers == []

    # The same upload works afterwards and is served.
    with server.client() as c:
        r = c.post("/v1/maps", json=big)
        assert r.status_code in (200, 201), r.text
        mid = r.json()["map_id"]
        assert c.get(f"/v1/maps/{mid}").json() == r.json()
        assert c.post(f"/v1/maps/{mid}/route", json={"from": [1, 1], "to": [3, 2]}
                      ).status_code == 200
    _assert_store_intact_two(server, meta)


def _assert_store_intact_two(server: Server, meta: dict) -> None:
    with server.client() as c:
        listed = c.get("/v1/maps").json()["maps"]
        assert meta in listed and len(listed) == 2
        assert c.post(f"/v1/maps/{meta['map_id']}/route", json=ROUTE).status_code == 200
