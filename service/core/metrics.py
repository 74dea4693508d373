"""Prometheus metrics of one app, in the app's own registry.

Each app gets its own :class:`prometheus_client.CollectorRegistry`, so several apps
in one process (the tests) do not clash.
"""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

__all__ = ["Metrics"]

_LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
                    120.0)


class Metrics:
    """The service's collectors."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("surfplan_http_requests", "HTTP requests answered.",
                                ["method", "route", "status"], registry=r)
        self.latency = Histogram("surfplan_http_request_duration_seconds",
                                 "Wall time from request to answer.", ["method", "route"],
                                 buckets=_LATENCY_BUCKETS, registry=r)
        self.cache_hits = Counter("surfplan_solver_cache_hits",
                                  "Requests served by an already prepared solver.", registry=r)
        self.cache_misses = Counter("surfplan_solver_cache_misses",
                                    "Solvers prepared from the store.", registry=r)
        self.solver_build = Histogram("surfplan_solver_build_seconds",
                                      "Time to load a map and prepare its solver.",
                                      buckets=_LATENCY_BUCKETS, registry=r)
        self.corrupt = Counter("surfplan_store_corrupt_entries",
                               "Stored maps that failed their integrity check.", registry=r)
        self.rejected = Counter("surfplan_worker_rejections",
                                "Requests refused because the worker pool was full.",
                                registry=r)
        self.timeouts = Counter("surfplan_worker_timeouts",
                                "Computations that exceeded their time bound.", registry=r)
        self.cluster_matrices = Counter("surfplan_cluster_matrices",
                                        "Matrices computed on the Dask cluster.", registry=r)
        self.maps = Gauge("surfplan_maps", "Maps in the store.", registry=r)
        self.cached_solvers = Gauge("surfplan_solver_cache_entries",
                                    "Prepared solvers in memory.", registry=r)
        self.cached_bytes = Gauge("surfplan_solver_cache_bytes",
                                  "Memory of the prepared solvers' precomputation.", registry=r)
        self.in_flight = Gauge("surfplan_worker_in_flight",
                               "Computations running or waiting for a worker.", registry=r)

    def bind(self, *, maps: Callable[[], float], cached_solvers: Callable[[], float],
             cached_bytes: Callable[[], float], in_flight: Callable[[], float]) -> None:
        """Read the gauges from live objects at scrape time."""
        self.maps.set_function(maps)
        self.cached_solvers.set_function(cached_solvers)
        self.cached_bytes.set_function(cached_bytes)
        self.in_flight.set_function(in_flight)

    def render(self) -> bytes:
        """The registry in Prometheus text format."""
        return generate_latest(self.registry)
