"""The ``surfplan`` command line: ``serve`` and the client commands."""

from service.cli.main import main

__all__ = ["main"]
