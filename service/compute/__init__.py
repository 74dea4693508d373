"""Computation: the worker pool, the path kernels' warm-up, progress and the solver cache."""

__all__: list[str] = []
