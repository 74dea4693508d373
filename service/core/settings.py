"""The one settings class of the service (env prefix ``SURFPLAN_``).

Every limit and tunable lives here and is validated when the app is built, so a bad
value stops the start-up with a clear message instead of surfacing at the first request.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["Settings"]

MiB = 1024 * 1024


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


class Settings(BaseSettings):
    """Service configuration; each field can be set as ``SURFPLAN_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="SURFPLAN_", extra="forbid", validate_default=True)

    data_dir: Path = Field(default=Path("data"), description="Directory of the embedded map store.")
    host: str = Field(default="127.0.0.1", description="Interface `surfplan serve` binds.")
    port: int = Field(default=8000, ge=0, le=65535, description="Port `surfplan serve` binds.")
    log_level: str = Field(default="info", pattern=r"^(debug|info|warning|error|critical)$")

    max_body_bytes: int = Field(default=256 * MiB, gt=0,
                                description="Largest request body (a map upload's limit).")
    max_plan_body_bytes: int = Field(
        default=16 * MiB, gt=0,
        description="Largest body of route, matrix, plan and job requests (refused by its "
        "Content-Length, or as it streams in, before it is parsed).",
    )
    max_map_vertices: int = Field(
        default=4_000_000, gt=0, description="Largest map: terrain plus obstacle vertices."
    )
    max_grid_cells: int = Field(
        default=100_000_000, gt=0,
        description="Largest height grid (after `resolution`) an upload or a DEM file may "
        "mesh: above `max_map_vertices` cells it needs `max_error` or `resolution` to fit.",
    )
    max_matrix_cells: int = Field(default=250_000, gt=0, description="Largest /matrix answer.")
    max_plan_robots: int = Field(default=100, gt=0)
    max_plan_targets: int = Field(default=2_000, gt=0)
    max_time_limit_ms: int = Field(
        default=60_000,
        gt=0,
        description="Largest accepted plan `time_limit_ms`; above "
        "it the request is rejected with 413 TooBig.",
    )

    workers: int = Field(
        default_factory=_default_workers,
        gt=0,
        description="Threads computing meshes, routes, matrices and plans.",
    )
    plan_workers: int = Field(
        default=2,
        gt=0,
        description="Processes one plan's search may use while it is the only computation "
        "running: a second search from another start, the better plan kept (1: off).",
    )
    queue_size: int = Field(
        default=32,
        ge=0,
        description="Computations allowed to wait for a worker "
        "before new ones are refused with 503 Timeout.",
    )
    retry_after_s: int = Field(default=2, ge=0, description="`Retry-After` sent with a busy 503.")
    compute_timeout_s: float = Field(
        default=120.0,
        gt=0,
        description="Time bound of an upload, a route or a matrix (queueing "
        "included); for a plan it is added to `time_limit_ms` as the request's bound "
        "(a cold map's preparation may need it).",
    )
    job_retention_s: float = Field(
        default=900.0, ge=600.0,
        description="Seconds a finished job stays readable at /v1/jobs (at least 10 minutes).",
    )
    max_jobs: int = Field(
        default=1000, gt=0,
        description="Jobs kept at once (running and finished); beyond it a new job answers "
        "503 Timeout with Retry-After.",
    )
    database_url: str | None = Field(
        default=None, min_length=1, pattern=r"^postgres(ql)?://",
        description="PostgreSQL URL (`postgresql://user:password@host/db`) of the job store, "
        "for replicas on several hosts. Unset: SQLite in `data_dir` (`jobs.sqlite3`), "
        "shared by every replica serving that directory.",
    )
    job_attempts: int = Field(
        default=3, ge=1,
        description="Times a job may be started: a job stopped that often (its replica "
        "killed or stopped before it finished) fails with `Interrupted`.",
    )
    job_lease_s: float = Field(
        default=10.0, ge=0.5, le=3600.0,
        description="Lease of a running job, renewed every third of it by its replica: a "
        "job whose replica died is run again by another once its lease expired.",
    )
    job_slots: int | None = Field(
        default=None, ge=0,
        description="Jobs this replica runs at once (default: `workers`; 0: it runs none, "
        "but still accepts, answers and cancels jobs).",
    )
    shutdown_grace_s: float = Field(
        default=30.0, ge=0.0,
        description="On SIGTERM: how long running requests and jobs may take to finish; "
        "the jobs still running then are handed back (queued again) for another replica.",
    )
    solver_cache_size: int = Field(
        default=8, gt=0, description="Prepared map solvers kept in memory."
    )
    solver_cache_bytes: int = Field(
        default=8 * 2**30, gt=0,
        description="Memory the prepared solvers may hold together (the least recently "
        "used go first; the last one stays whatever its size).",
    )
    solver_prefetch: int = Field(
        default=2, ge=0,
        description="Maps whose prepared solvers are loaded in the background at start, "
        "the most recently used first (at most the cache's size), so the first requests "
        "after a restart find them ready; 0: none.",
    )

    dask_scheduler: str | None = Field(
        default=None, min_length=1,
        description="Address of a Dask distributed scheduler (`tcp://host:8786`): matrices "
        "of at least `dask_min_cells` cells, plans' included, are computed there; its "
        "workers read maps from the same `data_dir`. Unset: everything runs in this process.",
    )
    dask_min_cells: int = Field(
        default=2_500, gt=0,
        description="Smallest matrix (sources x destinations) sent to the Dask cluster.",
    )
    dask_connect_timeout_s: float = Field(
        default=10.0, gt=0,
        description="How long `surfplan serve` waits for the Dask scheduler at start-up "
        "(and a reconnection may take) before it gives up.",
    )

    api_key: str | None = Field(
        default=None, min_length=1, description="When set, every /v1 request needs `X-API-Key`."
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Allowed CORS origins, comma-separated or a JSON list; empty disables CORS.",
    )

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value
