"""The HTTP layer: the only package that imports FastAPI or Starlette."""

__all__: list[str] = []
