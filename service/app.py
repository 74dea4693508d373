"""The ASGI application's door: ``service.app:app`` and ``service.app:create_app(settings)``.

The app lives in :mod:`service.api.app`; ``app`` is built from the environment on first
access, as there (importing this module has no side effect).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from service.api.app import create_app

if TYPE_CHECKING:
    from service.api.app import app

__all__ = ["app", "create_app"]


def __getattr__(name: str) -> Any:
    if name == "app":
        from service.api import app as module

        return module.app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
