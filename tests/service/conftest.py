"""Fixtures of the service tests: real apps on temporary data directories."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from service.app import create_app
from service.core.settings import Settings

# A 20x20 heightmap (spacing 1, origin (0, 0)): a gentle wave with a square rock
# in the middle (x, y in [8, 11]).
SIZE = 20
ROCK = [[8.0, 8.0], [11.0, 8.0], [11.0, 11.0], [8.0, 11.0]]


def wave(size: int = SIZE) -> list[list[float]]:
    """Heights of a smooth terrain, ``z[row][col]``."""
    x = np.arange(size, dtype=float)
    z = 0.8 * np.sin(x[None, :] / 3.0) * np.cos(x[:, None] / 4.0)
    return [[round(float(v), 6) for v in row] for row in z]


def heightmap_body(name: str = "wave", *, obstacles: bool = True, **extra: Any) -> dict[str, Any]:
    """A ``POST /v1/maps`` body: the wave heightmap, optionally with the rock."""
    body: dict[str, Any] = {
        "name": name,
        "heightmap": {"z": wave(), "spacing": 1.0, "origin": [0.0, 0.0]},
    }
    if obstacles:
        body["obstacles"] = [{"id": "rock", "polygon": ROCK}]
    body.update(extra)
    return body


AppFactory = Callable[..., FastAPI]


@pytest.fixture
def make_app(tmp_path: Path) -> Iterator[AppFactory]:
    """Build apps on ``tmp_path / "data"`` (the same directory each call: a "restart")."""
    apps: list[FastAPI] = []

    def factory(**overrides: Any) -> FastAPI:
        overrides.setdefault("data_dir", tmp_path / "data")
        overrides.setdefault("workers", 2)
        app = create_app(Settings(**overrides))
        apps.append(app)
        return app

    yield factory
    for app in apps:
        app.state.services.pool.shutdown()


@pytest.fixture
def client(make_app: AppFactory) -> Iterator[TestClient]:
    """A client of a default app."""
    with TestClient(make_app()) as c:
        yield c


@pytest.fixture
def map_id(client: TestClient) -> str:
    """Id of the wave heightmap with the rock, uploaded to ``client``'s app."""
    r = client.post("/v1/maps", json=heightmap_body())
    assert r.status_code == 201, r.text
    return str(r.json()["map_id"])


def assert_error(response: Any, status: int, code: str) -> dict[str, Any]:
    """Check the error envelope and return its body."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/json")
    body: dict[str, Any] = response.json()
    assert set(body) == {"code", "message", "detail"}, body
    assert body["code"] == code, body
    assert isinstance(body["message"], str) and body["message"]
    return body


@pytest.fixture
def error() -> Callable[..., dict[str, Any]]:
    """The :func:`assert_error` helper as a fixture (test modules do not import conftest)."""
    return assert_error


@pytest.fixture
def body() -> Callable[..., dict[str, Any]]:
    """The :func:`heightmap_body` builder as a fixture."""
    return heightmap_body


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Compile (or load from numba's cache) the planner's kernels once per process.

    Otherwise the first matrix of a process pays the JIT and eats a plan's time limit.
    """
    from service.compute.kernels import load_kernels

    load_kernels()
