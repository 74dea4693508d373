"""The on-disk store: atomic writes, checksums, corruption handling, no pickles."""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from schemas.maps import Bounds, MapMeta
from service.core.errors import MapNotFound
from service.store import files
from service.store.maps import MapStore


def meta(map_id: str) -> MapMeta:
    return MapMeta(map_id=map_id, name="t", vertices=3, faces=1, passable_faces=1, obstacles=0,
                   bounds=Bounds(min=[0, 0, 0], max=[1, 1, 0]), created_at="2026-01-01T00:00:00Z")


ARRAYS = {"vertices": np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]),
          "faces": np.array([[0, 1, 2]], dtype=np.int64)}
A, B = "m_aaaaaaaaaaaa", "m_bbbbbbbbbbbb"


@pytest.fixture
def store(tmp_path: Path) -> MapStore:
    s = MapStore(tmp_path / "data")
    s.open()
    s.put(meta(A), ARRAYS)
    s.put(meta(B), ARRAYS)
    return s


def flip_byte(path: Path, offset: int) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        byte = f.read(1)
        f.seek(offset)
        f.write(bytes([byte[0] ^ 0x01]))


def test_round_trip_and_no_leftovers(store: MapStore) -> None:
    got_meta, arrays = store.load_arrays(A)
    assert got_meta == meta(A)
    for key, value in ARRAYS.items():
        np.testing.assert_array_equal(arrays[key], value)
        assert arrays[key].dtype == value.dtype
    assert sorted(os.listdir(store.maps_dir)) == [f"{A}.map", f"{B}.map"]  # no temp files
    assert [m.map_id for m in store.list()] == [A, B]


@pytest.mark.parametrize("where", ["magic", "header", "payload-start", "payload-end"])
def test_bit_flip_is_detected_and_set_aside(store: MapStore, where: str) -> None:
    path = store.maps_dir / f"{A}.map"
    size = path.stat().st_size
    offset = {"magic": 2, "header": 20, "payload-start": size - 200, "payload-end": size - 1}[where]
    flip_byte(path, offset)
    fresh = MapStore(store.root)  # a restarted process
    fresh.open()
    assert [m.map_id for m in fresh.list()] == [B]
    with pytest.raises(MapNotFound):
        fresh.load_arrays(A)
    assert not path.exists()
    assert len(os.listdir(store.quarantine_dir)) == 1
    assert fresh.load_arrays(B)[0].map_id == B


def test_corruption_seen_by_a_running_store(store: MapStore) -> None:
    store.load_arrays(A)
    flip_byte(store.maps_dir / f"{A}.map", (store.maps_dir / f"{A}.map").stat().st_size - 50)
    with pytest.raises(MapNotFound) as info:
        store.get(A)
    assert info.value.detail == {"map_id": A, "reason": "corrupt"}
    assert [m.map_id for m in store.list()] == [B]


def test_truncated_entry(store: MapStore) -> None:
    path = store.maps_dir / f"{A}.map"
    os.truncate(path, path.stat().st_size - 10)
    assert not store.exists(A)
    assert store.exists(B)


def test_header_naming_another_map(store: MapStore) -> None:
    os.replace(store.maps_dir / f"{A}.map", store.maps_dir / "m_cccccccccccc.map")
    assert [m.map_id for m in store.list()] == [B]


def test_pickled_payload_is_never_loaded(store: MapStore, tmp_path: Path) -> None:
    """A well-formed entry whose payload needs unpickling is refused, not executed."""
    import hashlib
    import io
    import json

    buf = io.BytesIO()
    np.savez(buf, vertices=np.array([{"evil": 1}], dtype=object))
    payload = buf.getvalue()
    header = json.dumps({"meta": meta("m_dddddddddddd").model_dump(mode="json"),
                         "payload_bytes": len(payload),
                         "payload_sha256": hashlib.sha256(payload).hexdigest()}).encode()
    data = (b"SFPMAP1\n" + struct.pack(">I", len(header)) + header
            + hashlib.sha256(header).digest() + payload)
    (store.maps_dir / "m_dddddddddddd.map").write_bytes(data)
    with pytest.raises(MapNotFound):
        store.load_arrays("m_dddddddddddd")


def test_unfinished_writes_are_removed_and_ignored(store: MapStore) -> None:
    dead = store.maps_dir / ".tmp-999999999-deadbeef-0123"
    dead.write_bytes(b"SFPMAP1\n partial")
    (store.maps_dir / "notes.txt").write_text("not a map")
    fresh = MapStore(store.root)
    fresh.open()
    assert not dead.exists()
    assert [m.map_id for m in fresh.list()] == [A, B]


def test_another_hosts_write_in_flight_is_left_alone(store: MapStore) -> None:
    """A replica in another container or host shares the directory: its pid means nothing
    here, so its temporary file is kept unless it is older than an hour."""
    in_flight = store.maps_dir / f".tmp-h0badc0de-{os.getpid()}-cafef00d-0123"
    abandoned = store.maps_dir / ".tmp-h0badc0de-1-cafef00d-4567"
    ours_dead = store.maps_dir / f".tmp-{files.HOST_TAG}-999999999-deadbeef-89ab"
    for path in (in_flight, abandoned, ours_dead):
        path.write_bytes(b"SFPMAP1\n partial")
    two_hours_ago = time.time() - 7200
    os.utime(abandoned, (two_hours_ago, two_hours_ago))
    MapStore(store.root).open()
    assert in_flight.exists()
    assert not abandoned.exists() and not ours_dead.exists()


def test_writers_of_one_id_exclude_each_other_across_stores(store: MapStore) -> None:
    """Two stores on one directory (two processes, as far as flock is concerned: each
    lock is its own open file) never hold the same id's lock at once."""
    other = MapStore(store.root)
    other.open()
    order: list[str] = []

    def second_writer() -> None:
        with other.lock(A):
            order.append("b")

    with store.lock(A):
        worker = threading.Thread(target=second_writer)
        worker.start()
        worker.join(timeout=0.5)
        assert worker.is_alive() and order == []  # blocked while the first holds it
        order.append("a")
    worker.join(timeout=30)
    assert order == ["a", "b"]


def test_unusable_directory_is_not_ready(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    s = MapStore(blocker / "data")
    s.open()
    assert s.ready() is not None


def test_corrupt_map_over_http(make_app, body, error) -> None:
    with TestClient(make_app()) as c:
        a = c.post("/v1/maps", json=body("a")).json()["map_id"]
        b = c.post("/v1/maps", json=body("b", obstacles=False)).json()["map_id"]
        route = {"from": [1, 1], "to": [18, 17]}
        expected = c.post(f"/v1/maps/{b}/route", json=route).json()
    data_dir = c.app.state.services.settings.data_dir  # type: ignore[attr-defined]
    path = Path(data_dir) / "maps" / f"{a}.map"
    flip_byte(path, path.stat().st_size - 300)
    with TestClient(make_app()) as c:
        assert [m["map_id"] for m in c.get("/v1/maps").json()["maps"]] == [b]
        error(c.get(f"/v1/maps/{a}"), 404, "MapNotFound")
        error(c.post(f"/v1/maps/{a}/route", json=route), 404, "MapNotFound")
        assert c.post(f"/v1/maps/{b}/route", json=route).json() == expected
        assert "surfplan_store_corrupt_entries_total 1.0" in c.get("/metrics").text
        again = c.post("/v1/maps", json=body("a"))
        assert again.status_code == 201 and again.json()["map_id"] == a
        assert c.post(f"/v1/maps/{a}/route", json=route).status_code == 200


def test_corruption_while_serving(client: TestClient, body, error) -> None:
    a = client.post("/v1/maps", json=body()).json()["map_id"]
    route = {"from": [1, 1], "to": [18, 17]}
    assert client.post(f"/v1/maps/{a}/route", json=route).status_code == 200  # solver cached
    path = Path(client.app.state.services.settings.data_dir) / "maps" / f"{a}.map"  # type: ignore[attr-defined]
    flip_byte(path, path.stat().st_size - 300)
    body_ = error(client.post(f"/v1/maps/{a}/route", json=route), 404, "MapNotFound")
    assert body_["detail"]["reason"] == "corrupt"
    assert client.get("/v1/maps").json() == {"maps": []}
