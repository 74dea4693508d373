"""The same exact matrix asked twice of one cached solver, on rough ground, through a real
app: the two answers agree, and each entry is the exact MMP geodesic (pygeodesic).

The map is the 97 x 97 rough heightmap of the job tests (uniform heights in 0..3 m
rounded to 0.1 m on a 1 m grid: many saddles and exact ties), the points nine of the
120 seeded ones of their 120-source matrix, chosen among those whose entries differed
between a solver's first matrix and its later ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from mmp_oracle import mmp_matrix  # exact MMP (pygeodesic)
from numpy.testing import assert_allclose

from planner.terrain import TerrainMesh

PICKED = [1, 5, 14, 22, 43, 69, 87, 88, 115]


def rough_map(size: int = 97, seed: int = 3) -> dict[str, Any]:
    z = np.round(np.random.default_rng(seed).uniform(0.0, 3.0, (size, size)), 1)
    return {"name": "rough", "heightmap": {"z": z.tolist(), "spacing": 1.0}}


def points() -> list[list[float]]:
    seeded = np.random.default_rng(5).uniform(1.0, 95.0, (120, 2)).round(3)
    return seeded[PICKED].tolist()


@pytest.fixture
def asked_twice(client: TestClient) -> dict[str, Any]:
    made = client.post("/v1/maps", json=rough_map())
    assert made.status_code == 201, made.text
    map_id = made.json()["map_id"]
    answers = []
    for _ in range(2):
        r = client.post(f"/v1/maps/{map_id}/matrix", json={"sources": points()})
        assert r.status_code == 200, r.text
        answers.append(r.json())
    _, arrays = client.app.state.services.store.load_arrays(map_id)  # type: ignore[attr-defined]
    return {"answers": answers, "terrain": TerrainMesh.from_arrays(arrays)}


def test_the_same_matrix_asked_twice_is_the_same_answer(asked_twice: dict[str, Any]) -> None:
    first, second = asked_twice["answers"]
    assert first["sources"] == second["sources"]
    assert_allclose(np.array(second["distances"]), np.array(first["distances"]), rtol=1e-9)


def test_every_entry_is_the_exact_geodesic(asked_twice: dict[str, Any]) -> None:
    answer = asked_twice["answers"][0]
    got = np.array(answer["distances"])
    want = mmp_matrix(asked_twice["terrain"], np.array(answer["sources"]))
    assert (got >= want * (1 - 1e-9)).all()  # never shorter than exact
    assert_allclose(got, want, rtol=1e-9)
