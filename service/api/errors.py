"""The HTTP half of the errors: every error kind becomes the contract's envelope answer.

Domain errors (:class:`planner.errors.PlannerError`, :class:`service.core.errors.ServiceError`)
answer through :func:`service.core.errors.error_body`; FastAPI's validation errors,
routing errors (404/405) and uncaught exceptions are translated here.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from planner.errors import PlannerError
from service.core.errors import (
    CODE_BY_STATUS,
    STATUS_BY_CODE,
    ServiceError,
    error_body,
    validation_summary,
)

__all__ = ["RETRY_AFTER_S", "BodyTooLarge", "allowed_methods", "error_response",
           "install_error_handlers"]

log = logging.getLogger("surfplan.errors")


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
    message, items = validation_summary(exc.errors())
    return error_response("InvalidInput", message, items, status=422)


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
    code = CODE_BY_STATUS.get(status, "InvalidInput" if 400 <= status < 500 else "InternalError")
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


def install_error_handlers(app: FastAPI) -> None:
    """Register the translation of every error kind on ``app``."""
    app.add_exception_handler(PlannerError, _domain_error)
    app.add_exception_handler(ServiceError, _domain_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)
