"""Injected dependencies: ``Annotated[..., Depends(...)]`` aliases for the routes.

Each app keeps its collaborators in ``app.state`` (built by
:func:`service.api.app.create_app`); these accessors hand them to the routes.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from service.jobs.registry import JobRegistry
from service.compute.kernels import KernelGate
from service.core.metrics import Metrics
from service.core.settings import Settings
from service.compute.solvers import SolverCache
from service.store.maps import MapStore
from service.compute.workers import WorkerPool

__all__ = ["JobsDep", "KernelsDep", "MetricsDep", "PoolDep", "SettingsDep", "SolversDep",
           "StoreDep"]


def get_settings(request: Request) -> Settings:
    """The app's settings."""
    settings: Settings = request.app.state.settings
    return settings


def get_store(request: Request) -> MapStore:
    """The app's map store."""
    store: MapStore = request.app.state.store
    return store


def get_solvers(request: Request) -> SolverCache:
    """The app's solver cache."""
    solvers: SolverCache = request.app.state.solvers
    return solvers


def get_pool(request: Request) -> WorkerPool:
    """The app's worker pool."""
    pool: WorkerPool = request.app.state.pool
    return pool


def get_jobs(request: Request) -> JobRegistry:
    """The app's job registry."""
    jobs: JobRegistry = request.app.state.jobs
    return jobs
def get_kernels(request: Request) -> KernelGate:
    """The app's path-kernel readiness gate."""
    kernels: KernelGate = request.app.state.kernels
    return kernels


def get_metrics(request: Request) -> Metrics:
    """The app's metrics."""
    metrics: Metrics = request.app.state.metrics
    return metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[MapStore, Depends(get_store)]
SolversDep = Annotated[SolverCache, Depends(get_solvers)]
PoolDep = Annotated[WorkerPool, Depends(get_pool)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
JobsDep = Annotated[JobRegistry, Depends(get_jobs)]
KernelsDep = Annotated[KernelGate, Depends(get_kernels)]
