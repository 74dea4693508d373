"""The map store on disk: maps, prepared solver files and the framed-file helpers."""

__all__: list[str] = []
