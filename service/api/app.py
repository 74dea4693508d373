"""The ASGI application.

``create_app(settings)`` builds an app with its own store, solver cache, worker pool
and metrics registry; ``app`` (served as ``service.app:app``) is one built from the
environment on first access (importing this module has no side effect).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi_offline import FastAPIOffline

from planner.parallel import usable_cpus
from service.api.errors import install_error_handlers
from service.api.middleware import GuardMiddleware, HeaderMiddleware, ObserveMiddleware
from service.api.openapi import contract_document, operation_id
from service.api.routes import (
    jobs_router,
    maps_router,
    ops_router,
    paths_router,
    pictures_router,
    plan_router,
    viewer_router,
)
from service.api.routes.maps import IMPORT_PATH
from service.cluster.client import connect
from service.compute.kernels import KernelGate
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.container import Services
from service.core.metrics import Metrics
from service.core.settings import Settings
from service.jobs.registry import JobRegistry
from service.jobs.store import open_job_store
from service.store.maps import MapStore
from service.usecases.pictures import HillshadeCache

__all__ = ["app", "create_app"]

log = logging.getLogger("surfplan.app")

_DESCRIPTION = """\
Surface-optimal paths and fleet plans on terrain meshes.

Upload a terrain to `/v1/maps` (a heightmap, scattered points or a triangle mesh, with
obstacle polygons and an optional slope limit) or a terrain file to `/v1/maps/import`
(GeoTIFF, PLY/OBJ/STL, LAS/LAZ), then ask for a path (`/route`), a
distance matrix (`/matrix`) or a fleet plan (`/v1/plan`).  Coordinates are in the map's
own metric frame; a request point is `[x, y]` or `[x, y, z]` (z ignored), an answer
point is `[x, y, z]` on the surface.

Every error is `{"code", "message", "detail"}`.  A `/v1` write must be sent as
`Content-Type: application/json` (the file import: `multipart/form-data`; anything
else: 422 `InvalidInput`).  A plan
`time_limit_ms` above the configured maximum is refused with 413 `TooBig`.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service app; ``settings`` default to the environment (``SURFPLAN_*``).

    With ``dask_scheduler`` set it connects to that scheduler first and raises
    :class:`service.core.errors.ClusterUnavailable` when it cannot be reached.
    """
    settings = settings or Settings()
    cluster = connect(settings.dask_scheduler, settings.data_dir,
                      min_cells=settings.dask_min_cells,
                      connect_timeout_s=settings.dask_connect_timeout_s)
    metrics = Metrics()
    store = MapStore(settings.data_dir, on_corrupt=lambda _id: metrics.corrupt.inc())
    store.open()
    solvers = SolverCache(store, settings.solver_cache_size, metrics,
                          max_bytes=settings.solver_cache_bytes, cluster=cluster)
    kernels = KernelGate()
    pool = WorkerPool(settings.workers, settings.queue_size,
                      retry_after_s=settings.retry_after_s,
                      on_reject=metrics.rejected.inc, on_timeout=metrics.timeouts.inc,
                      kernels=kernels,
                      plan_helpers=min(settings.plan_workers, usable_cpus()) - 1)
    job_store = open_job_store(settings.data_dir, settings.database_url,
                               max_attempts=settings.job_attempts)
    jobs = JobRegistry(job_store, store, solvers, pool, settings)
    metrics.bind(maps=store.count, cached_solvers=lambda: len(solvers),
                 cached_bytes=lambda: solvers.nbytes, in_flight=lambda: pool.in_flight)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        pool.start()
        # the path kernels compile (first start) or load in the background: the server
        # answers /healthz at once, /readyz once they are ready
        kernels.start()
        # the maps used last before a restart are ready before their first request
        solvers.prefetch(settings.solver_prefetch, after=kernels.wait_blocking)
        log.info("surfplan serving", extra={"data_dir": str(settings.data_dir),
                                            "workers": settings.workers,
                                            "kernels_ready": kernels.ready})
        # this replica's runner claims and runs the queued jobs of every replica
        jobs.start()
        yield
        # running jobs finish within the grace (from SIGTERM on); the rest are handed back
        await jobs.stop()
        job_store.close()
        pool.shutdown()
        solvers.close()
        if cluster is not None:
            cluster.close()

    # /docs and /redoc load Swagger UI, ReDoc and the favicon from the pinned
    # fastapi-offline package, served under /static-offline-docs: no CDN, so the docs
    # work on a site network without internet.  No online validator badge either.
    api = FastAPIOffline(title="Surfplan", version="0.1.0", description=_DESCRIPTION,
                         lifespan=lifespan, swagger_ui_parameters={"validatorUrl": None},
                         generate_unique_id_function=operation_id)
    api.state.services = Services(settings=settings, store=store, solvers=solvers, pool=pool,
                                  jobs=jobs, kernels=kernels, metrics=metrics,
                                  hillshades=HillshadeCache(store, solvers=solvers),
                                  cluster=cluster)

    # the API key is enforced by GuardMiddleware before the body is read, and declared
    # in the document as a security scheme (the docs page's Authorize button)
    for router in (maps_router, paths_router, plan_router, jobs_router, pictures_router):
        api.include_router(router)
    api.include_router(ops_router)
    api.include_router(viewer_router)
    install_error_handlers(api)

    api.add_middleware(GuardMiddleware, router=api.router, max_body_bytes=settings.max_body_bytes,
                       api_key=settings.api_key, form_paths=frozenset({IMPORT_PATH}),
                       max_plan_body_bytes=settings.max_plan_body_bytes,
                       map_paths=frozenset({"/v1/maps", IMPORT_PATH}))
    if settings.cors_origins:
        api.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Content-Type", "X-API-Key"])
    api.add_middleware(ObserveMiddleware, metrics=metrics, router=api.router)
    # ReDoc's bundle shows its maker's logo from their CDN: the docs pages' policy keeps
    # every image on the service, so the browser never sends that request
    api.add_middleware(HeaderMiddleware, paths=("/docs", "/redoc"),
                       headers={"content-security-policy": "img-src 'self' data: blob:"})
    _declare_raw_bodies(api, api_key_required=bool(settings.api_key))
    return api


def _declare_raw_bodies(api: FastAPI, *, api_key_required: bool) -> None:
    """Serve the finished contract document (:func:`service.api.openapi.contract_document`)."""

    def openapi() -> dict[str, Any]:
        if api.openapi_schema is None:
            schema = get_openapi(title=api.title, version=api.version,
                                 description=api.description, routes=api.routes)
            api.openapi_schema = contract_document(schema, api_key_required=api_key_required)
        return api.openapi_schema

    api.openapi = openapi  # type: ignore[method-assign]


def __getattr__(name: str) -> Any:
    if name == "app":
        global app
        app = create_app()
        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


app: FastAPI
