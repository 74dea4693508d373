"""Error envelope and the one place where errors become HTTP answers.

Every error answer is ``{"code", "message", "detail"}``.  Domain errors carry their
contract code (:class:`planner.errors.PlannerError` and :class:`ServiceError` alike);
:data:`STATUS_BY_CODE` turns a code into a status.  FastAPI's validation errors,
routing errors (404/405) and uncaught exceptions are translated here too.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from planner.errors import PlannerError

__all__ = [
    "RETRY_AFTER_S",
    "STATUS_BY_CODE",
    "BodyTooLarge",
    "ClusterUnavailable",
    "JobNotFound",
    "MapNotFound",
    "ServiceError",
    "StoreUnavailable",
    "Timeout",
    "TooBig",
    "Unauthorized",
    "allowed_methods",
    "error_body",
    "error_response",
    "install_error_handlers",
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
_CODE_BY_STATUS = {400: "InvalidInput", 401: "Unauthorized", 404: "NotFound",
                   405: "MethodNotAllowed", 413: "TooBig", 415: "InvalidInput",
                   422: "InvalidInput", 503: "Timeout"}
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


class BodyTooLarge(StarletteHTTPException):
    """Raised from the body-counting ``receive`` when the streamed body passes the limit.

    It is an ``HTTPException`` because FastAPI re-raises those unchanged from body
    reading (any other exception there becomes a generic 400).
    """

    def __init__(self, limit: int) -> None:
        super().__init__(status_code=413, detail=f"request body exceeds {limit} bytes")
        self.limit = limit


RETRY_AFTER_S = 2
"""``Retry-After`` of a 503 whose cause names no other (every 503 carries one)."""


def error_response(code: str, message: str, detail: Any = None, *, status: int | None = None,
                   headers: Mapping[str, str] | None = None) -> JSONResponse:
    """Build the envelope answer for ``code`` (status from :data:`STATUS_BY_CODE`)."""
    status = status or STATUS_BY_CODE.get(code, 500)
    headers = dict(headers or {})
    if status == 503 and not any(k.lower() == "retry-after" for k in headers):
        headers["Retry-After"] = str(RETRY_AFTER_S)
    return JSONResponse({"code": code, "message": message, "detail": detail},
                        status_code=status, headers=headers)


def error_body(exc: Exception) -> tuple[int, dict[str, Any]]:
    """``(status, envelope)`` that the handlers answer for ``exc`` (a job's ``error``)."""
    if isinstance(exc, PlannerError | ServiceError):
        status = STATUS_BY_CODE.get(exc.code, 422 if isinstance(exc, PlannerError) else 500)
        return status, {"code": exc.code, "message": exc.message,
                        "detail": _jsonable(exc.detail)}
    if isinstance(exc, RequestValidationError):
        code, message, items = _validation(exc)
        return 422, {"code": code, "message": message, "detail": items}
    log.error("unhandled error in a job", exc_info=exc)
    return 500, {"code": "InternalError", "message": "internal error; the incident was logged",
                 "detail": None}


def _domain_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, PlannerError | ServiceError)
    status, body = error_body(exc)
    headers = exc.headers if isinstance(exc, ServiceError) else None
    if status >= 500:
        log.warning("%s: %s", exc.code, exc.message)
    return error_response(body["code"], body["message"], body["detail"], status=status,
                          headers=headers)


def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    code, message, items = _validation(exc)
    return error_response(code, message, items, status=422)


def _validation(exc: RequestValidationError) -> tuple[str, str, list[dict[str, Any]]]:
    errors = exc.errors()
    items = [_validation_item(e) for e in errors[:_MAX_VALIDATION_ITEMS]]
    first = items[0] if items else {"loc": [], "msg": "invalid request"}
    where = ".".join(str(p) for p in first["loc"])
    message = f"{where}: {first['msg']}" if where else str(first["msg"])
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more)"
    return "InvalidInput", message, items


def _validation_item(error: Mapping[str, Any]) -> dict[str, Any]:
    item: dict[str, Any] = {"loc": [p for p in error.get("loc", ())],
                            "msg": str(error.get("msg", "")), "type": error.get("type")}
    ctx = error.get("ctx")
    if isinstance(ctx, Mapping) and "error" in ctx and str(ctx["error"]) not in item["msg"]:
        item["msg"] = f"{item['msg']}: {ctx['error']}"
    return item


def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    status = exc.status_code
    headers = dict(exc.headers or {})
    detail: Any = {"limit_bytes": exc.limit} if isinstance(exc, BodyTooLarge) else None
    if status == 404:
        message = f"no such endpoint: {request.method} {request.url.path}"
    elif status == 405:
        allowed = allowed_methods(request.app.router.routes, request.scope)
        headers["Allow"] = ", ".join(allowed)
        message = (f"method {request.method} is not allowed on {request.url.path}; "
                   f"allowed: {', '.join(allowed)}")
        detail = {"allowed": allowed}
    elif status in (400, 415):
        # a body that cannot be read (bytes that are not UTF-8, a broken multipart body)
        # is invalid input like any other: 422, as the document says
        status = 422
        message = f"the request body cannot be read: {exc.detail}"
    else:
        message = str(exc.detail)
    code = _CODE_BY_STATUS.get(status, "InvalidInput" if 400 <= status < 500 else "InternalError")
    return error_response(code, message, detail, status=status, headers=headers)


def allowed_methods(routes: Sequence[Any], scope: Mapping[str, Any]) -> list[str]:
    """Every method some route takes at the scope's path (``Allow`` of a 405).

    Asked of the routes themselves, one method at a time, so an included router's
    routes count as well as the app's own.
    """
    return [method for method in _METHODS
            if any(route.matches({**scope, "method": method})[0] == Match.FULL
                   for route in routes)]


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return error_response("InternalError", "internal error; the incident was logged", None,
                          status=500)


def _jsonable(value: Any) -> Any:
    """Make ``detail`` JSON-safe (numpy scalars, tuples, sets)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, Sequence | set | frozenset):
        return [_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return _jsonable(tolist())
    return str(value)


def install_error_handlers(app: FastAPI) -> None:
    """Register the translation of every error kind on ``app``."""
    app.add_exception_handler(PlannerError, _domain_error)
    app.add_exception_handler(ServiceError, _domain_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)
