"""The client flags of ``surfplan`` (``--api-key``, ``--obstacles``, ``--max-slope-deg``)
end to end, against a real ``surfplan serve`` that requires an API key."""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from server_process import Server, console_script

KEY = "k-0123456789"
# A 6 x 5 grid mesh: flat for x <= 3, then a ramp z = 2 (x - 3), 63.4 degrees steep.
XS, YS = np.meshgrid(np.arange(6.0), np.arange(5.0))
VERTICES = np.column_stack([XS.ravel(), YS.ravel(), 2.0 * np.maximum(XS.ravel() - 3.0, 0.0)])
FACES = np.array([[r * 6 + c, r * 6 + c + 1, (r + 1) * 6 + c + 1] for r in range(4)
                  for c in range(5)] + [[r * 6 + c, (r + 1) * 6 + c + 1, (r + 1) * 6 + c]
                                        for r in range(4) for c in range(5)])
STEEP = int(np.count_nonzero(VERTICES[FACES][:, :, 0].min(axis=1) >= 3.0))  # 16 ramp faces
ROCK = [{"id": "rock", "polygon": [[0.6, 0.6], [1.4, 0.6], [1.4, 1.4], [0.6, 1.4]]}]


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("keyed")
    srv = Server(root / "data", root, env={"SURFPLAN_API_KEY": KEY})
    srv.start()
    yield srv
    srv.kill()


@pytest.fixture(scope="module")
def ply(tmp_path_factory: pytest.TempPathFactory) -> Path:
    head = ["ply", "format ascii 1.0", f"element vertex {len(VERTICES)}",
            "property float64 x", "property float64 y", "property float64 z",
            f"element face {len(FACES)}", "property list uchar int vertex_indices",
            "end_header"]
    rows = [" ".join(repr(float(v)) for v in row) for row in VERTICES]
    rows += ["3 " + " ".join(str(int(i)) for i in face) for face in FACES]
    path = tmp_path_factory.mktemp("files") / "ramp.ply"
    path.write_text("\n".join(head + rows) + "\n")
    return path


def surfplan(*args: str, url: str, env_key: str | None = None) -> subprocess.CompletedProcess:
    """Run the console script; ``env_key`` is its SURFPLAN_API_KEY (none by default)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
    if env_key is not None:
        env["SURFPLAN_API_KEY"] = env_key
    return subprocess.run([console_script(), *args, "--url", url, "--quiet"], capture_output=True,
                          text=True, timeout=120, check=False, env=env)


def last_error(done: subprocess.CompletedProcess) -> dict[str, Any]:
    return json.loads(done.stderr.strip().splitlines()[-1])


def get(server: Server, path: str) -> Any:
    with server.client() as c:
        r = c.get(path, headers={"X-API-Key": KEY})
        assert r.status_code == 200, r.text
        return r.json()


def test_api_key_flag_and_env(keyed: Server, ply: Path, tmp_path: Path) -> None:
    missing = surfplan("import", str(ply), url=keyed.url)
    assert missing.returncode == 1 and missing.stdout == ""
    assert last_error(missing)["code"] == "Unauthorized"
    wrong = surfplan("import", str(ply), "--api-key", "not-the-key", url=keyed.url)
    assert wrong.returncode == 1 and last_error(wrong)["code"] == "Unauthorized"
    assert get(keyed, "/v1/maps") == {"maps": []}  # nothing got in

    done = surfplan("import", str(ply), "--api-key", KEY, "--name", "ramp", url=keyed.url)
    assert done.returncode == 0, done.stderr
    meta = json.loads(done.stdout)
    assert (meta["name"], meta["vertices"], meta["faces"]) == ("ramp", 30, 40)
    assert get(keyed, f"/v1/maps/{meta['map_id']}") == meta

    # the jobs commands send the key too: from the flag, or from SURFPLAN_API_KEY
    matrix = {"sources": [[0.5, 3.5], [2.5, 0.5]]}
    (tmp_path / "matrix.json").write_text(json.dumps(matrix))
    args = ("matrix", str(tmp_path / "matrix.json"), "--map-id", meta["map_id"])
    refused = surfplan(*args, url=keyed.url)
    assert refused.returncode == 1 and last_error(refused)["code"] == "Unauthorized"
    by_flag = surfplan(*args, "--api-key", KEY, url=keyed.url)
    by_env = surfplan(*args, url=keyed.url, env_key=KEY)
    assert by_flag.returncode == 0 and by_env.returncode == 0, (by_flag.stderr, by_env.stderr)
    with keyed.client() as c:
        want = c.post(f"/v1/maps/{meta['map_id']}/matrix", json=matrix,
                      headers={"X-API-Key": KEY}).json()
    assert json.loads(by_flag.stdout) == json.loads(by_env.stdout) == want
    # the flag wins over the environment
    overridden = surfplan(*args, "--api-key", "not-the-key", url=keyed.url, env_key=KEY)
    assert overridden.returncode == 1 and last_error(overridden)["code"] == "Unauthorized"


def test_max_slope_flag_closes_the_ramp(keyed: Server, ply: Path) -> None:
    done = surfplan("import", str(ply), "--api-key", KEY, "--max-slope-deg", "30",
                    url=keyed.url)
    assert done.returncode == 0, done.stderr
    meta = json.loads(done.stdout)
    assert STEEP == 16
    assert (meta["faces"], meta["passable_faces"]) == (40, 40 - STEEP)
    with keyed.client() as c:
        r = c.post(f"/v1/maps/{meta['map_id']}/route", headers={"X-API-Key": KEY},
                   json={"from": [0.5, 0.2], "to": [4.5, 2.2]})
        assert r.status_code == 422 and r.json()["code"] == "InObstacle", r.text
        ok = c.post(f"/v1/maps/{meta['map_id']}/route", headers={"X-API-Key": KEY},
                    json={"from": [0.5, 0.2], "to": [2.5, 3.7]})
        assert ok.status_code == 200, ok.text
        assert abs(ok.json()["distance"] - float(np.hypot(2.0, 3.5))) < 1e-9
    steeper = surfplan("import", str(ply), "--api-key", KEY, "--max-slope-deg", "70",
                       url=keyed.url)
    assert json.loads(steeper.stdout)["passable_faces"] == 40  # 63.4 degrees is allowed
    with keyed.client() as c:
        stored = len(c.get("/v1/maps", headers={"X-API-Key": KEY}).json()["maps"])
    bad = surfplan("import", str(ply), "--api-key", KEY, "--max-slope-deg", "120",
                   url=keyed.url)
    # the typed client checks the options before sending them: a usage error (exit 2)
    # naming the field, and nothing stored
    assert bad.returncode == 2 and "max_slope_deg" in bad.stderr, bad.stderr
    with keyed.client() as c:
        assert len(c.get("/v1/maps", headers={"X-API-Key": KEY}).json()["maps"]) == stored


def test_obstacles_flag_cuts_the_rock(keyed: Server, ply: Path, tmp_path: Path) -> None:
    (tmp_path / "rock.json").write_text(json.dumps(ROCK))
    done = surfplan("import", str(ply), "--api-key", KEY, "--obstacles",
                    str(tmp_path / "rock.json"), url=keyed.url)
    assert done.returncode == 0, done.stderr
    meta = json.loads(done.stdout)
    assert meta["obstacles"] == 1 and meta["passable_faces"] < meta["faces"]
    with keyed.client() as c:
        inside = c.post(f"/v1/maps/{meta['map_id']}/route", headers={"X-API-Key": KEY},
                        json={"from": [1.0, 1.0], "to": [2.5, 3.5]})
        assert inside.status_code == 422 and inside.json()["code"] == "InObstacle", inside.text
        # from (0.3, 0.3) to (1.7, 1.7) the straight line crosses the rock: the route goes
        # round one of its corners, (1.4, 0.6) or (0.6, 1.4): 2 * |(1.1, 0.3)|
        r = c.post(f"/v1/maps/{meta['map_id']}/route", headers={"X-API-Key": KEY},
                   json={"from": [0.3, 0.3], "to": [1.7, 1.7]})
        assert r.status_code == 200, r.text
        assert abs(r.json()["distance"] - 2 * float(np.hypot(1.1, 0.3))) < 1e-9
    (tmp_path / "broken.json").write_text("[{")
    broken = surfplan("import", str(ply), "--api-key", KEY, "--obstacles",
                      str(tmp_path / "broken.json"), url=keyed.url)
    assert broken.returncode == 2 and "broken.json" not in broken.stdout
    missing = surfplan("import", str(ply), "--api-key", KEY, "--obstacles",
                       str(tmp_path / "absent.json"), url=keyed.url)
    assert missing.returncode == 2 and "absent.json" in missing.stderr


def test_serve_on_port_zero_reports_its_port(tmp_path: Path) -> None:
    """``--port 0``: the system picks the port; the port file and the start-up log line
    give it, and the service answers there.  A port in use stops the start-up."""
    srv = Server(tmp_path / "data", tmp_path)
    srv.start(wait_kernels=False)
    try:
        port = int(srv.port_path.read_text())
        logged = [json.loads(line) for line in srv.log_path.read_text().splitlines() if line]
        listening = [r for r in logged if r["msg"] == "surfplan listening"]
        assert [(r["host"], r["port"]) for r in listening] == [("127.0.0.1", port)]
        assert srv.port == port != 0
        with srv.client() as c:
            assert c.get("/healthz").json() == {"status": "ok"}
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        taken = subprocess.run([console_script(), "serve", "--host", "127.0.0.1", "--port",
                                str(port), "--data-dir", str(tmp_path / "other")], env=env,
                               capture_output=True, text=True, timeout=120, check=False)
        assert taken.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in taken.stderr
    finally:
        srv.kill()
