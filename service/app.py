"""The ASGI application.

``create_app(settings)`` builds an app with its own store, solver cache, worker pool
and metrics registry; ``service.app:app`` is one built from the environment on first
access (importing this module has no side effect).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.security import APIKeyHeader

from schemas.maps import MapCreate
from service.cluster import connect
from service.errors import install_error_handlers
from service.metrics import Metrics
from service.middleware import GuardMiddleware, ObserveMiddleware
from service.routes import maps_router, ops_router, paths_router, plan_router
from service.settings import Settings
from service.solvers import SolverCache
from service.store import MapStore
from service.workers import WorkerPool

__all__ = ["app", "create_app"]

log = logging.getLogger("surfplan.app")

_DESCRIPTION = """\
Surface-optimal paths and fleet plans on terrain meshes.

Upload a terrain to `/v1/maps` (a heightmap, scattered points or a triangle mesh, with
obstacle polygons and an optional slope limit), then ask for a path (`/route`), a
distance matrix (`/matrix`) or a fleet plan (`/v1/plan`).  Coordinates are in the map's
own metric frame; a request point is `[x, y]` or `[x, y, z]` (z ignored), an answer
point is `[x, y, z]` on the surface.

Every error is `{"code", "message", "detail"}`.  A `/v1` write must be sent as
`Content-Type: application/json` (anything else: 422 `InvalidInput`).  A plan
`time_limit_ms` above the configured maximum is refused with 413 `TooBig`.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service app; ``settings`` default to the environment (``SURFPLAN_*``).

    With ``dask_scheduler`` set it connects to that scheduler first and raises
    :class:`service.errors.ClusterUnavailable` when it cannot be reached.
    """
    settings = settings or Settings()
    cluster = connect(settings.dask_scheduler, settings.data_dir,
                      min_cells=settings.dask_min_cells,
                      connect_timeout_s=settings.dask_connect_timeout_s)
    metrics = Metrics()
    store = MapStore(settings.data_dir, on_corrupt=lambda _id: metrics.corrupt.inc())
    store.open()
    solvers = SolverCache(store, settings.solver_cache_size, metrics, cluster=cluster)
    pool = WorkerPool(settings.workers, settings.queue_size,
                      retry_after_s=settings.retry_after_s,
                      on_reject=metrics.rejected.inc, on_timeout=metrics.timeouts.inc)
    metrics.bind(maps=store.count, cached_solvers=lambda: len(solvers),
                 cached_bytes=lambda: solvers.nbytes, in_flight=lambda: pool.in_flight)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        pool.start()
        log.info("surfplan ready", extra={"data_dir": str(settings.data_dir),
                                          "workers": settings.workers})
        yield
        pool.shutdown()
        if cluster is not None:
            cluster.close()

    api = FastAPI(title="Surfplan", version="0.1.0", description=_DESCRIPTION,
                  lifespan=lifespan)
    api.state.settings = settings
    api.state.store = store
    api.state.solvers = solvers
    api.state.pool = pool
    api.state.metrics = metrics
    api.state.cluster = cluster

    v1_deps: list[Any] = []
    if settings.api_key:
        # Enforced by GuardMiddleware before the body is read; declared here so the
        # docs page shows the scheme and its Authorize button.
        from fastapi import Security

        v1_deps = [Security(APIKeyHeader(name="X-API-Key", auto_error=False))]
    for router in (maps_router, paths_router, plan_router):
        api.include_router(router, dependencies=v1_deps)
    api.include_router(ops_router)
    install_error_handlers(api)

    api.add_middleware(GuardMiddleware, router=api.router, max_body_bytes=settings.max_body_bytes,
                       api_key=settings.api_key)
    if settings.cors_origins:
        api.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Content-Type", "X-API-Key"])
    api.add_middleware(ObserveMiddleware, metrics=metrics, router=api.router)
    _declare_raw_bodies(api)
    return api


def _declare_raw_bodies(api: FastAPI) -> None:
    """Add :class:`MapCreate` (validated off the event loop, not by FastAPI) to OpenAPI."""

    def openapi() -> dict[str, Any]:
        if api.openapi_schema is None:
            schema = get_openapi(title=api.title, version=api.version,
                                 description=api.description, routes=api.routes)
            extra = MapCreate.model_json_schema(ref_template="#/components/schemas/{model}")
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            components.update(extra.pop("$defs", {}))
            components["MapCreate"] = extra
            api.openapi_schema = schema
        return api.openapi_schema

    api.openapi = openapi  # type: ignore[method-assign]


def __getattr__(name: str) -> Any:
    if name == "app":
        global app
        app = create_app()
        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


app: FastAPI
