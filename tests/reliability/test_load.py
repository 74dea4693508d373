"""Concurrency and overload against a real ``surfplan serve`` process."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
from rel_helpers import GOOD_ROUTE, terrain
from server_process import Server, wait_for


def _points(n: int, extent: int) -> list[list[float]]:
    return [[1.0 + (i * 7) % (extent - 2), 1.0 + (i * 13) % (extent - 2)] for i in range(n)]


def _spread(n: int, extent: int) -> list[list[float]]:
    """``n`` distinct points over the map (an additive recurrence, no repeats)."""
    return [[1.0 + (extent - 3) * ((i * 0.6180339887) % 1.0),
             1.0 + (extent - 3) * ((i * 0.7548776662) % 1.0)] for i in range(n)]


def test_concurrent_clients_on_cached_map(server: Server) -> None:
    with server.client() as c:
        r = c.post("/v1/maps", json=terrain("load"))
        assert r.status_code == 201, r.text
        mid = r.json()["map_id"]
        expected = c.post(f"/v1/maps/{mid}/route", json=GOOD_ROUTE).json()  # warms the cache

    def client(k: int) -> list[tuple[int, str]]:
        seen = []
        with httpx.Client(base_url=server.url, timeout=30) as c2:
            for i in range(12):
                kind = (k + i) % 3
                if kind == 0:
                    r = c2.post(f"/v1/maps/{mid}/route", json=GOOD_ROUTE)
                    if r.status_code == 200 and r.json()["distance"] != expected["distance"]:
                        seen.append((-1, "different distance"))
                elif kind == 1:
                    r = c2.post(f"/v1/maps/{mid}/matrix",
                                json={"sources": [[1, 1], [10, 2], [2, 10]]})
                else:
                    r = c2.get(f"/v1/maps/{mid}")
                seen.append((r.status_code, r.text[:200]))
        return seen

    with ThreadPoolExecutor(8) as ex:
        results = [x for part in ex.map(client, range(8)) for x in part]
    bad = [x for x in results if x[0] != 200]
    assert not bad, bad[:5]
    assert len(results) == 96


def test_healthz_answers_while_heavy_work_runs(server: Server) -> None:
    """The heavy work runs off the event loop: /healthz keeps answering while a matrix
    and a plan compute, not after them (the order of events, not a speed)."""
    with server.client() as c:
        r = c.post("/v1/maps", json=terrain("heavy", size=40, obstacles=False))
        assert r.status_code == 201, r.text
        mid = r.json()["map_id"]
    pts = _points(30, 40)
    answers: dict[str, int] = {}

    def heavy(kind: str) -> None:
        with httpx.Client(base_url=server.url, timeout=300) as c2:
            if kind == "matrix":
                r = c2.post(f"/v1/maps/{mid}/matrix", json={"sources": pts})
            else:
                r = c2.post("/v1/plan", json={
                    "map_id": mid, "time_limit_ms": 4000,
                    "robots": [{"id": f"r{i}", "start": [1 + i, 1]} for i in range(3)],
                    "targets": [{"id": f"t{j}", "location": p} for j, p in enumerate(pts)]})
            answers[kind] = r.status_code

    threads = [threading.Thread(target=heavy, args=(k,)) for k in ("matrix", "plan")]
    for t in threads:
        t.start()
    wait_for(lambda: server.metric("surfplan_worker_in_flight") >= 1 or answers,
             "the heavy work to start")
    during = []  # /healthz answers that came back while a heavy request was unanswered
    with httpx.Client(base_url=server.url, timeout=30) as c:
        while any(t.is_alive() for t in threads):
            r = c.get("/healthz")
            assert r.status_code == 200 and r.json() == {"status": "ok"}, r.text
            if any(t.is_alive() for t in threads):
                during.append(r.status_code)
            time.sleep(0.05)
    for t in threads:
        t.join(timeout=300)
    assert len(during) >= 3, f"only {len(during)} /healthz answers while the work ran"
    # both heavy requests answered: a result, or the contract's 503 Timeout for the plan
    assert answers.get("matrix") == 200, answers
    assert answers.get("plan") in (200, 503), answers


def test_saturated_pool_answers_503_not_hang(tmp_path: Path) -> None:
    """One worker, no queue: while a long matrix holds the worker, a route is refused
    with 503 at once (before the matrix ends); the matrix itself stops at its bound."""
    srv = Server(tmp_path / "data", tmp_path, workers=1,
                 env={"SURFPLAN_QUEUE_SIZE": "0", "SURFPLAN_RETRY_AFTER_S": "1",
                      "SURFPLAN_COMPUTE_TIMEOUT_S": "5"})
    srv.start()
    try:
        with srv.client() as c:
            small = c.post("/v1/maps", json=terrain("small")).json()["map_id"]
            r = c.post("/v1/maps", json=terrain("big", size=60, obstacles=False))
            assert r.status_code == 201, r.text
            big = r.json()["map_id"]
            assert c.post(f"/v1/maps/{small}/route", json=GOOD_ROUTE).status_code == 200
        heavy: dict[str, Any] = {}

        def run_heavy() -> None:
            # 500 x 500 pairs on 60 x 60: about a minute of work, past the 5 s bound
            with httpx.Client(base_url=srv.url, timeout=300) as c2:
                r = c2.post(f"/v1/maps/{big}/matrix", json={"sources": _spread(500, 60)})
            heavy.update(status=r.status_code, body=r.json())

        t = threading.Thread(target=run_heavy)
        t.start()
        wait_for(lambda: srv.metric("surfplan_worker_in_flight") >= 1 or heavy,
                 "the matrix to take the worker")
        assert not heavy, heavy
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            r = c.post(f"/v1/maps/{small}/route", json=GOOD_ROUTE)
            refused_while_busy = t.is_alive()
            assert r.status_code == 503, r.text
            assert r.json()["code"] == "Timeout" and r.json()["message"]
            assert r.json()["detail"]["reason"] == "overloaded", r.text
            assert r.headers.get("retry-after") == "1"
            assert refused_while_busy, "the refusal waited for the matrix to end"
            assert c.get("/healthz").status_code == 200
        assert srv.metric("surfplan_worker_rejections_total") == 1
        t.join(timeout=300)
        assert not t.is_alive(), "the matrix never answered"
        # the heavy matrix itself hit its bound: 503 Timeout, not a hang
        assert heavy["status"] == 503 and heavy["body"]["code"] == "Timeout", heavy
        assert heavy["body"]["detail"]["reason"] == "time_bound", heavy

        # once the worker is free again the service serves normally
        def served() -> bool:
            r = c.post(f"/v1/maps/{small}/route", json=GOOD_ROUTE)
            assert r.status_code in (200, 503), r.text
            return r.status_code == 200

        with httpx.Client(base_url=srv.url, timeout=30) as c:
            wait_for(served, "a route once the worker is free", interval_s=0.5)
    finally:
        srv.kill()
