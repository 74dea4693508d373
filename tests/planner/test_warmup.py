"""The kernels' warm-up covers every compiled kernel a request can reach.

A kernel left out would compile on its first call inside the server, holding the GIL
(and so ``/healthz``) for seconds; ``kernels_cached`` would also call the cache warm
while it is not.
"""

from __future__ import annotations

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import planner
from planner.warmup import KERNEL_MODULES, UNWARMED_MODULES, kernels_cached, warmup


def modules_with_kernels() -> set[str]:
    found = set()
    for info in pkgutil.walk_packages(planner.__path__, "planner."):
        module = importlib.import_module(info.name)
        if any(isinstance(v, CPUDispatcher) and v.__module__ == info.name
               for v in vars(module).values()):
            found.add(info.name)
    return found


def test_every_module_with_kernels_is_warmed_or_says_why_not() -> None:
    found = modules_with_kernels()
    assert {"planner.geodesic.exact", "planner.terrain.shade"} <= found  # the walk sees them
    assert found == set(KERNEL_MODULES) | set(UNWARMED_MODULES)
    assert not set(KERNEL_MODULES) & set(UNWARMED_MODULES)


def test_after_the_warmup_every_kernel_is_in_the_cache() -> None:
    warmup()
    assert kernels_cached()
