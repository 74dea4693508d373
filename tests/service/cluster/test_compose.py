"""``docker-compose.yml`` describes the deployment the README's "Scale out" section states.

There is no container engine in CI, so the file is parsed (PyYAML) and checked against
the README's table, the Dockerfile and the settings, not run.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

import pytest
import yaml

from service.core.settings import Settings

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    return doc


@pytest.fixture(scope="module")
def readme_table() -> list[tuple[set[str], str, int]]:
    """Rows of the Scale out table: (the names in its first cell, what runs, how many)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("### Scale out", 1)[1].split("\n#", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[0] in ("service", "---"):
            continue
        count = re.match(r"\d+", cells[2])
        assert count is not None, line
        rows.append((set(re.findall(r"`([^`]+)`", cells[0])), cells[1], int(count.group())))
    assert rows, "no table in the README's Scale out section"
    return rows


def _row(rows: list[tuple[set[str], str, int]], names: set[str]) -> tuple[str, int]:
    for named, what, count in rows:
        if named == names:
            return what, count
    raise AssertionError(f"the README's Scale out table has no row for {sorted(names)}")


def _command(service: dict[str, Any]) -> list[str]:
    command = service.get("command", [])
    return shlex.split(command) if isinstance(command, str) else list(command)


def _count(service: dict[str, Any]) -> int:
    return int(service.get("deploy", {}).get("replicas", 1))


def _env(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment", {})
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {str(k): str(v) for k, v in env.items()}


def _dockerfile_cmd() -> list[str]:
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if line.startswith("CMD "):
            return list(yaml.safe_load(line[4:]))
    raise AssertionError("the Dockerfile has no CMD")


def test_every_container_runs_the_dockerfile_image(compose: dict[str, Any]) -> None:
    images = {s.get("image") for s in compose["services"].values()}
    assert len(images) == 1
    for service in compose["services"].values():
        assert service.get("build") in (".", {"context": "."})


def test_replicas_scheduler_and_workers_as_the_readme_says(
        compose: dict[str, Any], readme_table: list[tuple[set[str], str, int]]) -> None:
    services = compose["services"]
    replicas = {n: s for n, s in services.items() if not _command(s)}  # the image's CMD
    schedulers = {n: s for n, s in services.items() if _command(s)[:2] == ["dask", "scheduler"]}
    workers = {n: s for n, s in services.items() if _command(s)[:2] == ["dask", "worker"]}
    assert set(replicas) | set(schedulers) | set(workers) == set(services)
    assert _dockerfile_cmd()[:2] == ["surfplan", "serve"]

    # each kind is one row of the README's table, with its count
    what, count = _row(readme_table, set(replicas))
    assert "surfplan serve" in what and "SURFPLAN_DASK_SCHEDULER" in what
    assert count == sum(_count(s) for s in replicas.values()) == 2
    what, count = _row(readme_table, set(schedulers))
    assert "dask scheduler" in what
    assert count == sum(_count(s) for s in schedulers.values()) == 1
    what, count = _row(readme_table, set(workers))
    assert "dask worker" in what and "--preload service.cluster.worker" in what
    assert count == sum(_count(s) for s in workers.values()) == 2

    # every replica and worker speaks to the one scheduler, at the port it listens on
    ((scheduler_name, scheduler),) = schedulers.items()
    cmd = _command(scheduler)
    address = f"tcp://{scheduler_name}:{cmd[cmd.index('--port') + 1]}"
    assert address in _row(readme_table, set(replicas))[0]
    for service in replicas.values():
        assert _env(service)["SURFPLAN_DASK_SCHEDULER"] == address
        assert scheduler_name in service.get("depends_on", {})
    for service in workers.values():
        cmd = _command(service)
        assert cmd[2] == address
        assert cmd[cmd.index("--preload") + 1] == "service.cluster.worker"
        assert scheduler_name in service.get("depends_on", {})


def test_one_shared_volume_holds_the_store(compose: dict[str, Any],
                                           readme_table: list[tuple[set[str], str, int]]
                                           ) -> None:
    (volume,) = compose["volumes"]
    what, count = _row(readme_table, {volume})
    assert count == 1 and "every replica" in what and "worker" in what
    cmd = _dockerfile_cmd()
    data_dir = cmd[cmd.index("--data-dir") + 1]
    assert f"`{data_dir}`" in what
    for name, service in compose["services"].items():
        if _command(service)[:2] == ["dask", "scheduler"]:
            continue  # the scheduler never reads maps
        mounts = [str(v).split(":") for v in service["volumes"]]
        assert [m[:2] for m in mounts] == [[volume, data_dir]], name
        if _command(service):  # a worker: read-only, at the replicas' path
            assert mounts[0][2:] == ["ro"]
        else:
            assert mounts[0][2:] in ([], ["rw"])
        assert _env(service).get("SURFPLAN_DATA_DIR", data_dir) == data_dir


def test_the_compose_settings_are_valid_settings(compose: dict[str, Any], tmp_path: Path
                                                 ) -> None:
    for service in compose["services"].values():
        env = {k.removeprefix("SURFPLAN_").lower(): v for k, v in _env(service).items()
               if k.startswith("SURFPLAN_")}
        env["data_dir"] = str(tmp_path)
        Settings(**env)  # type: ignore[arg-type]


def test_the_worker_preload_is_a_dask_preload() -> None:
    import service.cluster.worker

    assert callable(service.cluster.worker.dask_setup)
