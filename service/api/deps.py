"""Injected dependencies: ``Annotated[..., Depends(...)]`` aliases for the routes.

Each app keeps its services in one :class:`service.container.Services`, at
``app.state.services`` (built by :func:`service.api.app.create_app`);
:func:`get_services` hands it to the routes, and each alias reads one of its parts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Annotated, Any

from fastapi import Depends, Request

from service.compute.kernels import KernelGate
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.container import Services
from service.core.metrics import Metrics
from service.core.settings import Settings
from service.jobs.registry import JobRegistry
from service.store.maps import MapStore
from service.usecases.pictures import HillshadeCache

__all__ = ["HillshadesDep", "JobsDep", "KernelsDep", "MetricsDep", "PoolDep", "ServicesDep",
           "SettingsDep", "SolversDep", "StoreDep", "get_services"]


def get_services(request: Request) -> Services:
    """The services of the app serving ``request``."""
    services: Services = request.app.state.services
    return services


def _part(name: str) -> Callable[[Request], Any]:
    """A dependency answering the ``name`` part of the app's :class:`Services`."""
    if name not in {f.name for f in fields(Services)}:
        raise AttributeError(f"Services has no part {name!r}")

    def part(request: Request) -> Any:
        return getattr(get_services(request), name)

    part.__name__ = f"get_{name}"
    return part


ServicesDep = Annotated[Services, Depends(get_services)]
SettingsDep = Annotated[Settings, Depends(_part("settings"))]
StoreDep = Annotated[MapStore, Depends(_part("store"))]
SolversDep = Annotated[SolverCache, Depends(_part("solvers"))]
PoolDep = Annotated[WorkerPool, Depends(_part("pool"))]
MetricsDep = Annotated[Metrics, Depends(_part("metrics"))]
JobsDep = Annotated[JobRegistry, Depends(_part("jobs"))]
KernelsDep = Annotated[KernelGate, Depends(_part("kernels"))]
HillshadesDep = Annotated[HillshadeCache, Depends(_part("hillshades"))]
