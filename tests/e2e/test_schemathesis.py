"""Schemathesis against a real ``surfplan serve``: every check, every phase, no failure.

The run is the ``st`` command line, as a client's CI would run it, against a server on a
temporary data dir that holds the README's quick-start map (the examples name it).
Every check is on; ``positive_data_acceptance`` lets 413 and 422 through (a schema
cannot say that a point lies on the map) and ``schemathesis_checks.py`` checks instead
that such a 422 names no rule the schema states; a 503 (``Timeout`` when the machine is
busy, with ``Retry-After``) is the documented answer to try again, not a server error.
The case count is bounded (``MAX_EXAMPLES`` per operation in fuzzing) so the run fits
the suite; the run's count is reported in pytest's closing summary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from server_process import Server

from schemas.maps import QUICK_START_MAP, QUICK_START_MAP_ID

MAX_EXAMPLES = 10
"""Cases per operation in the fuzzing phase (examples and coverage are what the schema
gives; the stateful phase runs as many scenarios)."""

ST = Path(sys.executable).parent / "st"
HERE = Path(__file__).parent

CONFIG = f"""\
workers = 2
request-timeout = 60
seed = 20261219
hooks = "schemathesis_checks"

[generation]
mode = "all"
max-examples = {MAX_EXAMPLES}
database = "none"

[phases]
enabled = true

[checks]
enabled = true
# 503 is the contract's "try again" answer (Timeout under load, with Retry-After), not a
# server error; 500 stays one
not_a_server_error.expected-statuses = ["2xx", "3xx", "4xx", "503"]
positive_data_acceptance.expected-statuses = ["2xx", "401", "404", "409", "413", "422", "503"]
"""


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Server]:
    srv = Server(tmp_path / "data", tmp_path)
    srv.start()
    try:
        with srv.client() as c:
            created = c.post("/v1/maps", json=QUICK_START_MAP)
            assert created.status_code == 201, created.text
            assert created.json()["map_id"] == QUICK_START_MAP_ID
        yield srv
    finally:
        srv.kill()


def run_schemathesis(url: str, workdir: Path) -> tuple[subprocess.CompletedProcess[str],
                                                         dict[str, Any]]:
    (workdir / "schemathesis.toml").write_text(CONFIG)
    report = workdir / "report.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(HERE), *filter(None, [os.environ.get("PYTHONPATH")])])}
    done = subprocess.run(
        [str(ST), "--config-file", str(workdir / "schemathesis.toml"), "--no-color", "run",
         f"{url}/openapi.json", "--report", "json", "--report-json-path", str(report)],
        capture_output=True, text=True, timeout=1500, cwd=workdir, env=env, check=False)
    return done, json.loads(report.read_text()) if report.exists() else {}


def test_schemathesis_finds_no_failure(served: Server, tmp_path: Path,
                                       record_property: Any) -> None:
    done, report = run_schemathesis(served.url, tmp_path)
    out = done.stdout + done.stderr
    assert report, out[-6000:]
    cases = report["test_cases"]
    record_property("schemathesis", f"{cases['generated']} cases, every check, phases "
                    f"{', '.join(report['phases'])}, {len(report['failures'])} failures "
                    f"(fuzzing: {MAX_EXAMPLES} cases per operation)")
    assert report["failures"] == [] and report["errors"] == [], out[-12000:]
    assert cases["with_failures"] == 0 and cases["errored"] == 0, out[-12000:]
    assert {name: phase["status"] for name, phase in report["phases"].items()} == {
        "examples": "success", "coverage": "success", "fuzzing": "success",
        "stateful": "success"}, out[-6000:]
    assert report["operations"]["tested"] == report["operations"]["total"], report["operations"]
    assert done.returncode == 0, out[-6000:]
    # nothing the run sent left the server unable to answer
    assert httpx.get(f"{served.url}/healthz", timeout=5).status_code == 200
