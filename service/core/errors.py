"""The service's domain errors and the error envelope, without the web framework.

Every error answer is ``{"code", "message", "detail"}``.  Domain errors carry their
contract code (:class:`planner.errors.PlannerError` and :class:`ServiceError` alike);
:data:`STATUS_BY_CODE` turns a code into a status and :func:`error_body` an error into
``(status, envelope)``.  A pydantic ``ValidationError`` becomes :class:`InvalidInput`
(:func:`invalid_input`); :mod:`service.api.errors` turns all of them into HTTP answers.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import ValidationError

from planner.errors import PlannerError

__all__ = [
    "CODE_BY_STATUS",
    "STATUS_BY_CODE",
    "ClusterUnavailable",
    "InvalidInput",
    "JobNotFound",
    "MapNotFound",
    "ServiceError",
    "StoreUnavailable",
    "Timeout",
    "TooBig",
    "Unauthorized",
    "error_body",
    "invalid_input",
    "jsonable",
    "validation_summary",
]

log = logging.getLogger("surfplan.errors")

STATUS_BY_CODE: dict[str, int] = {
    "InvalidInput": 422,
    "OutsideMap": 422,
    "InObstacle": 422,
    "Unreachable": 422,
    "Unauthorized": 401,
    "MapNotFound": 404,
    "JobNotFound": 404,
    "NotFound": 404,
    "MethodNotAllowed": 405,
    "TooBig": 413,
    "InternalError": 500,
    "Timeout": 503,
    "NotReady": 503,
    "StoreUnavailable": 503,
    "ClusterUnavailable": 503,
}
CODE_BY_STATUS = {400: "InvalidInput", 401: "Unauthorized", 404: "NotFound",
                  405: "MethodNotAllowed", 413: "TooBig", 415: "InvalidInput",
                  422: "InvalidInput", 503: "Timeout"}
"""The contract code of an HTTP status that the framework answers by itself."""
_MAX_VALIDATION_ITEMS = 20


class ServiceError(Exception):
    """An error of the service layer with a contract ``code``."""

    code = "InternalError"

    def __init__(self, message: str, detail: Any = None,
                 headers: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.detail = detail
        self.headers = dict(headers or {})

    def __reduce__(self) -> tuple[Any, ...]:
        # keep ``detail`` and ``headers`` when the error crosses a process boundary
        return (self.__class__, (self.message, self.detail, self.headers))


class InvalidInput(ServiceError):
    """The request does not match its schema; ``detail`` lists the failed fields."""

    code = "InvalidInput"


class MapNotFound(ServiceError):
    """No stored map has this id (or the stored entry failed its checksum)."""

    code = "MapNotFound"


class JobNotFound(ServiceError):
    """No job has this id (never submitted, or finished and forgotten)."""

    code = "JobNotFound"


class TooBig(ServiceError):
    """The request exceeds a configured limit."""

    code = "TooBig"


class Timeout(ServiceError):
    """The request could not finish within its time bound, or the workers are saturated."""

    code = "Timeout"


class Unauthorized(ServiceError):
    """Missing or wrong ``X-API-Key``."""

    code = "Unauthorized"


class StoreUnavailable(ServiceError):
    """The map store cannot be written (disk full, permissions)."""

    code = "StoreUnavailable"


class ClusterUnavailable(ServiceError):
    """The configured Dask scheduler cannot be reached (or lost the matrix's tasks)."""

    code = "ClusterUnavailable"


def error_body(exc: Exception) -> tuple[int, dict[str, Any]]:
    """``(status, envelope)`` that the handlers answer for ``exc`` (a job's ``error``)."""
    if isinstance(exc, PlannerError | ServiceError):
        status = STATUS_BY_CODE.get(exc.code, 422 if isinstance(exc, PlannerError) else 500)
        return status, {"code": exc.code, "message": exc.message,
                        "detail": jsonable(exc.detail)}
    log.error("unhandled error in a job", exc_info=exc)
    return 500, {"code": "InternalError", "message": "internal error; the incident was logged",
                 "detail": None}


def validation_summary(errors: Sequence[Mapping[str, Any]],
                       ) -> tuple[str, list[dict[str, Any]]]:
    """``(message, items)`` of the envelope for pydantic-style validation ``errors``.

    Parameters
    ----------
    errors : sequence of mapping
        Each with ``loc``, ``msg``, ``type`` and optionally ``ctx`` (as
        ``ValidationError.errors()`` gives them).

    Returns
    -------
    message : str
        The first failed field and its reason, and how many more failed.
    items : list of dict
        At most 20 ``{"loc", "msg", "type"}`` entries.
    """
    items = [_validation_item(e) for e in errors[:_MAX_VALIDATION_ITEMS]]
    first = items[0] if items else {"loc": [], "msg": "invalid request"}
    where = ".".join(str(p) for p in first["loc"])
    message = f"{where}: {first['msg']}" if where else str(first["msg"])
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more)"
    return message, items


def invalid_input(exc: ValidationError, loc: Sequence[str | int] = ()) -> InvalidInput:
    """The :class:`InvalidInput` for a pydantic ``exc``, each location under ``loc``.

    Parameters
    ----------
    exc : pydantic.ValidationError
    loc : sequence of str or int
        Where the validated value sits in the request (``("body",)``, ...).

    Returns
    -------
    InvalidInput
        Answered 422 with the same envelope as the framework's own validation errors.
    """
    errors = [{**err, "loc": (*loc, *err["loc"])}
              for err in exc.errors(include_url=False, include_input=False)]
    message, items = validation_summary(errors)
    return InvalidInput(message, items)


def _validation_item(error: Mapping[str, Any]) -> dict[str, Any]:
    item: dict[str, Any] = {"loc": [p for p in error.get("loc", ())],
                            "msg": str(error.get("msg", "")), "type": error.get("type")}
    ctx = error.get("ctx")
    if isinstance(ctx, Mapping) and "error" in ctx and str(ctx["error"]) not in item["msg"]:
        item["msg"] = f"{item['msg']}: {ctx['error']}"
    return item


def jsonable(value: Any) -> Any:
    """Make ``detail`` JSON-safe (numpy scalars, tuples, sets)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, Sequence | set | frozenset):
        return [jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return jsonable(tolist())
    return str(value)
