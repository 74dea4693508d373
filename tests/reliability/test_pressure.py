"""Answers under pressure: every probe that once broke or stalled the service, as a
regression test.  Each answer is the contract's envelope with the right code (never a
500), and the service keeps serving; ``/healthz`` on a real ``surfplan serve`` is
never held up by more than 0.5 s by any request.
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from rel_helpers import terrain
from server_process import Server

from service.app import create_app
from service.core.errors import InvalidInput, jsonable
from service.core.settings import Settings
from service.usecases.maps import OFFLOAD_BYTES, read_upload

MiB = 1024 * 1024
NESTED = "[" * 10_000 + "]" * 10_000
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("pressure") / "data"
    with TestClient(create_app(Settings(data_dir=data, workers=2)),
                    raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="module")
def map_id(client: TestClient) -> str:
    r = client.post("/v1/maps", json=terrain("pressure", size=24, obstacles=False))
    assert r.status_code == 201, r.text
    return str(r.json()["map_id"])


def _error(r: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert r.status_code == status, r.text
    body = r.json()
    assert body["code"] == code, body
    return dict(body)


def _plan(map_id: str, robots: int, targets: int, **extra: Any) -> dict[str, Any]:
    rng = np.random.default_rng(7)
    pts = rng.uniform(1.0, 22.0, (robots + targets, 2)).round(3).tolist()
    return {"map_id": map_id,
            "robots": [{"id": f"r{k}", "start": pts[k]} for k in range(robots)],
            "targets": [{"id": f"t{k}", "location": pts[robots + k]} for k in range(targets)],
            **extra}


@pytest.mark.parametrize("path", ["/v1/jobs", "/v1/plan", "/v1/maps/m_000000000000/route",
                                  "/v1/maps/m_000000000000/matrix", "/v1/maps"])
def test_nested_arrays_are_invalid_input_not_a_recursion_error(client: TestClient,
                                                               path: str) -> None:
    for body in ('{"kind": "plan", "request": {"robots": ' + NESTED + "}}",
                 '{"map_id": "m_000000000000", "robots": ' + NESTED + "}", NESTED):
        r = client.post(path, content=body, headers=JSON)
        assert r.status_code in (400, 422), (path, r.text)
        assert r.json()["code"] == "InvalidInput"


@pytest.mark.parametrize("points", [
    [[0, 0, 0], [1e200, 0, 0], [0, 1e200, 0]],
    [[0, 0, 0], [1e300, 1e-300, 0], [1e-300, 1e300, 0], [1e300, 1e300, 1]],
])
def test_a_degenerate_triangulation_is_invalid_input(client: TestClient,
                                                     points: list[list[float]]) -> None:
    r = client.post("/v1/maps", json={"name": "huge", "points": points})
    body = _error(r, 422, "InvalidInput")
    assert "qhull" not in body["message"].lower()
    assert client.get("/v1/maps").status_code == 200


def test_a_target_named_like_a_robot_is_invalid_input(client: TestClient, map_id: str) -> None:
    body = _plan(map_id, 2, 3)
    body["targets"][0]["id"] = "r0"
    r = client.post("/v1/plan", json=body)
    error = _error(r, 422, "InvalidInput")
    assert "'r0'" in str(error)
    shipment = _plan(map_id, 2, 1)
    shipment["shipments"] = [{"id": "r1", "pickup": {"location": [2, 2]},
                              "delivery": {"location": [3, 3]}}]
    assert client.post("/v1/plan", json=shipment).status_code == 422


def test_a_truncated_ply_is_refused(client: TestClient) -> None:
    ply = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
           b"property float z\nelement face 2000000000\nproperty list uchar int vertex_indices\n"
           b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    before = client.get("/v1/maps").json()["maps"]
    r = client.post("/v1/maps/import", files={"file": ("truncated.ply", ply)})
    body = _error(r, 422, "InvalidInput")
    assert "2000000000" in body["message"]
    assert client.get("/v1/maps").json()["maps"] == before


def test_a_broken_geotiff_is_named_without_internal_paths(client: TestClient) -> None:
    r = client.post("/v1/maps/import",
                    files={"file": ("dem.tif", b"II*\x00" + b"\x01" * 400)})
    body = _error(r, 422, "InvalidInput")
    assert "/vsimem" not in body["message"] and "previous exception" not in body["message"]
    assert "dem.tif" in body["message"]


def test_a_small_compressed_geotiff_is_bounded_by_its_decoded_size(tmp_path: Path) -> None:
    import rasterio

    path = tmp_path / "flat.tif"
    with rasterio.open(path, "w", driver="GTiff", width=1000, height=1000, count=1,
                       dtype="float32", compress="deflate", tiled=True,
                       transform=rasterio.transform.from_origin(0, 1000, 1, 1)) as ds:
        ds.write(np.zeros((1, 1000, 1000), dtype=np.float32))
    data = path.read_bytes()
    assert len(data) < 20_000  # a million cells in a few kB
    settings = Settings(data_dir=tmp_path / "data", workers=1, max_map_vertices=250_000)
    with TestClient(create_app(settings)) as c:
        r = c.post("/v1/maps/import", files={"file": ("flat.tif", data)})
        body = _error(r, 413, "TooBig")
        assert body["detail"]["got"] == 1_000_000
        assert not list((tmp_path / "data" / "maps").glob("*.map"))


def test_ids_are_matched_whole(client: TestClient, map_id: str) -> None:
    for path in (f"/v1/maps/{map_id}%0A", f"/v1/maps/{map_id}%0A/route"):
        r = client.get(path) if not path.endswith("route") else client.post(
            path, json={"from": [1, 1], "to": [5, 5]})
        assert r.status_code == 404, (path, r.text)
        assert r.json()["code"] == "MapNotFound"
    _error(client.get("/v1/jobs/j_0123456789abcdef%0A"), 404, "JobNotFound")


def test_a_plan_that_cannot_finish_in_its_limit_says_what_it_needs(client: TestClient,
                                                                   map_id: str) -> None:
    r = client.post("/v1/plan", json=_plan(map_id, 20, 500, time_limit_ms=1000))
    if r.status_code == 200:
        pytest.fail("a 20 x 500 plan finished within 1 s: the probe needs a larger plan")
    body = _error(r, 503, "Timeout")
    assert int(r.headers["retry-after"]) >= 1
    assert body["detail"]["needed_ms"] > 1000


def test_a_plan_resent_with_the_limit_it_said_it_needs_finishes(client: TestClient,
                                                                 map_id: str) -> None:
    # following needed_ms gets an answer: each 503 asks for more than it had, and a few
    # resends (one per phase that ran out: the matrix, then the legs) end in a 200; on a
    # busy machine a measured phase can still need a second look
    body = _plan(map_id, 20, 500, time_limit_ms=1000, geometry=False)
    for _ in range(5):
        r = client.post("/v1/plan", json=body)
        if r.status_code == 200:
            break
        detail = _error(r, 503, "Timeout")["detail"]
        assert detail["needed_ms"] > body["time_limit_ms"], detail
        body = {**body, "time_limit_ms": detail["needed_ms"]}
    assert r.status_code == 200, r.text
    assert len(r.json()["routes"]) == 20


def test_every_503_carries_retry_after(tmp_path: Path) -> None:
    # a saturated pool, a full job table, a time bound: each 503 says when to retry
    settings = Settings(data_dir=tmp_path / "data", workers=1, queue_size=0, max_jobs=1)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        mid = c.post("/v1/maps", json=terrain("busy", size=24)).json()["map_id"]
        job = c.post("/v1/jobs", json={"kind": "plan", "request": _plan(mid, 2, 30)})
        assert job.status_code == 202, job.text
        refused = c.post("/v1/jobs", json={"kind": "plan", "request": _plan(mid, 1, 2)})
        _error(refused, 503, "Timeout")
        assert int(refused.headers["retry-after"]) >= 1


# --- a real server: the event loop's answers while big bodies arrive


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("served")
    srv = Server(root / "data", root)
    srv.start()
    yield srv
    srv.kill()


def _healthz_worst(url: str, stop: threading.Event, worst: list[float]) -> None:
    with httpx.Client(timeout=30) as c:
        while not stop.is_set():
            t0 = time.perf_counter()
            assert c.get(f"{url}/healthz").status_code == 200
            worst.append(time.perf_counter() - t0)
            time.sleep(0.02)


def _while_healthz(srv: Server, fn: Any) -> tuple[Any, float]:
    stop = threading.Event()
    worst: list[float] = []
    probe = threading.Thread(target=_healthz_worst, args=(srv.url, stop, worst))
    probe.start()
    try:
        time.sleep(0.1)
        answer = fn()
    finally:
        stop.set()
        probe.join()
    return answer, max(worst)


def test_a_huge_plan_is_refused_without_stalling_healthz(served: Server) -> None:
    with served.client() as c:
        mid = c.post("/v1/maps", json=terrain("huge", size=24)).json()["map_id"]
    # 250,000 targets: under the 16 MiB body limit, far above the 2,000 targets
    rng = np.random.default_rng(1)
    pts = rng.uniform(1, 22, (250_000, 2)).round(2)
    targets = ",".join(f'{{"id":"t{k}","location":[{x},{y}]}}' for k, (x, y) in enumerate(pts))
    body = ('{"map_id":"' + mid + '","robots":[{"id":"r0","start":[1,1]}],"targets":['
            + targets + "]}").encode()
    assert 8 * MiB < len(body) < 16 * MiB

    def send() -> httpx.Response:
        return httpx.post(f"{served.url}/v1/plan", content=body, headers=JSON, timeout=60)

    r, worst = _while_healthz(served, send)
    detail = _error(r, 413, "TooBig")["detail"]
    assert detail == {"limit": "max_plan_targets", "max": 2000, "got": 250_000}
    assert worst < 0.5, worst


def test_a_body_above_the_plan_limit_is_refused_as_it_streams(served: Server) -> None:
    chunk = b" " * MiB

    def declared() -> httpx.Response:
        return httpx.post(f"{served.url}/v1/plan", content=b"{" + b" " * (43 * MiB) + b"}",
                          headers=JSON, timeout=60)

    def streamed() -> httpx.Response:
        def gen() -> Iterator[bytes]:
            yield b"{"
            for _ in range(43):
                yield chunk
            yield b"}"

        return httpx.post(f"{served.url}/v1/jobs", content=gen(), headers=JSON, timeout=60)

    for send in (declared, streamed):
        r, worst = _while_healthz(served, send)
        detail = _error(r, 413, "TooBig")["detail"]
        assert detail["limit_bytes"] == 16 * MiB
        assert worst < 0.5, worst
    # a map body may be larger (its own limit): refused by what it holds, not its size
    big_map = io.BytesIO(b'{"name": "x", "points": [' + b" " * (20 * MiB) + b"]}")
    r = httpx.post(f"{served.url}/v1/maps", content=big_map.getvalue(), headers=JSON,
                   timeout=60)
    assert r.status_code == 422, r.text


def test_a_big_valid_map_upload_does_not_stall_healthz(served: Server) -> None:
    # 1000 x 1000 heights (7 MB of JSON): validated in a solver process, so the one
    # long pydantic call does not hold this process's GIL (it held /healthz ~0.4 s)
    x = np.arange(1000) * 0.5
    z = (np.sin(x[None, :] / 7) * np.cos(x[:, None] / 9) * 5).round(4)
    body = orjson.dumps({"name": "big", "heightmap": {"z": z, "spacing": 0.5}},
                        option=orjson.OPT_SERIALIZE_NUMPY)
    warm = orjson.dumps({"name": "warm", "heightmap": {"z": np.ascontiguousarray(z[:400, :400]),
                                                       "spacing": 0.5}},
                        option=orjson.OPT_SERIALIZE_NUMPY)
    assert len(warm) > OFFLOAD_BYTES  # starts the solver process, outside the measure
    assert httpx.post(f"{served.url}/v1/maps", content=warm, headers=JSON,
                      timeout=300).status_code == 201

    def send() -> httpx.Response:
        return httpx.post(f"{served.url}/v1/maps", content=body, headers=JSON, timeout=300)

    r, worst = _while_healthz(served, send)
    assert r.status_code == 201, r.text
    assert r.json()["vertices"] == 1_000_000
    assert worst < 0.5, worst
    # a bad body validated there answers as the same body validated here
    content = orjson.dumps({"name": "bad", "heightmap": {
        "z": [*z[:600].tolist(), [1.0, "x"]], "spacing": 0.5}})
    assert len(content) > OFFLOAD_BYTES
    bad = httpx.post(f"{served.url}/v1/maps", headers=JSON, timeout=300, content=content)
    error = _error(bad, 422, "InvalidInput")
    with pytest.raises(InvalidInput) as here:
        read_upload(content, Settings())
    assert error["message"] == here.value.message and "heightmap" in error["message"]
    assert error["detail"] == jsonable(here.value.detail)
