"""OpenAPI fragments shared by the routes: the error answers each route can give."""

from __future__ import annotations

from typing import Any

from schemas.common import ErrorBody

__all__ = ["errors"]

_DESCRIPTIONS = {
    401: "`Unauthorized`: missing or wrong `X-API-Key` (only when an API key is configured).",
    404: "`MapNotFound`: unknown or invalid map id.",
    413: "`TooBig`: body, map, matrix or plan above the configured limits.",
    422: "`InvalidInput` (malformed JSON, wrong types, NaN/inf, bad geometry, duplicate ids, "
         "non-JSON Content-Type), `OutsideMap`, `InObstacle`, `Unreachable`.",
    503: "`Timeout`: the time bound passed, or the workers are saturated (`Retry-After`).",
}


def errors(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries documenting the envelope for ``statuses``."""
    return {s: {"model": ErrorBody, "description": _DESCRIPTIONS[s]} for s in statuses}
