"""A client generated from ``/openapi.json`` by openapi-python-client, as fleet software
builds one: it generates without a warning, and it works against a real server."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import pytest
from server_process import Server

from schemas.maps import QUICK_START_MAP, QUICK_START_MAP_ID

GENERATOR = Path(sys.executable).parent / "openapi-python-client"
# the generator reads an unknown binary media type as untyped: the document's PNG is bytes
CONFIG = "content_type_overrides:\n  image/png: application/octet-stream\n"
PACKAGE = "surfplan_client"


@pytest.fixture(scope="module")
def server(module_server: Server) -> Server:
    return module_server


@pytest.fixture(scope="module")
def generated(server: Server, tmp_path_factory: pytest.TempPathFactory) -> Iterator[
        tuple[subprocess.CompletedProcess[str], Path]]:
    root = tmp_path_factory.mktemp("generated")
    (root / "openapi.json").write_bytes(httpx.get(f"{server.url}/openapi.json").content)
    (root / "config.yaml").write_text(CONFIG)
    # its post hooks run ruff: the one installed beside this interpreter
    env = {**os.environ, "PATH": os.pathsep.join([str(GENERATOR.parent), os.environ["PATH"]])}
    done = subprocess.run(
        [str(GENERATOR), "generate", "--path", str(root / "openapi.json"), "--output-path",
         str(root / PACKAGE), "--meta", "none", "--config", str(root / "config.yaml")],
        capture_output=True, text=True, timeout=300, cwd=root, env=env, check=False)
    sys.path.insert(0, str(root))
    try:
        yield done, root
    finally:
        sys.path.remove(str(root))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def module(name: str) -> ModuleType:
    return importlib.import_module(f"{PACKAGE}.{name}")


def test_the_client_generates_without_warnings(generated: tuple[Any, Path]) -> None:
    done, root = generated
    out = done.stdout + done.stderr
    assert done.returncode == 0, out
    assert "warning" not in out.lower(), out
    assert "error" not in out.lower(), out
    # short operation ids make short names; every model is named, none "...Type0"
    api = sorted(p.stem for p in (root / PACKAGE / "api").rglob("*.py") if p.stem != "__init__")
    assert {"create_map", "import_map", "list_maps", "get_map", "delete_map", "route", "matrix",
            "plan", "create_job", "get_job", "cancel_job", "hillshade"} <= set(api), api
    models = [p.stem for p in (root / PACKAGE / "models").glob("*.py")]
    assert not [m for m in models if "http_validation_error" in m or "_v1_" in m
                or "type_0" in m], models
    assert {"method", "job_phase", "error_code", "map_from_heightmap", "plan_job_create"} <= set(
        models), models


def test_the_generated_client_drives_map_route_matrix_plan_job_and_hillshade(
        server: Server, generated: tuple[Any, Path]) -> None:
    done, _ = generated
    assert done.returncode == 0, done.stdout + done.stderr
    client_mod = importlib.import_module(PACKAGE)
    models = module("models")
    types = module("types")
    client = client_mod.Client(base_url=server.url, raise_on_unexpected_status=True,
                               timeout=httpx.Timeout(60.0))
    with client:
        body = models.MapFromHeightmap.from_dict(QUICK_START_MAP)
        created = module("api.maps.create_map").sync_detailed(client=client, body=body)
        assert created.status_code in (200, 201)
        meta = created.parsed
        assert isinstance(meta, models.MapMeta) and meta.map_id == QUICK_START_MAP_ID
        assert meta.created_at.tzinfo is not None  # a date-time, parsed

        route = module("api.paths.route").sync(
            map_id=meta.map_id, client=client,
            body=models.RouteRequest.from_dict({"from": [0, 0], "to": [3, 3]}))
        assert isinstance(route, models.RouteResponse) and route.distance > 0

        missing = module("api.paths.route").sync(
            map_id="m_000000000000", client=client,
            body=models.RouteRequest.from_dict({"from": [0, 0], "to": [3, 3]}))
        assert isinstance(missing, models.ErrorBody)
        assert missing.code == models.ErrorCode.MAPNOTFOUND

        matrix = module("api.paths.matrix").sync(
            map_id=meta.map_id, client=client,
            body=models.MatrixRequest.from_dict({"sources": [[0, 0], [3, 0]]}))
        assert isinstance(matrix, models.MatrixResponse) and len(matrix.distances) == 2

        request = {"map_id": meta.map_id, "robots": [{"id": "r1", "start": [0, 0]}],
                   "targets": [{"id": "t1", "location": [0, 3]}]}
        plan = module("api.plan.plan").sync(client=client,
                                           body=models.PlanRequest.from_dict(request))
        assert isinstance(plan, models.PlanResponse)
        assert plan.routes[0].targets == ["t1"]

        job = module("api.jobs.create_job").sync_detailed(
            client=client, body=models.PlanJobCreate.from_dict({"kind": "plan",
                                                                "request": request}))
        assert job.status_code == 202 and job.headers["location"].endswith(job.parsed.job_id)
        view = job.parsed
        get_job = module("api.jobs.get_job")
        deadline = time.monotonic() + 120
        while view.status not in ("done", "failed", "cancelled"):
            assert time.monotonic() < deadline, view
            time.sleep(0.05)
            view = get_job.sync(job_id=view.job_id, client=client)
        assert view.status == "done", view
        assert isinstance(view.result, models.PlanResponse)
        assert view.result.routes[0].targets == ["t1"]

        png = module("api.pictures.hillshade").sync_detailed(map_id=meta.map_id,
                                                             client=client, width=64)
        assert png.status_code == 200
        assert isinstance(png.parsed, types.File)
        assert png.parsed.payload.read().startswith(b"\x89PNG\r\n\x1a\n")
