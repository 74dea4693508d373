"""The Dask cluster: the client side that off-loads work and the workers' side."""

__all__: list[str] = []
