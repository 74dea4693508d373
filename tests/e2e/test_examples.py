"""Every example of the README (its curl commands) and of ``/openapi.json`` (each request
body's examples), sent as written to a real ``surfplan serve``: each answers 2xx, and a job
an example starts finishes ``done``."""

from __future__ import annotations

import re
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from server_process import Server

from schemas.maps import QUICK_START_MAP, QUICK_START_MAP_ID

README = Path(__file__).resolve().parents[2] / "README.md"
JOB_PLACEHOLDER = "j_0123456789abcdef"  # the README's stand-in for the id a job answered
FINISHED = ("done", "failed", "cancelled")


@dataclass
class Curl:
    """One curl command of the README."""

    method: str
    path: str
    headers: dict[str, str] = field(default_factory=dict)
    data: str | None = None
    form: list[tuple[str, str]] = field(default_factory=list)
    output: str | None = None

    @property
    def line(self) -> str:
        return f"{self.method} {self.path}"


def curl_commands(markdown: str) -> list[Curl]:
    """The curl commands of the markdown's ``sh`` blocks, in order."""
    commands: list[Curl] = []
    for block in re.findall(r"```sh\n(.*?)```", markdown, flags=re.S):
        words = shlex.split(block.replace("\\\n", " "), comments=True)
        starts = [i for i, w in enumerate(words) if w == "curl"]
        if not starts:
            continue
        for a, b in zip(starts, [*starts[1:], len(words)], strict=True):
            commands.append(parse_curl(words[a + 1:b]))
    return commands


def parse_curl(words: list[str]) -> Curl:
    method: str | None = None
    url = None
    headers: dict[str, str] = {}
    data = output = None
    form: list[tuple[str, str]] = []
    it = iter(words)
    for word in it:
        if word in ("-s", "-i", "-si"):
            continue
        if word == "-X":
            method = next(it)
        elif word == "-H":
            name, _, value = next(it).partition(":")
            headers[name.strip().lower()] = value.strip()
        elif word == "-d":
            data = next(it)
        elif word == "-F":
            name, _, value = next(it).partition("=")
            form.append((name, value))
        elif word == "-o":
            output = next(it)
        elif word.startswith("localhost:8000/"):
            url = word
        else:
            raise AssertionError(f"the test does not know curl's {word!r}")
    assert url is not None, words
    path = url.removeprefix("localhost:8000")
    method = method or ("POST" if data is not None or form else "GET")
    return Curl(method, path, headers, data, form, output)


def write_dem(path: Path) -> None:
    """The ``dem.tif`` the README's import example sends: a small GeoTIFF hill."""
    import rasterio
    from rasterio.transform import from_origin

    y, x = np.mgrid[0:6, 0:7].astype(float)
    z = np.exp(-((x - 3) ** 2 + (y - 3) ** 2) / 6.0).astype("float32")
    with rasterio.open(path, "w", driver="GTiff", width=7, height=6, count=1,
                       dtype="float32", transform=from_origin(0.0, 6.0, 1.0, 1.0)) as dst:
        dst.write(z, 1)


def write_survey(path: Path) -> None:
    """The ``survey.tif`` of the README's v1.2 import example: a 64 x 64 UTM 33N survey
    grid at 0.5 m with centimetres of seeded noise (so the TIN keeps part of it)."""
    import rasterio
    from rasterio.crs import CRS
    from rasterio.transform import from_origin

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:64].astype(float)
    z = (2.0 * np.sin(x / 9.0) * np.cos(y / 11.0) + rng.normal(0.0, 0.03, x.shape))
    with rasterio.open(path, "w", driver="GTiff", width=64, height=64, count=1,
                       dtype="float32", crs=CRS.from_epsg(32633),
                       transform=from_origin(500_000.0, 4_600_032.0, 0.5, 0.5)) as dst:
        dst.write(z.astype("float32"), 1)


def follow(client: httpx.Client, job: dict[str, Any], timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while job["status"] not in FINISHED:
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
        job = client.get(f"/v1/jobs/{job['job_id']}").json()
    return job


def send(client: httpx.Client, curl: Curl, cwd: Path, job_id: str | None) -> httpx.Response:
    path = curl.path if job_id is None else curl.path.replace(JOB_PLACEHOLDER, job_id)
    if curl.form:
        files: dict[str, Any] = {}
        data: dict[str, str] = {}
        for name, value in curl.form:
            if value.startswith("@"):
                files[name] = (value[1:], (cwd / value[1:]).read_bytes())
            else:
                data[name] = value
        response = client.request(curl.method, path, files=files, data=data)
    else:
        response = client.request(curl.method, path, content=curl.data, headers=curl.headers)
    if curl.output is not None:
        (cwd / curl.output).write_bytes(response.content)
    return response


def test_the_readme_parses_into_the_commands_it_shows() -> None:
    commands = curl_commands(README.read_text())
    lines = [c.line for c in commands]
    assert lines[0] == "POST /v1/maps" and "POST /v1/plan" in lines and "POST /v1/jobs" in lines
    assert f"POST /v1/maps/{QUICK_START_MAP_ID}/route" in lines
    assert len(commands) >= 15, lines


def test_readme_examples_answer_2xx_as_written(server: Server, tmp_path: Path) -> None:
    write_dem(tmp_path / "dem.tif")
    write_survey(tmp_path / "survey.tif")
    commands = curl_commands(README.read_text())
    job_id = None
    with server.client() as client:
        for curl in commands:
            response = send(client, curl, tmp_path, job_id)
            assert response.is_success, (curl.line, response.status_code, response.text)
            if curl.line == "POST /v1/maps" and curl.data is not None:
                # the README's map is the quick-start map the schema's examples are on
                assert response.json()["map_id"] == QUICK_START_MAP_ID
            if curl.line == "POST /v1/jobs":
                job = response.json()
                assert response.headers["location"] == f"/v1/jobs/{job['job_id']}"
                final = follow(client, job)
                assert final["status"] == "done", final
                job_id = job["job_id"]
    assert (tmp_path / "map.png").read_bytes().startswith(b"\x89PNG")


def test_readme_python_runs_as_written(server: Server, capsys: pytest.CaptureFixture[str]) -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no Python example"
    for block in blocks:
        # the one change: the service's address is this test's server
        exec(compile(block.replace("http://127.0.0.1:8000", server.url), "README.md", "exec"),
             {"__name__": "readme"})
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("r1 ") and any(line.startswith("done ") for line in printed)


def resolve(doc: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        schema = {**doc["components"]["schemas"][name],
                  **{k: v for k, v in schema.items() if k != "$ref"}}
    return schema


def body_examples(doc: dict[str, Any], schema: dict[str, Any]) -> list[Any]:
    """The examples a body schema gives: its own, else each variant's of a union."""
    schema = resolve(doc, schema)
    if schema.get("examples"):
        return list(schema["examples"])
    found: list[Any] = []
    for variant in schema.get("oneOf", []) + schema.get("anyOf", []):
        found += body_examples(doc, variant)
    return found


def schema_requests(doc: dict[str, Any]) -> list[tuple[str, str, Any]]:
    """``(method, path, body)`` for every example of every request body of the document,
    path parameters filled in with their own examples."""
    requests = []
    for template, item in doc["paths"].items():
        for method, op in item.items():
            content = op.get("requestBody", {}).get("content", {})
            if "application/json" not in content:
                continue
            path = template
            for param in op.get("parameters", []):
                if param["in"] == "path":
                    examples = param.get("examples") or param["schema"].get("examples")
                    assert examples, f"{method} {template}: {param['name']} has no example"
                    value = examples[0] if isinstance(examples, list) else next(
                        iter(examples.values()))["value"]
                    path = path.replace("{" + param["name"] + "}", str(value))
            media = content["application/json"]
            examples = [e["value"] for e in media.get("examples", {}).values()]
            examples += body_examples(doc, media["schema"])
            assert examples, f"{method.upper()} {template} has no example"
            requests += [(method.upper(), path, body) for body in examples]
    return requests


def test_schema_examples_answer_2xx_as_written(server: Server) -> None:
    with server.client() as client:
        assert client.post("/v1/maps", json=QUICK_START_MAP).json()["map_id"] == QUICK_START_MAP_ID
        doc = client.get("/openapi.json").json()
        requests = schema_requests(doc)
        assert {(m, p.split("/m_")[0]) for m, p, _ in requests} >= {
            ("POST", "/v1/maps"), ("POST", "/v1/plan"), ("POST", "/v1/jobs")}
        for method, path, body in requests:
            response = client.request(method, path, json=body)
            assert response.is_success, (method, path, body, response.status_code, response.text)
            if path == "/v1/jobs":
                final = follow(client, response.json())
                assert final["status"] == "done", (body, final)


@pytest.fixture
def server(tmp_path: Path) -> Any:
    srv = Server(tmp_path / "data", tmp_path)
    srv.start()
    yield srv
    srv.kill()
