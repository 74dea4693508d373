"""The first start after an install: numba's cache is empty and the kernels compile.

One test, slow by nature (a full compile of the path kernels, one to two minutes on two
cores): ``surfplan serve`` answers ``/healthz`` while the kernels compile, ``/readyz``
is 503 ``NotReady`` until they are ready, and a route sent meanwhile either waits and
answers correctly or answers 503 ``Timeout`` with ``Retry-After``.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from server_process import Server

ROUTE = {"from": [1.0, 1.0], "to": [18.0, 17.0]}
COMPILE_LIMIT_S = 900  # one to two minutes on two idle cores; far more on two busy ones


@pytest.mark.slow
@pytest.mark.timeout(COMPILE_LIMIT_S + 300)
def test_first_start_with_an_empty_numba_cache(tmp_path: Path, terrain: dict) -> None:
    cache = tmp_path / "numba-cache"  # empty: nothing compiled yet
    server = Server(tmp_path / "data", tmp_path, workers=1,
                    env={"NUMBA_CACHE_DIR": str(cache)})
    began = time.monotonic()
    server.start(wait_kernels=False)
    try:
        healthy_after = time.monotonic() - began
        with server.client(timeout=300) as c:
            early = c.get("/readyz")
            assert early.status_code == 503, early.text
            assert early.json()["code"] == "NotReady"
            assert early.json()["detail"] == {"reason": "kernels"}
            # uploads need no kernels: they go on while the kernels compile
            meta = c.post("/v1/maps", json=terrain).json()
            route: dict[str, Any] = {}

            def send_route() -> None:
                r = c.post(f"/v1/maps/{meta['map_id']}/route", json=ROUTE)
                route.update(status=r.status_code, body=r.json(), headers=dict(r.headers))

            sender = threading.Thread(target=send_route)
            sender.start()
            # liveness stays prompt (a 5 s probe never times out) until the kernels are ready
            probes = 0
            deadline = time.monotonic() + COMPILE_LIMIT_S
            while True:
                assert httpx.get(f"{server.url}/healthz", timeout=5.0).status_code == 200
                probes += 1
                ready = httpx.get(f"{server.url}/readyz", timeout=5.0)
                if ready.status_code == 200:
                    break
                assert ready.json()["code"] == "NotReady", ready.text
                assert time.monotonic() < deadline, f"kernels not ready in {COMPILE_LIMIT_S} s"
                time.sleep(0.5)
            sender.join(timeout=300)
            assert not sender.is_alive(), "the early route did not answer"
            assert route, "the early route did not answer"
            if route["status"] == 503:
                assert route["body"]["code"] == "Timeout" and "retry-after" in route["headers"]
            else:
                assert route["status"] == 200, route
            later = c.post(f"/v1/maps/{meta['map_id']}/route", json=ROUTE)
            assert later.status_code == 200, later.text
            if route["status"] == 200:
                assert route["body"] == later.json()
        assert probes > 1
    finally:
        server.stop()
    lines = [json.loads(line) for line in server.log_path.read_text().splitlines() if line]
    messages = [line["msg"] for line in lines]
    compiling = next(i for i, m in enumerate(messages) if "compiling the path kernels" in m)
    assert "1-2 minutes" in messages[compiling]
    assert compiling < messages.index("path kernels ready")
    assert any(cache.rglob("*.nbi"))  # the child filled the fresh cache
    print(f"/healthz after {healthy_after:.1f} s; kernels ready after "
          f"{next(line['seconds'] for line in lines if line['msg'] == 'path kernels ready')} s")
