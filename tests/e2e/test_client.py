"""The ``surfplan`` command-line client against a real ``surfplan serve``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from server_process import console_script, wait_for

Server = Any  # the ``server`` fixture's class lives in conftest.py


@pytest.fixture(scope="module")
def server(module_server: Server) -> Server:
    return module_server

ROBOTS = [{"id": "r1", "start": [1, 1]}, {"id": "r2", "start": [18, 18]}]
TARGETS = [{"id": "t1", "location": [3, 16]}, {"id": "t2", "location": [16, 3]},
           {"id": "in-rock", "location": [9.5, 9.5]}]


def surfplan(*args: str, url: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([console_script(), *args, "--url", url], capture_output=True,
                          text=True, timeout=timeout_s, check=False)


def without_timings(plan: dict[str, Any]) -> dict[str, Any]:
    return {**plan, "summary": {k: v for k, v in plan["summary"].items() if k != "timings_ms"}}


def test_plan_and_matrix_commands_print_the_answers(server: Server, terrain: dict,
                                                    tmp_path: Path) -> None:
    with server.client() as c:
        map_id = c.post("/v1/maps", json=terrain).json()["map_id"]
        plan = {"map_id": map_id, "robots": ROBOTS, "targets": TARGETS, "time_limit_ms": 1500}
        (tmp_path / "plan.json").write_text(json.dumps(plan))
        done = surfplan("plan", str(tmp_path / "plan.json"), url=server.url)
        assert done.returncode == 0, done.stderr
        answer = json.loads(done.stdout)
        assert without_timings(answer) == without_timings(c.post("/v1/plan", json=plan).json())
        assert "100%" in done.stderr  # the bar reached its end

        matrix = {"sources": [[1, 1], [2, 15]], "destinations": [[17, 3], [15, 16]]}
        (tmp_path / "matrix.json").write_text(json.dumps(matrix))
        done = surfplan("matrix", str(tmp_path / "matrix.json"), "--map-id", map_id, "--quiet",
                        url=server.url)
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout) == c.post(f"/v1/maps/{map_id}/matrix", json=matrix).json()

        bad = {**plan, "robots": [{"id": "r1", "start": [-5, 1]}]}
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        failed = surfplan("plan", str(tmp_path / "bad.json"), "--quiet", url=server.url)
        assert failed.returncode == 1 and failed.stdout == ""
        assert json.loads(failed.stderr.strip().splitlines()[-1])["code"] == "OutsideMap"


def _ctrl_c_as_at_a_terminal() -> None:
    """A runner that started the suite in the background (``cmd &`` in a script) passes
    SIGINT on ignored, and Python then never raises KeyboardInterrupt: the command gets
    the default disposition a terminal gives it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_cancels_the_job(server: Server, terrain: dict, tmp_path: Path) -> None:
    # a plan whose search runs for seconds of wall time on any load: a time window on
    # every target makes the fleet search's budget 0.25 + 0.05 s a target (10.25 s here)
    rng = np.random.default_rng(4)
    targets = [{"id": f"t{k}", "location": p, "time_windows": [[0.0, 1.0e6]]}
               for k, p in enumerate(rng.uniform(0.5, 7.5, (200, 2)).round(3).tolist())]
    with server.client() as c:
        map_id = c.post("/v1/maps", json=terrain).json()["map_id"]
    plan = {"map_id": map_id, "robots": ROBOTS, "targets": targets, "method": "dijkstra",
            "time_limit_ms": 60000, "geometry": False}
    (tmp_path / "long.json").write_text(json.dumps(plan))
    proc = subprocess.Popen([console_script(), "plan", str(tmp_path / "long.json"),
                             "--url", server.url], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, preexec_fn=_ctrl_c_as_at_a_terminal)
    assert proc.stderr is not None and proc.stdout is not None
    shown = bytearray()

    def read_stderr() -> None:
        while chunk := os.read(proc.stderr.fileno(), 4096):
            shown.extend(chunk)

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        # Ctrl-C once the command shows the job in its search: the command knows its job
        # and the search has its whole budget ahead of it
        wait_for(lambda: proc.poll() is not None or b"solving" in shown,
                 "the command to show the job solving", timeout_s=180)
        assert proc.poll() is None, shown.decode()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(timeout=30)
        out = proc.stdout.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    err = shown.decode()
    assert proc.returncode == 130, err
    assert out == ""
    job_id = re.search(r"job (j_[0-9a-f]{16}) cancelled", err)
    assert job_id is not None, err
    with server.client() as c:
        assert c.get(f"/v1/jobs/{job_id.group(1)}").json()["status"] == "cancelled"


def _ply(vertices: np.ndarray, faces: np.ndarray) -> str:
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
            "property float64 x", "property float64 y", "property float64 z",
            f"element face {len(faces)}", "property list uchar int vertex_indices",
            "end_header"]
    rows = [" ".join(repr(float(v)) for v in row) for row in vertices]
    rows += ["3 " + " ".join(str(int(i)) for i in face) for face in faces]
    return "\n".join(head + rows) + "\n"


def test_import_command_uploads_a_terrain_file(server: Server, tmp_path: Path) -> None:
    assert "/v1/maps/import" in httpx.get(server.url + "/openapi.json").json()["paths"]
    done = surfplan("import", str(tmp_path / "absent.ply"), url=server.url)
    assert done.returncode == 2 and "absent.ply" in done.stderr  # no such file
    xs, ys = np.meshgrid(np.arange(6.0), np.arange(5.0))
    vertices = np.column_stack([xs.ravel(), ys.ravel(), 0.1 * np.sin(xs.ravel())])
    faces = np.array([[r * 6 + c, r * 6 + c + 1, (r + 1) * 6 + c + 1] for r in range(4)
                      for c in range(5)] + [[r * 6 + c, (r + 1) * 6 + c + 1, (r + 1) * 6 + c]
                                            for r in range(4) for c in range(5)])
    (tmp_path / "hill.ply").write_text(_ply(vertices, faces))
    done = surfplan("import", str(tmp_path / "hill.ply"), "--name", "hill", url=server.url)
    assert done.returncode == 0, done.stderr
    meta = json.loads(done.stdout)
    assert (meta["name"], meta["vertices"], meta["faces"]) == ("hill", 30, 40)
    assert httpx.get(f"{server.url}/v1/maps/{meta['map_id']}").json() == meta


def test_crs_options_of_the_commands(server: Server, tmp_path: Path) -> None:
    """``import --crs --frame --max-error`` and ``plan --crs``: a lon/lat DEM, a plan in
    lon/lat."""
    import rasterio
    from rasterio.transform import Affine

    cell = 1.0 / 1200.0
    r, c = np.meshgrid(np.arange(20), np.arange(24), indexing="ij")
    z = (200.0 + 10.0 * np.sin(c / 4.0) * np.cos(r / 5.0)).astype(np.float32)
    with rasterio.open(tmp_path / "dem.tif", "w", driver="GTiff", width=24, height=20, count=1,
                       dtype="float32", transform=Affine(cell, 0, 10.0, 0, -cell, 50.0)) as ds:
        ds.write(z, 1)  # no CRS in the file: --crs gives it
    done = surfplan("import", str(tmp_path / "dem.tif"), "--crs", "EPSG:4326", "--frame",
                    "EPSG:25832", "--max-error", "0.5", "--quiet", url=server.url)
    assert done.returncode == 0, done.stderr
    meta = json.loads(done.stdout)
    assert meta["crs"] == {"source": "EPSG:4326", "frame": "EPSG:25832"}
    assert meta["max_error"] == 0.5 and meta["vertices"] < 20 * 24
    start, target = [10.0 + 2.5 * cell, 50.0 - 3.5 * cell], [10.0 + 20.5 * cell, 50.0 - 15 * cell]
    plan = {"map_id": meta["map_id"], "robots": [{"id": "r1", "start": start}],
            "targets": [{"id": "t1", "location": target}], "time_limit_ms": 2000}
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    done = surfplan("plan", str(tmp_path / "plan.json"), "--crs", "EPSG:4326", "--quiet",
                    url=server.url)
    assert done.returncode == 0, done.stderr
    line = json.loads(done.stdout)["routes"][0]["legs"][0]["geometry"]["coordinates"]
    np.testing.assert_allclose([line[0][:2], line[-1][:2]], [start, target], atol=1e-10)
