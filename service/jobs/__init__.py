"""Long work in the background: the job registry."""

__all__: list[str] = []
