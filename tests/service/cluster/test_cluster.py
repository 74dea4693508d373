"""Matrices on a real Dask ``LocalCluster`` (worker processes, TCP on 127.0.0.1).

The clustered app and the embedded one share one data directory: the workers read
the maps the app stored, and every answer equals the embedded one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from distributed import Event
from fastapi.testclient import TestClient
from local_cluster import kill_worker, local_cluster, worker_pids
from numpy.testing import assert_allclose, assert_array_equal
from server_process import refused_address, wait_for

from planner.cancel import CancelToken
from planner.errors import SolveTimeout
from planner.geodesic import SurfaceSolver
from planner.terrain import Profile
from service.app import create_app
from service.cluster.client import Cluster, split_matrix
from service.cluster.worker import worker_stats
from service.compute.solvers import SolverCache
from service.core.errors import ClusterUnavailable
from service.core.metrics import Metrics
from service.core.settings import Settings
from service.store.maps import MapStore

ROCK = [[12.0, 12.0], [17.0, 12.0], [17.0, 17.0], [12.0, 17.0]]


def hills(size: int) -> list[list[float]]:
    x = np.arange(size, dtype=float)
    z = 1.5 * np.sin(x[None, :] / 3.0) * np.cos(x[:, None] / 4.0) + 0.02 * x[None, :]
    return [[round(float(v), 6) for v in row] for row in z]


MAP = {"name": "hills", "heightmap": {"z": hills(30), "spacing": 1.0},
       "obstacles": [{"id": "rock", "polygon": ROCK}]}


def points(n: int, size: float, *, seed: int) -> list[list[float]]:
    """``n`` seeded points of the map, none in the rock."""
    rng = np.random.default_rng(seed)
    out: list[list[float]] = []
    while len(out) < n:
        x, y = rng.uniform(0.5, size - 1.5, 2)
        if not (11.5 < x < 17.5 and 11.5 < y < 17.5):
            out.append([round(float(x), 4), round(float(y), 4)])
    return out


@pytest.fixture(scope="module")
def dask() -> Iterator[tuple[Any, Any]]:
    with local_cluster(2) as pair:
        yield pair


@pytest.fixture
def apps(tmp_path: Path, dask: tuple[Any, Any]) -> Iterator[tuple[TestClient, TestClient]]:
    """An embedded app and a clustered one (every matrix to the cluster) on one store."""
    cluster, _ = dask
    data = tmp_path / "data"
    embedded = create_app(Settings(data_dir=data, workers=2))
    clustered = create_app(Settings(data_dir=data, workers=2,
                                    dask_scheduler=cluster.scheduler_address, dask_min_cells=1))
    with TestClient(embedded) as a, TestClient(clustered) as b:
        yield a, b


def upload(client: TestClient, body: dict[str, Any] = MAP) -> str:
    r = client.post("/v1/maps", json=body)
    assert r.status_code in (200, 201), r.text
    return str(r.json()["map_id"])


def cluster_matrices(client: TestClient) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("surfplan_cluster_matrices_total "):
            return float(line.split()[1])
    raise AssertionError("no surfplan_cluster_matrices_total metric")


# -- the split ------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["extended", "dijkstra"])
@pytest.mark.parametrize("shape", ["square", "plan", "disjoint"])
def test_split_covers_every_cell_once_per_pair(method: str, shape: str) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 10, (23, 3))
    if shape == "square":
        src, dst = pts, None
    elif shape == "plan":  # starts + targets against targets + ends
        src, dst = pts[:18], np.vstack([pts[3:18], pts[20:]])
    else:
        src, dst = pts[:11], pts[11:]
    split = split_matrix(src, dst, method=method, n_tasks=5)
    assert 1 <= len(split.blocks) <= 5
    cover = np.zeros((len(split.row_points), len(split.col_points)), dtype=int)
    for block in split.blocks:
        cover[np.ix_(block.rows, block.cols)] += 1
        if split.symmetric:
            cover[np.ix_(block.cols, block.rows)] += 1
    # every cell of the answer is computed (as itself or as its reverse)
    assert (cover[np.ix_(split.src_index, split.dst_index)] > 0).all()
    ends = dst if dst is not None else src
    assert_array_equal(split.row_points[split.src_index], src)
    assert_array_equal(split.col_points[split.dst_index], ends)
    # overlapping extended matrices search each unordered pair in one block only
    assert split.symmetric == (method == "extended" and shape != "disjoint")
    if split.symmetric:
        blocks_of_pair = np.zeros_like(cover)
        for block in split.blocks:
            direct = np.zeros(cover.shape, dtype=bool)
            direct[np.ix_(block.rows, block.cols)] = True
            blocks_of_pair += direct | direct.T
        assert (blocks_of_pair == 1).all()


def test_split_balances_the_estimated_cost() -> None:
    pts = np.random.default_rng(5).uniform(0, 100, (200, 3))
    split = split_matrix(pts, None, method="extended", n_tasks=8)
    costs = np.array([b.cost for b in split.blocks])
    assert len(costs) == 8
    assert costs.max() <= 1.5 * costs.mean()


# -- answers --------------------------------------------------------------------------


@pytest.mark.parametrize("effort", ["exact", "fast"])
@pytest.mark.parametrize("method", ["extended", "dijkstra"])
def test_matrix_equals_the_embedded_answer(apps: tuple[TestClient, TestClient], method: str,
                                           effort: str) -> None:
    embedded, clustered = apps
    mid = upload(clustered)
    before = cluster_matrices(clustered)
    pts = points(14, 30, seed=1)
    for body in ({"sources": pts}, {"sources": pts[:5], "destinations": pts[3:]}):
        body = {**body, "method": method, "effort": effort}
        a = embedded.post(f"/v1/maps/{mid}/matrix", json=body)
        b = clustered.post(f"/v1/maps/{mid}/matrix", json=body)
        assert a.status_code == 200 and b.status_code == 200, (a.text, b.text)
        # the same numbers up to rounding: the embedded engine may answer a source with
        # many destinations by one propagation, a task by pairs (both exact)
        got, want = b.json(), a.json()
        assert {k: v for k, v in got.items() if k != "distances"} == \
            {k: v for k, v in want.items() if k != "distances"}
        assert_allclose(np.array(got["distances"], dtype=float),
                        np.array(want["distances"], dtype=float), rtol=1e-12, atol=1e-12)
    assert cluster_matrices(clustered) == before + 2


def test_a_profile_matrix_goes_to_the_cluster_and_equals_the_embedded_one(
        apps: tuple[TestClient, TestClient]) -> None:
    embedded, clustered = apps
    mid = upload(clustered)
    before = cluster_matrices(clustered)
    body = {"sources": points(12, 30, seed=4), "profile": {"clearance": 0.5}}
    a = embedded.post(f"/v1/maps/{mid}/matrix", json=body)
    b = clustered.post(f"/v1/maps/{mid}/matrix", json=body)
    assert a.status_code == 200 and b.status_code == 200, (a.text, b.text)
    assert cluster_matrices(clustered) == before + 1
    plain = embedded.post(f"/v1/maps/{mid}/matrix", json={"sources": body["sources"]}).json()
    got, want = (np.array(r.json()["distances"], dtype=float) for r in (b, a))
    assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # the profile's surface, not the map's: the grown rock makes some pairs longer
    assert (want > np.array(plain["distances"], dtype=float) + 1e-9).any()


def test_a_map_is_prepared_once_per_worker_not_per_task(
        apps: tuple[TestClient, TestClient], dask: tuple[Any, Any], tmp_path: Path) -> None:
    _, clustered = apps
    _, client = dask
    mid = upload(clustered)
    for seed in (7, 8, 9):  # 3 matrices of 8 tasks each over the 2 workers
        r = clustered.post(f"/v1/maps/{mid}/matrix", json={"sources": points(12, 30, seed=seed)})
        assert r.status_code == 200, r.text
    store = str((tmp_path / "data").resolve())
    stats = [s[store] for s in client.run(worker_stats).values() if store in s]
    assert stats, "no worker computed a task"
    assert all(s["prepared"] == 1 and s["solvers"] == 1 for s in stats), stats


def pairs_answered(client: Any, store: str) -> float:
    """Pairs the workers answered in plans' pair tasks on the store at ``store``."""
    return sum(s[store]["pairs"] for s in client.run(worker_stats).values() if store in s)


def test_a_plan_on_a_clustered_replica_searches_its_pairs_there(
        apps: tuple[TestClient, TestClient], dask: tuple[Any, Any], tmp_path: Path) -> None:
    """The plan's exact pairs (each point's nearest others) go to the workers, a robot
    profile's on that profile's surface; every leg answered, clustered or embedded,
    is the exact distance on its robot's surface."""
    embedded, clustered = apps
    _, client = dask
    mid = upload(embedded)
    store = str((tmp_path / "data").resolve())
    before = pairs_answered(client, store)
    targets = [{"id": f"t{k}", "location": p} for k, p in enumerate(points(9, 30, seed=2))]
    robots = [{"id": "r1", "start": [1, 1]},
              {"id": "r2", "start": [27, 26], "end": [27, 1], "profile": "wide"}]
    body = {"map_id": mid, "robots": robots, "targets": targets, "time_limit_ms": 3000,
            "geometry": False, "profiles": [{"id": "wide", "clearance": 0.3}]}
    answers = [app.post("/v1/plan", json=body) for app in (clustered, embedded)]
    assert all(a.status_code == 200 for a in answers), [a.text for a in answers]
    assert pairs_answered(client, store) > before
    cache = SolverCache(MapStore(tmp_path / "data"), 2, Metrics())
    surface = {"r1": cache.get(mid), "r2": cache.get(mid, Profile(clearance=0.3))}
    where = {t["id"]: t["location"] for t in targets}
    where.update({"r1": [1, 1], "r2": [27, 26], "r2:end": [27, 1]})
    for answer in answers:
        routes = answer.json()["routes"]
        assert any(route["legs"] for route in routes), answer.json()
        for route in routes:
            legs, solver = route["legs"], surface[route["robot"]]
            if not legs:
                continue
            a = solver.locate([where[leg["from"]] for leg in legs])
            b = solver.locate([where[leg["to"]] for leg in legs])
            assert_allclose([leg["distance"] for leg in legs], solver.pair_distances(a, b),
                            rtol=1e-9)


def test_a_bounded_matrix_on_the_cluster_equals_the_embedded_one(
        dask: tuple[Any, Any], stored: tuple[Path, str, SurfaceSolver]) -> None:
    cluster, _ = dask
    data, mid, solver = stored
    pts = solver.locate(points(40, 45, seed=11))
    remote = Cluster(cluster.scheduler_address, data, min_cells=1)
    remote.connect()
    try:
        far = solver.bounded_matrix(pts, pair_search=remote.pairs(mid))
    finally:
        remote.close()
    here = solver.bounded_matrix(pts)
    assert_array_equal(far.exact, here.exact)
    assert far.exact.sum() > len(pts)  # the neighbours were searched, not only the diagonal
    # the tasks group the pairs into searches otherwise than one process does, so a pair
    # may be searched from its other end: the same distance up to rounding
    assert_allclose(far.upper, here.upper, rtol=1e-13)


def test_cancelled_pairs_cancel_their_tasks(dask: tuple[Any, Any],
                                            stored: tuple[Path, str, SurfaceSolver]) -> None:
    """Pairs cancelled while their tasks run answer nan for what was not done (and the
    exact distance for the rest); the tasks left are cancelled on the cluster."""
    cluster, client = dask
    data, mid, solver = stored
    pts = solver.locate(points(120, 45, seed=12))
    a, b = pts[:60].repeat(30, axis=0), np.tile(pts[60:90], (60, 1))  # 1,800 long pairs
    remote = Cluster(cluster.scheduler_address, data, min_cells=1)
    remote.connect()
    token = CancelToken()
    store = str(data.resolve())
    before = pairs_answered(client, store)
    result: dict[str, Any] = {}
    run = threading.Thread(target=lambda: result.update(d=remote.pair_distances(mid, a, b, token)))
    run.start()
    wait_for(lambda: pairs_answered(client, store) > before or not run.is_alive(),
             "a first pair task to be done", timeout_s=120, interval_s=0.02)
    token.cancel()
    run.join(timeout=60)
    remote.close()
    got = result["d"]
    done = ~np.isnan(got)
    assert not done.all()
    assert remote.cancelled_tasks > 0
    assert_allclose(got[done], solver.pair_distances(a[done], b[done]), rtol=1e-12)
    _settles(client)


def test_a_plan_whose_exact_time_runs_out_cancels_its_cluster_tasks(
        dask: tuple[Any, Any], tmp_path: Path) -> None:
    """With every worker busy, a plan's pair tasks wait past their share of the time
    limit: the plan answers on the bounds (its legs exact all the same) and cancels
    them."""
    cluster, client = dask
    data = tmp_path / "data"
    app = create_app(Settings(data_dir=data, workers=2, dask_min_cells=1,
                              dask_scheduler=cluster.scheduler_address))
    with TestClient(app) as c:
        mid = upload(c, {"name": "wide", "heightmap": {"z": hills(60), "spacing": 1.0}})
        remote = app.state.services.solvers.cluster
        targets = [{"id": f"t{k}", "location": p} for k, p in enumerate(points(30, 60, seed=13))]
        body = {"map_id": mid, "robots": [{"id": "r1", "start": [1, 1]},
                                         {"id": "r2", "start": [58, 58]}],
                "targets": targets, "time_limit_ms": 10000, "geometry": False}
        first = c.post("/v1/plan", json=body)  # the workers prepare the map
        assert first.status_code == 200, first.text
        store = str(data.resolve())
        answered = pairs_answered(client, store)
        assert answered > 0
        cancelled = remote.cancelled_tasks
        # each worker's only thread waits on an event the test sets once the plan has
        # answered: the workers stay busy past the plan's exact share of its time limit
        # however slowly the plan runs on a loaded machine (a time limit roomy enough
        # for the legs and the fleet search under load)
        release = Event(f"release-{time.monotonic_ns()}", client=client)
        busy = [client.submit(release.wait, 300, workers=[w], pure=False)
                for w in client.nthreads()]
        try:
            wait_for(lambda: sum(len(keys) for keys in client.processing().values())
                     >= len(busy), "every worker to be busy", timeout_s=120, interval_s=0.02)
            answer = c.post("/v1/plan", json=body)
        finally:
            release.set()
            client.cancel(busy)
        assert answer.status_code == 200, answer.text
        assert remote.cancelled_tasks > cancelled
        assert pairs_answered(client, store) == answered
        routes = answer.json()["routes"]
        legs = [leg for route in routes for leg in route["legs"]]
        assert len(legs) == sum(len(route["targets"]) for route in routes) == len(targets)
        solver = SolverCache(MapStore(data), 1, Metrics()).get(mid)
        where = {t["id"]: t["location"] for t in targets} | {"r1": [1, 1], "r2": [58, 58]}
        a = solver.locate([where[leg["from"]] for leg in legs])
        b = solver.locate([where[leg["to"]] for leg in legs])
        assert_allclose([leg["distance"] for leg in legs], solver.pair_distances(a, b),
                        rtol=1e-9)
    _settles(client)


def _settles(client: Any) -> None:
    """Nothing stays queued or running on the cluster (cancelled tasks leave soon)."""
    wait_for(lambda: not any(client.processing().values()), "the cluster to settle",
             timeout_s=120)


def _terrain(data_dir: Path, map_id: str) -> Any:
    from planner.terrain import TerrainMesh

    return TerrainMesh.from_arrays(MapStore(data_dir).load_arrays(map_id)[1])


# -- faults ---------------------------------------------------------------------------


@pytest.fixture
def stored(tmp_path: Path) -> tuple[Path, str, SurfaceSolver]:
    """A 45x45 map in a store, and its embedded solver."""
    data = tmp_path / "data"
    app = create_app(Settings(data_dir=data, workers=1))
    with TestClient(app) as c:
        mid = upload(c, {**MAP, "heightmap": {"z": hills(45), "spacing": 1.0}})
    return data, mid, SolverCache(MapStore(data), 1, Metrics()).get(mid)


def test_a_worker_killed_mid_matrix_changes_nothing(dask: tuple[Any, Any],
                                                    stored: tuple[Path, str, SurfaceSolver]
                                                    ) -> None:
    cluster, client = dask
    data, mid, solver = stored
    pts = solver.locate(points(50, 45, seed=4))
    expected = solver.matrix(pts)
    remote = Cluster(cluster.scheduler_address, data, min_cells=1)
    remote.connect()
    result: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: result.update(d=remote.matrix(mid, pts)))
    worker.start()
    # once a worker is busy with a matrix task, kill it
    def busy_worker() -> str | bool:
        for address, keys in client.processing().items():
            if any("matrix_block" in str(k) for k in keys):
                return str(address)
        return not worker.is_alive()  # True: the matrix ended first

    victim = wait_for(busy_worker, "a worker busy with a matrix task", timeout_s=120,
                      interval_s=0.02)
    assert isinstance(victim, str), "the matrix finished before a worker could be killed"
    kill_worker(client, victim, worker_pids(client)[victim])
    worker.join(timeout=120)
    remote.close()
    # the reruns answer the same pairs again; the embedded reference may have answered a
    # many-destination source by one propagation: equal up to rounding
    assert_allclose(result["d"], expected, rtol=1e-12, atol=1e-12)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker


def test_a_timed_out_matrix_cancels_its_tasks(dask: tuple[Any, Any],
                                              stored: tuple[Path, str, SurfaceSolver]) -> None:
    cluster, client = dask
    data, mid, solver = stored
    pts = solver.locate(points(70, 45, seed=5))  # 2,415 pairs: seconds of work
    remote = Cluster(cluster.scheduler_address, data, min_cells=1)
    remote.connect()
    with pytest.raises(SolveTimeout):
        remote.matrix(mid, pts, deadline=time.monotonic() + 0.2)
    remote.close()
    # nothing of it stays queued or running on the cluster
    wait_for(lambda: not any(client.processing().values()), "the cluster to settle",
             timeout_s=120)


def test_an_unreachable_scheduler_stops_the_start_up(tmp_path: Path) -> None:
    with refused_address() as refused:  # held bound, never listening: refused throughout
        settings = Settings(data_dir=tmp_path / "data", dask_scheduler=f"tcp://{refused}",
                            dask_connect_timeout_s=1.0)
        with pytest.raises(ClusterUnavailable, match="cannot reach the Dask scheduler"):
            create_app(settings)


def test_a_scheduler_lost_mid_request_answers_503(tmp_path: Path, error: Any) -> None:
    data = tmp_path / "data"
    with local_cluster(1) as (cluster, _):
        app = create_app(Settings(data_dir=data, workers=2,
                                  dask_scheduler=cluster.scheduler_address, dask_min_cells=1,
                                  dask_connect_timeout_s=1.0))
        with TestClient(app) as c:
            mid = upload(c, {**MAP, "heightmap": {"z": hills(45), "spacing": 1.0}})
            answers: list[Any] = []
            body = {"sources": points(40, 45, seed=6)}
            request = threading.Thread(
                target=lambda: answers.append(c.post(f"/v1/maps/{mid}/matrix", json=body)))
            request.start()
            wait_for(lambda: any(cluster.scheduler.tasks) or not request.is_alive(),
                     "the matrix to reach the scheduler", timeout_s=120, interval_s=0.02)
            cluster.close()
            request.join(timeout=60)
            assert not request.is_alive(), "the request hung after the scheduler was lost"
            err = error(answers[0], 503, "ClusterUnavailable")
            assert err["detail"]["reason"] == "cluster_unavailable"
            assert "Retry-After" in answers[0].headers
            # later requests too get a 503 at once, never a hang
            later = c.post(f"/v1/maps/{mid}/matrix", json=body)
            error(later, 503, "ClusterUnavailable")
            # small matrices stay local and keep working
            cluster_of_app = app.state.services.solvers.cluster
            cluster_of_app.min_cells = 10_000
            ok = c.post(f"/v1/maps/{mid}/matrix", json={"sources": body["sources"][:3]})
            assert ok.status_code == 200, ok.text
            # a scheduler back at the same address is used again, without a restart
            cluster_of_app.min_cells = 1
            port = int(cluster.scheduler_address.rsplit(":", 1)[1])
            with local_cluster(1, scheduler_port=port):
                for _ in range(300):
                    again = c.post(f"/v1/maps/{mid}/matrix", json=body)
                    if again.status_code == 200:
                        break
                    error(again, 503, "ClusterUnavailable")
                    time.sleep(0.1)
                assert again.status_code == 200, again.text
