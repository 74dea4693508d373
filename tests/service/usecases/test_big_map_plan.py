"""A plan on a big map's terms (no edge searches: draped bounds) keeps its deadline and
answers only exact legs; a mid-size grid stands in for the 4M-vertex one."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner.geodesic import matrix

LIMIT_MS = 2500


@pytest.fixture
def big_rules(monkeypatch: pytest.MonkeyPatch) -> None:
    """A map of more than 10k vertices is planned as a map above the real limit is."""
    monkeypatch.setattr(matrix, "_EDGE_VERTICES", 10_000)


def test_a_big_maps_plan_keeps_its_deadline_with_exact_legs(make_app, big_rules) -> None:
    rng = np.random.default_rng(23)
    n = 181
    x = np.linspace(0.0, 1.0, n)
    z = 9.0 * np.sin(6.0 * x[None, :]) * np.cos(5.0 * x[:, None]) + rng.normal(0, 0.02, (n, n))
    with TestClient(make_app()) as client:
        mid = client.post("/v1/maps", json={"name": "big", "heightmap": {
            "z": np.round(z, 3).tolist(), "spacing": 0.5}}).json()["map_id"]
        solver = client.app.state.services.solvers.get(mid)  # type: ignore[attr-defined]
        assert matrix.edge_cap(solver) == 0.0
        pts = np.round(rng.uniform(5.0, 85.0, (3 + 24, 2)), 3)
        pts[:4] = np.round(pts[:4])  # integer coordinates: draped through grid vertices
        body = {"map_id": mid, "time_limit_ms": LIMIT_MS,
                "robots": [{"id": f"r{i}", "start": pts[i].tolist()} for i in range(3)],
                "targets": [{"id": f"t{i}", "location": p.tolist()}
                            for i, p in enumerate(pts[3:])]}
        # the fleet solver's processes start outside any limit: started by a first plan
        warm = {**body, "robots": body["robots"][:1], "targets": body["targets"][:1]}
        assert client.post("/v1/plan", json=warm).status_code == 200
        began = time.monotonic()
        r = client.post("/v1/plan", json=body)
        elapsed = time.monotonic() - began
    # the contract's bound: the limit and 10 %, from the request's arrival, and a margin
    # for a test client sharing two busy cores with the server's threads
    assert elapsed <= 1.1 * LIMIT_MS / 1000.0 + 1.5, elapsed
    if r.status_code == 503:  # a machine too slow for it: says what it needs
        assert r.json()["error"]["detail"]["needed_ms"] > 0
        return
    assert r.status_code == 200, r.text
    where = {f"r{i}": pts[i] for i in range(3)} | {f"t{i}": p for i, p in enumerate(pts[3:])}
    legs = [leg for route in r.json()["routes"] for leg in route["legs"]]
    assert legs
    exact = solver.pair_distances(np.array([where[leg["from"]] for leg in legs]),
                                  np.array([where[leg["to"]] for leg in legs]))
    np.testing.assert_allclose([leg["distance"] for leg in legs], exact, rtol=1e-9)
