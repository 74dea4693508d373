"""Pure ASGI middleware: the request guard and the observer.

:class:`GuardMiddleware` runs before any body byte is read: it checks the API key on
``/v1``, refuses a declared ``Content-Length`` above the limit, requires a JSON
``Content-Type`` on ``/v1`` writes (``multipart/form-data`` on the file import), and
counts the streamed body so a chunked or lying upload stops at the limit too.
:class:`ObserveMiddleware` records metrics and writes one JSON log line per request.
"""

from __future__ import annotations

import hmac
import logging
import re
import time
from email.message import Message as EmailMessage

from starlette.datastructures import Headers
from starlette.routing import Match, Router
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.errors import BodyTooLarge, error_response
from service.core.metrics import Metrics

__all__ = ["GuardMiddleware", "HeaderMiddleware", "ObserveMiddleware"]

access_log = logging.getLogger("surfplan.request")

_WRITE_METHODS = frozenset({"POST", "PUT", "PATCH"})
_CONVERTOR = re.compile(r"\{(\w+):\w+\}")


def _is_api(path: str) -> bool:
    return path == "/v1" or path.startswith("/v1/")


def _media_type(content_type: str) -> tuple[str, str]:
    message = EmailMessage()
    message["content-type"] = content_type
    return message.get_content_maintype(), message.get_content_subtype()


def _is_json(content_type: str) -> bool:
    main, subtype = _media_type(content_type)
    return main == "application" and (subtype == "json" or subtype.endswith("+json"))


def _is_form(content_type: str) -> bool:
    return _media_type(content_type) == ("multipart", "form-data")


class GuardMiddleware:
    """API key, body size and content type checks (see the module docstring)."""

    def __init__(self, app: ASGIApp, *, router: Router, max_body_bytes: int,
                 api_key: str | None, form_paths: frozenset[str] = frozenset(),
                 max_plan_body_bytes: int | None = None,
                 map_paths: frozenset[str] = frozenset()) -> None:
        self.app = app
        self.form_paths = form_paths  # writes that take multipart/form-data instead
        self.router = router
        self.max_body_bytes = max_body_bytes
        # map uploads may be large; every other body (route, matrix, plan, jobs) has the
        # smaller limit
        self.map_paths = map_paths
        self.max_plan_body_bytes = min(max_plan_body_bytes or max_body_bytes, max_body_bytes)
        self._key = api_key.encode() if api_key else None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        path = scope["path"]
        if self._key is not None and _is_api(path):
            given = headers.get("x-api-key")
            if given is None or not hmac.compare_digest(given.encode("latin-1"), self._key):
                await error_response("Unauthorized",
                                     "missing or wrong X-API-Key header")(scope, receive, send)
                return
        limit = self.max_body_bytes if path in self.map_paths else self.max_plan_body_bytes
        declared = headers.get("content-length")
        if declared is not None:
            try:
                length = int(declared)
            except ValueError:
                await error_response("InvalidInput", "Content-Length is not a number",
                                     {"content_length": declared})(scope, receive, send)
                return
            if length > limit:
                await error_response(
                    "TooBig", f"request body of {length} bytes exceeds the limit of "
                    f"{limit} bytes", {"limit_bytes": limit},
                )(scope, receive, send)
                return
        if (scope["method"] in _WRITE_METHODS and _is_api(path)
                and match_route(self.router, scope)[1]):
            content_type = headers.get("content-type")
            form = path in self.form_paths
            accepted = _is_form if form else _is_json
            if content_type is None or not accepted(content_type):
                wanted = "multipart/form-data" if form else "application/json"
                await error_response(
                    "InvalidInput", f"Content-Type must be {wanted}",
                    {"content_type": content_type},
                )(scope, receive, send)
                return
        await self.app(scope, self._counting(receive, limit), send)

    def _counting(self, receive: Receive, limit: int) -> Receive:
        total = 0

        async def counted() -> Message:
            nonlocal total
            message = await receive()
            if message["type"] == "http.request":
                total += len(message.get("body", b""))
                if total > limit:
                    raise BodyTooLarge(limit)
            return message

        return counted


class ObserveMiddleware:
    """Request counter and latency histogram by route template, and one log line each."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics, router: Router) -> None:
        self.app = app
        self.metrics = metrics
        self.router = router

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        except BaseException:
            status = 500
            raise
        finally:
            elapsed = time.perf_counter() - started
            route = self._template(scope)
            method = scope["method"]
            self.metrics.requests.labels(method, route, str(status)).inc()
            self.metrics.latency.labels(method, route).observe(elapsed)
            access_log.info("request", extra={
                "method": method, "path": route, "status": status,
                "duration_ms": round(elapsed * 1000.0, 3),
            })

    def _template(self, scope: Scope) -> str:
        path = getattr(scope.get("route"), "path", None)
        path = path if isinstance(path, str) else match_route(self.router, scope)[0]
        return _CONVERTOR.sub(r"{\1}", path)  # as documented: /v1/maps/{map_id}


def match_route(router: Router, scope: Scope) -> tuple[str, bool]:
    """``(path template, whether method and path match)``; ``<unmatched>`` for no route."""
    partial = None
    for candidate in router.routes:
        match, _ = candidate.matches(scope)
        if match == Match.FULL:
            return str(getattr(candidate, "path", "<unmatched>")), True
        if match == Match.PARTIAL and partial is None:
            partial = str(getattr(candidate, "path", "<unmatched>"))
    return partial or "<unmatched>", False


class HeaderMiddleware:
    """Add response headers to the answers of some paths (pure ASGI: bodies stream)."""

    def __init__(self, app: ASGIApp, *, paths: tuple[str, ...], headers: dict[str, str]) -> None:
        self.app = app
        self.paths = paths
        self.headers = [(k.lower().encode(), v.encode()) for k, v in headers.items()]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path") not in self.paths:
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *self.headers]}
            await send(message)

        await self.app(scope, receive, with_headers)
