"""The app's services in one typed container.

:func:`service.api.app.create_app` builds one :class:`Services` per app and keeps it as
``app.state.services``; :mod:`service.api.deps` hands its parts to the routes.
"""

from __future__ import annotations

from dataclasses import dataclass

from service.cluster.client import Cluster
from service.compute.kernels import KernelGate
from service.compute.solvers import SolverCache
from service.compute.workers import WorkerPool
from service.core.metrics import Metrics
from service.core.settings import Settings
from service.jobs.registry import JobRegistry
from service.store.maps import MapStore
from service.usecases.pictures import HillshadeCache

__all__ = ["Services"]


@dataclass(frozen=True)
class Services:
    """Everything an app's routes use, built once by ``create_app``.

    Parameters
    ----------
    settings : Settings
    store : MapStore
        The map store on disk.
    solvers : SolverCache
        Prepared solvers per map and robot profile.
    pool : WorkerPool
        Where CPU-heavy work runs (never on the event loop).
    jobs : JobRegistry
        Long work in the background (``/v1/jobs``).
    kernels : KernelGate
        Whether the path kernels are compiled and loaded.
    metrics : Metrics
    hillshades : HillshadeCache
        The maps' hillshade pictures.
    cluster : Cluster or None
        The Dask cluster that large matrices go to (None: none configured).
    """

    settings: Settings
    store: MapStore
    solvers: SolverCache
    pool: WorkerPool
    jobs: JobRegistry
    kernels: KernelGate
    metrics: Metrics
    hillshades: HillshadeCache
    cluster: Cluster | None = None
