"""The use cases behind the endpoints: maps, terrain files, paths, plans and pictures."""

__all__: list[str] = []
