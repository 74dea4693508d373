"""Jobs against a real ``surfplan serve``: a cancelled job stops using the CPU.

"The CPU is free within 1 s" is measured as CPU time: the server process and every
process under it (solver processes and their helpers) may spend at most a small share
of one core in the second that starts 1 s after ``DELETE`` answered.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.compute.workers import descendants

Server = Any  # the ``server`` fixture's class lives in conftest.py


@pytest.fixture(scope="module")
def server(module_server: Server) -> Server:
    return module_server

_TICK = os.sysconf("SC_CLK_TCK")
_IDLE_SHARE = 0.25  # CPU seconds allowed in the measured second (the requirement is ~0)


def _tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` and its live descendants."""
    total = 0.0
    for p in [pid, *descendants(pid)]:  # the tree the service kills on cancellation
        try:
            text = Path(f"/proc/{p}/stat").read_text()
        except OSError:
            continue  # gone meanwhile
        fields = text[text.rfind(")") + 2:].split()  # comm may hold spaces, parentheses
        total += (int(fields[11]) + int(fields[12])) / _TICK
    return total


def _cpu_in_second_after(server: Server, answered: float) -> float:
    """CPU seconds the server's tree used from ``answered + 1`` to ``answered + 2``."""
    time.sleep(max(0.0, answered + 1.0 - time.monotonic()))
    before = _tree_cpu_s(server.proc.pid)
    began = time.monotonic()
    time.sleep(1.0)
    used = _tree_cpu_s(server.proc.pid) - before
    return used / (time.monotonic() - began)  # per second of wall time


def _wait_for_phase(c: Any, job_id: str, phase: str, timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        view = c.get(f"/v1/jobs/{job_id}").json()
        assert view["status"] in ("queued", "running"), view
        if view["phase"] == phase:
            return dict(view)
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} never reached {phase}")


def _rough(size: int, seed: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    return np.round(rng.uniform(0.0, 3.0, (size, size)), 1).tolist()


def test_cancelled_plan_stops_its_solver_process(server: Server, terrain: dict) -> None:
    rng = np.random.default_rng(2)
    targets = [{"id": f"t{k}", "location": p}
               for k, p in enumerate(rng.uniform(0.5, 7.5, (150, 2)).round(3).tolist())]
    # the edge-graph matrix is quick, so the job spends its time in the fleet solve
    # (150 targets: a 3.25 s search, with a helper process on a second core)
    plan = {"map_id": None, "robots": [{"id": "r1", "start": [0.2, 0.2]},
                                       {"id": "r2", "start": [19.0, 19.0]}],
            "targets": targets, "method": "dijkstra", "time_limit_ms": 30000,
            "geometry": False}
    with server.client() as c:
        plan["map_id"] = c.post("/v1/maps", json=terrain).json()["map_id"]
        job_id = c.post("/v1/jobs", json={"kind": "plan", "request": plan}).json()["job_id"]
        _wait_for_phase(c, job_id, "solving")
        time.sleep(0.3)
        r = c.delete(f"/v1/jobs/{job_id}")
        answered = time.monotonic()
        assert r.status_code == 200, r.text
        view = r.json()
        assert (view["status"], view["phase"]) == ("cancelled", "solving"), view
        assert view["result"] is None and view["error"] is None
        assert _cpu_in_second_after(server, answered) < _IDLE_SHARE
        assert c.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"
        # a fresh solver process takes the killed one's place
        small = {**plan, "targets": targets[:5], "time_limit_ms": 2000}
        again = c.post("/v1/plan", json=small)
        assert again.status_code == 200, again.text
        assert again.json()["summary"]["assigned"] == 5


def test_cancelled_matrix_stops_its_searches(server: Server) -> None:
    body = {"name": "rough", "heightmap": {"z": _rough(97, 3), "spacing": 1.0}}
    points = np.random.default_rng(5).uniform(1.0, 95.0, (120, 2)).round(3).tolist()
    with server.client() as c:
        map_id = c.post("/v1/maps", json=body).json()["map_id"]
        job = c.post("/v1/jobs", json={"kind": "matrix", "map_id": map_id,
                                       "request": {"sources": points}}).json()
        seen = _wait_for_phase(c, job["job_id"], "matrix")
        time.sleep(0.5)
        r = c.delete(f"/v1/jobs/{job['job_id']}")
        answered = time.monotonic()
        view = r.json()
        assert view["status"] == "cancelled", view
        assert view["progress"] >= seen["progress"]
        assert _cpu_in_second_after(server, answered) < _IDLE_SHARE
        route = c.post(f"/v1/maps/{map_id}/route", json={"from": [2, 2], "to": [6, 5]})
        assert route.status_code == 200, route.text
