"""Crashes and damaged or unwritable stores: a real ``surfplan serve`` process."""

from __future__ import annotations

import itertools
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from rel_helpers import GOOD_ROUTE, terrain
from server_process import Server, unread_bytes, wait_for

from service.app import create_app
from service.core.settings import Settings


def _upload(c: httpx.Client, body: dict[str, Any]) -> dict[str, Any]:
    r = c.post("/v1/maps", json=body)
    assert r.status_code in (200, 201), r.text
    return r.json()


def _assert_intact(server: Server, metas: list[dict[str, Any]]) -> None:
    """Every earlier map is listed and serves a route; nothing partial is listed or left."""
    with server.client() as c:
        listed = c.get("/v1/maps")
        assert listed.status_code == 200, listed.text
        ids = [m["map_id"] for m in listed.json()["maps"]]
        for meta in metas:
            assert meta["map_id"] in ids
            assert c.get(f"/v1/maps/{meta['map_id']}").json() == meta
            r = c.post(f"/v1/maps/{meta['map_id']}/route", json=GOOD_ROUTE)
            assert r.status_code == 200, r.text
        for mid in ids:  # anything else listed (a finished in-flight upload) must be whole
            assert c.get(f"/v1/maps/{mid}").status_code == 200
        assert c.get("/readyz").status_code == 200
    names = os.listdir(server.data_dir / "maps")
    assert not [n for n in names if n.startswith(".tmp-")], names
    assert len([n for n in names if n.endswith(".map")]) == len(ids)


def _writes_in_flight(maps: Path) -> list[str]:
    """The store's temporary files of map writes (not the readiness probe's)."""
    try:
        return [n for n in os.listdir(maps) if n.startswith(".tmp-") and "-probe-" not in n]
    except FileNotFoundError:
        return []


def _post_in_background(server: Server, body: bytes) -> threading.Thread:
    def send() -> None:
        try:
            with httpx.Client(base_url=server.url, timeout=120) as c2:
                c2.post("/v1/maps", content=body, headers={"content-type": "application/json"})
        except httpx.HTTPError:
            pass

    t = threading.Thread(target=send)
    t.start()
    return t


def test_sigkill_while_the_body_arrives_leaves_store_intact(server: Server) -> None:
    with server.client() as c:
        metas = [_upload(c, terrain("a", seed=1)), _upload(c, terrain("b", seed=2))]
    body = httpx.Request("POST", "/", json=terrain("big", size=120, seed=3)).content
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    try:
        sock.sendall((f"POST /v1/maps HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                      f"\r\nContent-Length: {len(body)}\r\n\r\n").encode()
                     + body[: len(body) // 2])
        # the server has read the headers and half the body; the rest never comes
        wait_for(lambda: unread_bytes(sock, server.port) == 0,
                 "the server to read the first half of the body")
        server.kill()
    finally:
        sock.close()
    server.start()
    _assert_intact(server, metas)


def test_sigkill_while_meshing_leaves_store_intact(server: Server) -> None:
    with server.client() as c:
        metas = [_upload(c, terrain("a", seed=1))]
    wait_for(lambda: server.metric("surfplan_worker_in_flight") == 0, "an idle pool")
    maps = server.data_dir / "maps"
    caught = False
    for seed in range(4, 24):
        body = httpx.Request("POST", "/", json=terrain("big", size=120, seed=seed)).content
        t = _post_in_background(server, body)
        # killed once the upload is in the worker pool (meshing) and before its file
        # exists: the server is stopped (SIGSTOP) there, checked, then killed; an upload
        # that ends first (a loaded machine) is stored whole and another one is tried
        wait_for(lambda t=t: server.metric("surfplan_worker_in_flight") >= 1  # type: ignore[misc]
                 or not t.is_alive(), "the upload to reach the worker pool")
        if t.is_alive():
            server.freeze()
            caught = t.is_alive() and not _writes_in_flight(maps)
            server.kill()
            t.join(timeout=60)
            server.start()
        else:
            t.join(timeout=60)
        if caught:
            break
        metas = _listed(server)
    assert caught, "no upload was caught meshing in 20 tries"
    _assert_intact(server, metas)


def test_sigkill_mid_write_leaves_store_intact(server: Server) -> None:
    """The server is stopped (SIGSTOP) the moment its temporary map file appears and,
    once it is seen to be still there, killed: a crash in the middle of the write.  A
    write that ends before the server stops is tried again with another map."""
    with server.client() as c:
        metas = [_upload(c, terrain("a", seed=1))]
    maps = server.data_dir / "maps"
    caught = 0
    for seed in range(10, 30):
        body = httpx.Request("POST", "/", json=terrain("w", size=120, seed=seed)).content
        t = _post_in_background(server, body)
        while t.is_alive() and not _writes_in_flight(maps):
            time.sleep(0.0005)
        if _writes_in_flight(maps):
            server.freeze()
            caught += bool(_writes_in_flight(maps))
            server.kill()
        t.join(timeout=120)
        if caught:
            break
        metas = _listed(server)  # the write ended: that map is stored whole
    assert caught, "no write was caught in flight in 20 uploads"
    print(f"a write caught in flight at upload {seed - 9}")
    server.start()
    _assert_intact(server, metas)
    assert not _writes_in_flight(maps)  # the dead writer's file is gone


def _listed(server: Server) -> list[dict[str, Any]]:
    if server.proc is None or server.proc.poll() is not None:
        server.start()
    with server.client() as c:
        maps: list[dict[str, Any]] = c.get("/v1/maps").json()["maps"]
    return maps


def test_sigkill_during_plan_leaves_store_intact(server: Server) -> None:
    with server.client() as c:
        metas = [_upload(c, terrain("p", size=40, obstacles=False))]
    wait_for(lambda: server.metric("surfplan_worker_in_flight") == 0, "an idle pool")
    mid = metas[0]["map_id"]
    plan = {"map_id": mid, "time_limit_ms": 20000,
            "robots": [{"id": f"r{i}", "start": [1 + i, 1]} for i in range(4)],
            "targets": [{"id": f"t{j}", "location": [2 + (j * 7) % 36, 2 + (j * 11) % 36]}
                        for j in range(60)]}

    def send() -> None:
        try:
            with httpx.Client(base_url=server.url, timeout=120) as c2:
                c2.post("/v1/plan", json=plan)
        except httpx.HTTPError:
            pass

    t = threading.Thread(target=send)
    t.start()
    wait_for(lambda: server.metric("surfplan_worker_in_flight") >= 1 or not t.is_alive(),
             "the plan to start")
    assert t.is_alive(), "the plan answered before the kill"
    server.kill()
    t.join(timeout=60)
    server.start()
    _assert_intact(server, metas)


def _three_maps(data: Path) -> tuple[list[dict[str, Any]], Settings]:
    settings = Settings(data_dir=data, workers=1)
    app = create_app(settings)
    c = TestClient(app)
    metas = [_upload(c, terrain(f"c{i}", seed=i)) for i in range(3)]  # type: ignore[arg-type]
    app.state.services.pool.shutdown()
    return metas, settings


def _damage(data: Path, metas: list[dict[str, Any]]) -> tuple[str, str, str]:
    """Truncate the first map's file and flip one bit in the second's.  Each file's
    mtime is then set one second past its old one, so the change shows in its mtime
    however coarse the file system's clock is."""
    truncated, flipped, good = (m["map_id"] for m in metas)
    for map_id, damage in ((truncated, lambda raw: raw[: len(raw) // 2]),
                           (flipped, _flip_a_payload_bit)):
        path = data / "maps" / f"{map_id}.map"
        before = path.stat()
        path.write_bytes(damage(path.read_bytes()))
        os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns + 1_000_000_000))
    return truncated, flipped, good


def _flip_a_payload_bit(raw: bytes) -> bytes:
    out = bytearray(raw)
    out[len(out) - 40] ^= 0x10  # one bit in the payload; the size stays the same
    return bytes(out)


def _assert_damage_detected(c: TestClient, data: Path, truncated: str, flipped: str,
                            good: str) -> None:
    for bad in (truncated, flipped):
        r = c.get(f"/v1/maps/{bad}")
        assert r.status_code == 404 and r.json()["code"] == "MapNotFound", r.text
        r = c.post(f"/v1/maps/{bad}/route", json=GOOD_ROUTE)
        assert r.status_code == 404 and r.json()["code"] == "MapNotFound", r.text
    assert [m["map_id"] for m in c.get("/v1/maps").json()["maps"]] == [good]
    r = c.post(f"/v1/maps/{good}/route", json=GOOD_ROUTE)
    assert r.status_code == 200, r.text
    assert sorted(os.listdir(data / "maps")) == [f"{good}.map"]
    assert len(os.listdir(data / "quarantine")) == 2


def test_damaged_files_detected_at_start(tmp_path: Path) -> None:
    data = tmp_path / "data"
    metas, settings = _three_maps(data)
    truncated, flipped, good = _damage(data, metas)
    app = create_app(settings)
    try:
        _assert_damage_detected(TestClient(app), data, truncated, flipped, good)
    finally:
        app.state.services.pool.shutdown()


def test_damaged_files_detected_while_running(tmp_path: Path) -> None:
    """The files are damaged after the running app has verified and cached them."""
    data = tmp_path / "data"
    app = create_app(Settings(data_dir=data, workers=1))
    try:
        c = TestClient(app)
        metas = [_upload(c, terrain(f"c{i}", seed=i)) for i in range(3)]  # type: ignore[arg-type]
        for m in metas:
            assert c.post(f"/v1/maps/{m['map_id']}/route", json=GOOD_ROUTE).status_code == 200
        assert len(c.get("/v1/maps").json()["maps"]) == 3
        truncated, flipped, good = _damage(data, metas)
        # the flipped payload keeps the size: only an mtime change tells it apart, and a
        # warm solver may answer a route from memory, which is fine; the map must no
        # longer be listed or described once the file has been re-checked.
        _assert_damage_detected(c, data, truncated, flipped, good)
    finally:
        app.state.services.pool.shutdown()


def test_full_disk_not_ready_uploads_fail_reads_work(tmp_path: Path) -> None:
    """Unwritable store.  We run as root, which ignores chmod 0o555, so the disk is made
    "full" instead: the server runs under RLIMIT_FSIZE=1 byte, so every write of a
    regular file fails with EFBIG (as ENOSPC would) while reads keep working."""
    data = tmp_path / "data"
    srv = Server(data, tmp_path)
    srv.start()
    with srv.client() as c:
        meta = _upload(c, terrain("before"))
    srv.stop()
    full = Server(data, tmp_path, fsize_limit=1)
    full.start()
    try:
        with full.client() as c:
            assert c.get("/healthz").status_code == 200
            ready = c.get("/readyz")
            assert ready.status_code == 503, ready.text
            assert ready.json()["code"] == "NotReady" and ready.json()["message"]
            r = c.post("/v1/maps", json=terrain("after", seed=5))
            assert r.status_code >= 500 or r.status_code == 507, r.text
            body = r.json()
            assert body["code"] == "StoreUnavailable" and body["message"], body
            assert c.get("/v1/maps").json() == {"maps": [meta]}
            assert c.get(f"/v1/maps/{meta['map_id']}").json() == meta
            ok = c.post(f"/v1/maps/{meta['map_id']}/route", json=GOOD_ROUTE)
            assert ok.status_code == 200, ok.text
        names = os.listdir(data / "maps")
        assert [n for n in names if n.endswith(".map")] == [f"{meta['map_id']}.map"]
        assert not [n for n in names if n.startswith(".tmp-") and "probe" not in n], names
    finally:
        full.kill()


def test_full_disk_readyz_leaves_no_probe_files(tmp_path: Path) -> None:
    data = tmp_path / "data"
    full = Server(data, tmp_path, fsize_limit=1)
    full.start()
    try:
        with full.client() as c:
            for _ in range(3):
                assert c.get("/readyz").status_code == 503
        assert os.listdir(data / "maps") == []
    finally:
        full.kill()


def test_data_dir_is_a_file(tmp_path: Path) -> None:
    """A store that cannot even be created: the process lives, /readyz says why."""
    data = tmp_path / "not-a-dir"
    data.write_text("x")
    app = create_app(Settings(data_dir=data, workers=1))
    try:
        c = TestClient(app)
        assert c.get("/healthz").status_code == 200
        ready = c.get("/readyz")
        assert ready.status_code == 503 and ready.json()["code"] == "NotReady", ready.text
        r = c.post("/v1/maps", json=terrain())
        assert r.status_code >= 500, r.text
        assert r.json()["code"] in ("StoreUnavailable", "NotReady") and r.json()["message"]
        assert data.read_text() == "x"
    finally:
        app.state.services.pool.shutdown()


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores chmod; see the full-disk test")
def test_read_only_data_dir(tmp_path: Path) -> None:
    data = tmp_path / "data"
    _metas, settings = _three_maps(data)
    os.chmod(data / "maps", 0o555)
    app = create_app(settings)
    try:
        c = TestClient(app)
        assert c.get("/readyz").status_code == 503
        r = c.post("/v1/maps", json=terrain("new", seed=9))
        assert r.json()["code"] == "StoreUnavailable"
        assert len(c.get("/v1/maps").json()["maps"]) == 3
    finally:
        os.chmod(data / "maps", 0o755)
        app.state.services.pool.shutdown()


def test_solver_processes_exit_when_the_service_is_killed(server: Server) -> None:
    """A SIGKILLed service leaves no solver process behind (they watch their parent),
    nor the helper a solver process starts for a second search (14 targets: past the
    portfolio, so a lone plan uses two processes where there are two cores)."""
    with server.client() as c:
        map_id = _upload(c, terrain("plan", seed=5))["map_id"]
        around = [1.5, 2.5, 9.0, 10.0]  # clear of the rock in the middle
        plan = {"map_id": map_id, "robots": [{"id": "r1", "start": [1.0, 1.0]}],
                "targets": [{"id": f"t{k}", "location": [x, y]} for k, (x, y)
                            in enumerate(itertools.product(around, around)) if k < 14]}
        r = c.post("/v1/plan", json=plan)
        assert r.status_code == 200, r.text
    assert server.proc is not None
    group = server.proc.pid  # the service leads its own process group
    server.kill()

    def group_gone() -> bool:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            return True  # nothing of the group is left
        return False

    wait_for(group_gone, "the solver processes to exit after the service (they outlived it)",
             timeout_s=60, interval_s=0.2)
    server.start()
