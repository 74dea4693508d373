"""OpenAPI fragments shared by the routes: the error answers each route can give."""

from __future__ import annotations

from typing import Any

from schemas.common import ErrorBody

__all__ = ["errors"]

_DESCRIPTIONS: dict[int | str, str] = {
    401: "`Unauthorized`: missing or wrong `X-API-Key` (only when an API key is configured).",
    404: "`MapNotFound`: unknown or invalid map id.",
    "404-job": "`JobNotFound`: unknown job id, or finished longer ago than the retention time.",
    413: "`TooBig`: body, map, matrix or plan above the configured limits.",
    422: "`InvalidInput` (malformed JSON or body, wrong types, NaN/inf, bad geometry, "
         "duplicate ids, a wrong Content-Type), `OutsideMap`, `InObstacle`, `Unreachable`.",
    503: "`Timeout`: the time bound passed, or the workers are saturated; `StoreUnavailable`: "
         "the map store cannot be written; `ClusterUnavailable`: the configured Dask "
         "scheduler cannot be reached (always with `Retry-After`).",
}


def errors(*statuses: int | str) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries documenting the envelope for ``statuses`` (``"404-job"``:
    a 404 of the jobs)."""
    return {int(str(s).split("-")[0]): {"model": ErrorBody, "description": _DESCRIPTIONS[s]}
            for s in statuses}
