"""The HTTP half of the errors: every error kind becomes the contract's envelope answer.

Domain errors (:class:`planner.errors.PlannerError`, :class:`service.core.errors.ServiceError`)
answer through :func:`service.core.errors.error_body`; FastAPI's validation errors,
routing errors (404/405) and uncaught exceptions are translated here.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from planner.errors import PlannerError
from service.core.errors import (
    CODE_BY_STATUS,
    STATUS_BY_CODE,
    ServiceError,
    error_body,
    validation_summary,
)

__all__ = ["RETRY_AFTER_S", "BodyTooLarge", "error_response", "install_error_handlers"]

RETRY_AFTER_S = 2
"""``Retry-After`` of a 503 that names no time of its own."""

log = logging.getLogger("surfplan.errors")


class BodyTooLarge(StarletteHTTPException):
    """Raised from the body-counting ``receive`` when the streamed body passes the limit.

    It is an ``HTTPException`` because FastAPI re-raises those unchanged from body
    reading (any other exception there becomes a generic 400).
    """

    def __init__(self, limit: int) -> None:
        super().__init__(status_code=413, detail=f"request body exceeds {limit} bytes")
        self.limit = limit


def error_response(code: str, message: str, detail: Any = None, *, status: int | None = None,
                   headers: Mapping[str, str] | None = None) -> JSONResponse:
    """Build the envelope answer for ``code`` (status from :data:`STATUS_BY_CODE`); a 503
    always says when to retry (``Retry-After``, default :data:`RETRY_AFTER_S`)."""
    status = status or STATUS_BY_CODE.get(code, 500)
    out = dict(headers or {})
    if status == 503 and not any(k.lower() == "retry-after" for k in out):
        out["Retry-After"] = str(RETRY_AFTER_S)
    return JSONResponse({"code": code, "message": message, "detail": detail},
                        status_code=status, headers=out)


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
    code = CODE_BY_STATUS.get(exc.status_code, "InvalidInput"
                               if 400 <= exc.status_code < 500 else "InternalError")
    if exc.status_code == 404:
        message = f"no such endpoint: {request.method} {request.url.path}"
    elif exc.status_code == 405:
        message = f"method {request.method} is not allowed on {request.url.path}"
    else:
        message = str(exc.detail)
    detail = {"limit_bytes": exc.limit} if isinstance(exc, BodyTooLarge) else None
    return error_response(code, message, detail, status=exc.status_code, headers=exc.headers)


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
