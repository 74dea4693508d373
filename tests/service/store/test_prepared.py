"""Prepared solver arrays kept beside each map: a restart loads them instead of rebuilding,
and a damaged file is detected, deleted and rebuilt, never used."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import planner.geodesic.preparation as preparation_module

ROUTE = {"from": [1.0, 1.0], "to": [17.0, 15.0]}


def _wait_for(path: Path) -> bytes:
    for _ in range(500):  # the file is written in the background after the preparation
        if path.exists():
            return path.read_bytes()
        time.sleep(0.02)
    raise AssertionError(f"{path} was never written")


def _prepared_file(tmp_path: Path, map_id: str) -> Path:
    return tmp_path / "data" / "prepared" / f"{map_id}.prep"


def _first(make_app: Any, body: Any, tmp_path: Path) -> tuple[str, float, bytes]:
    with TestClient(make_app()) as c:
        map_id = c.post("/v1/maps", json=body()).json()["map_id"]
        distance = c.post(f"/v1/maps/{map_id}/route", json=ROUTE).json()["distance"]
        return map_id, distance, _wait_for(_prepared_file(tmp_path, map_id))


def _no_rebuild(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: Any) -> Any:
        raise AssertionError("the solver was prepared afresh")

    monkeypatch.setattr(preparation_module, "build_topology", refuse)


def test_a_restart_loads_the_prepared_arrays(make_app, body, tmp_path, monkeypatch) -> None:
    map_id, distance, _ = _first(make_app, body, tmp_path)
    _no_rebuild(monkeypatch)
    with TestClient(make_app()) as c:  # a new process's cache, the same data directory
        r = c.post(f"/v1/maps/{map_id}/route", json=ROUTE)
        assert r.status_code == 200, r.text
        assert r.json()["distance"] == distance


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "other map"])
def test_a_damaged_prepared_file_is_rebuilt(make_app, body, tmp_path, damage) -> None:
    map_id, distance, good = _first(make_app, body, tmp_path)
    path = _prepared_file(tmp_path, map_id)
    if damage == "truncate":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "flip":
        flipped = bytearray(good)
        flipped[-100] ^= 0x10  # one bit of the payload
        path.write_bytes(bytes(flipped))
    elif damage == "garbage":
        path.write_bytes(b"not a prepared file")
    else:  # a valid file of another map's content under this name
        with TestClient(make_app()) as c:
            other = c.post("/v1/maps", json=body(name="other", obstacles=False)).json()["map_id"]
            c.post(f"/v1/maps/{other}/route", json=ROUTE)
            path.write_bytes(_wait_for(_prepared_file(tmp_path, other)))
    with TestClient(make_app()) as c:
        r = c.post(f"/v1/maps/{map_id}/route", json=ROUTE)
        assert r.status_code == 200, r.text
        assert r.json()["distance"] == distance
    for _ in range(500):  # rewritten in the background, intact again
        if path.exists() and path.read_bytes() == good:
            break
        time.sleep(0.02)
    assert path.read_bytes() == good


def test_deleting_a_map_deletes_its_prepared_arrays(make_app, body, tmp_path) -> None:
    map_id, _, _ = _first(make_app, body, tmp_path)
    with TestClient(make_app()) as c:
        assert c.delete(f"/v1/maps/{map_id}").status_code == 204
    assert not _prepared_file(tmp_path, map_id).exists()
    assert not any(p.name.startswith(".tmp-") for p in (tmp_path / "data" / "prepared").iterdir())


def test_an_upload_prepares_the_map_in_the_background(make_app, body, tmp_path) -> None:
    with TestClient(make_app()) as c:
        map_id = c.post("/v1/maps", json=body()).json()["map_id"]
        _wait_for(_prepared_file(tmp_path, map_id))  # no request asked for a route yet
        assert len(c.app.state.services.solvers) == 1  # type: ignore[attr-defined]


def test_a_restart_prefetches_the_last_used_maps(make_app, body, tmp_path, monkeypatch) -> None:
    map_id, distance, _ = _first(make_app, body, tmp_path)
    _no_rebuild(monkeypatch)
    with TestClient(make_app()) as c:  # no request yet: the start loads it
        solvers = c.app.state.services.solvers  # type: ignore[attr-defined]
        for _ in range(500):
            if len(solvers):
                break
            time.sleep(0.02)
        assert len(solvers) == 1
        metrics = c.app.state.services.metrics.registry  # type: ignore[attr-defined]
        assert metrics.get_sample_value("surfplan_solver_cache_misses_total") == 0.0
        r = c.post(f"/v1/maps/{map_id}/route", json=ROUTE)
        assert r.status_code == 200 and r.json()["distance"] == distance
        assert metrics.get_sample_value("surfplan_solver_cache_hits_total") == 1.0


def test_no_prefetch_when_it_is_off(make_app, body, tmp_path) -> None:
    _first(make_app, body, tmp_path)
    with TestClient(make_app(solver_prefetch=0)) as c:
        assert not any(t.name == "prefetch-solvers" for t in threading.enumerate())
        assert len(c.app.state.services.solvers) == 0  # type: ignore[attr-defined]


def test_a_stop_lets_the_prepared_file_be_written(make_app, body, tmp_path) -> None:
    with TestClient(make_app()) as c:
        map_id = c.post("/v1/maps", json=body()).json()["map_id"]
        assert c.post(f"/v1/maps/{map_id}/route", json=ROUTE).status_code == 200
    # the app has stopped: no waiting, the file is there and whole
    assert _prepared_file(tmp_path, map_id).exists()
    with TestClient(make_app()) as c:
        assert c.app.state.services.solvers.prepared_files.load(map_id) is not None  # type: ignore[attr-defined]
