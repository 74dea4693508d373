"""JSON request bodies parsed off the event loop, and counted before any model is built.

FastAPI parses a JSON body with the standard library on the event loop, then builds the
request model there too: a 14 MB plan (250,000 targets, far above the limit) held the
loop for seconds, ``/healthz`` with it.  :func:`offloaded_route` makes a route class
whose handler instead

1. reads the body (the guard middleware has already bounded its size),
2. parses it with orjson in a worker thread (``RecursionError`` cannot happen: orjson
   refuses nesting deeper than 1024 with a decode error, answered 422),
3. runs the route's *precheck* on the parsed JSON in the same thread: the counting
   limits (robots, targets, matrix cells) answer 413 ``TooBig`` before a model of
   250,000 targets is built,

and hands the parsed value to FastAPI, which validates it into the route's model: by
then its size is within the limits, so that takes milliseconds.

A JSON parser holds the GIL while it builds objects, so a thread alone does not keep
the event loop free: parsing 14 MB takes orjson a few hundred milliseconds on a busy
machine.  A body larger than ``GATE_BYTES`` is therefore first parsed and prechecked
in a separate process (the *gate*, started on first use): only a body within the
counting limits is parsed here, and such a body is small.
"""

from __future__ import annotations

import asyncio
import atexit
import multiprocessing
import threading
from collections.abc import Callable, Coroutine
from concurrent.futures import ProcessPoolExecutor
from email.message import Message
from typing import Any

import orjson
from fastapi import Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute

from service.core.errors import TooBig
from service.core.settings import Settings

__all__ = ["GATE_BYTES", "ParsedRequest", "Precheck", "check_job_counts",
           "check_matrix_counts", "check_plan_counts", "gate_check", "offloaded_route",
           "parse_json"]

Precheck = Callable[[Any, Settings], None]
"""Raise :class:`TooBig` when parsed JSON is above a counting limit (or do nothing)."""


GATE_BYTES = 1024 * 1024
"""Bodies larger than this are prechecked in the gate process first."""


def parse_json(body: bytes) -> Any:
    """Parse ``body`` with orjson; a malformed or too deeply nested body raises
    :class:`RequestValidationError` (422 ``InvalidInput``)."""
    try:
        return orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise RequestValidationError([{
            "type": "json_invalid", "loc": ("body", exc.pos), "msg": f"Invalid JSON: {exc.msg}",
            "input": {}, "ctx": {"error": exc.msg}}]) from None


def _count(value: Any, key: str) -> int:
    items = value.get(key) if isinstance(value, dict) else None
    return len(items) if isinstance(items, list) else 0


def _refuse(what: str, got: int, limit: int) -> None:
    if got > limit:
        raise TooBig(f"{what.removeprefix('max_').replace('_', ' ')}: {got} is above the "
                     f"limit {limit}", {"limit": what, "max": limit, "got": got})


def check_plan_counts(value: Any, settings: Settings) -> None:
    """The plan limits (robots; targets plus both ends of each shipment) on raw JSON."""
    _refuse("max_plan_robots", _count(value, "robots"), settings.max_plan_robots)
    stops = _count(value, "targets") + 2 * _count(value, "shipments")
    _refuse("max_plan_targets", stops, settings.max_plan_targets)


def check_matrix_counts(value: Any, settings: Settings) -> None:
    """The matrix cell limit on raw JSON."""
    rows = _count(value, "sources")
    cols = _count(value, "destinations") if isinstance(value, dict) and isinstance(
        value.get("destinations"), list) else rows
    if rows * cols > settings.max_matrix_cells:
        raise TooBig(f"the matrix has {rows}x{cols} = {rows * cols} cells; the limit is "
                     f"{settings.max_matrix_cells}", {"limit": "max_matrix_cells",
                                                     "max": settings.max_matrix_cells,
                                                     "got": rows * cols})


def check_job_counts(value: Any, settings: Settings) -> None:
    """A job body's inner request, by its ``kind``."""
    if not isinstance(value, dict):
        return
    kind, inner = value.get("kind"), value.get("request")
    if kind == "plan":
        check_plan_counts(inner, settings)
    elif kind == "matrix":
        check_matrix_counts(inner, settings)


def _is_json(content_type: str | None) -> bool:
    if not content_type:
        return False
    message = Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json"))


def _read_off_loop(precheck: Precheck | None) -> Callable[[bytes, Settings], Any]:
    def read(body: bytes, settings: Settings) -> Any:
        value = parse_json(body)
        if precheck is not None:
            precheck(value, settings)
        return value

    return read


def gate_check(body: bytes, precheck: Precheck | None,
               settings: Settings) -> tuple[str, Any, Any] | None:
    """In the gate process: parse and precheck ``body``.  None when it passes, else
    ``("TooBig", message, detail)`` or ``("InvalidInput", errors, None)`` (plain data:
    it crosses the process boundary)."""
    try:
        value = parse_json(body)
        if precheck is not None:
            precheck(value, settings)
    except TooBig as exc:
        return "TooBig", exc.message, exc.detail
    except RequestValidationError as exc:
        return "InvalidInput", list(exc.errors()), None
    return None


_gate: ProcessPoolExecutor | None = None
_gate_lock = threading.Lock()


def _gate_pool() -> ProcessPoolExecutor:
    global _gate
    with _gate_lock:
        if _gate is None:
            _gate = ProcessPoolExecutor(max_workers=1,
                                        mp_context=multiprocessing.get_context("spawn"))
            atexit.register(_gate.shutdown, wait=False, cancel_futures=True)
        return _gate


async def _through_gate(body: bytes, precheck: Precheck | None, settings: Settings) -> None:
    global _gate
    try:
        refused = await asyncio.get_running_loop().run_in_executor(
            _gate_pool(), gate_check, body, precheck, settings)
    except Exception:
        # the gate process died (killed, out of memory): a fresh one next time; this
        # body is parsed here as any other
        with _gate_lock:
            broken, _gate = _gate, None
        if broken is not None:
            broken.shutdown(wait=False, cancel_futures=True)
        return
    if refused is not None:
        code, message, detail = refused
        if code == "TooBig":
            raise TooBig(message, detail)
        raise RequestValidationError(message)


class ParsedRequest(Request):
    """A request whose body was read and parsed already: FastAPI reads both from here."""

    def __init__(self, request: Request, body: bytes, value: Any) -> None:
        super().__init__(request.scope, request.receive)
        self.raw_body = body
        self.parsed = value

    async def body(self) -> bytes:
        return self.raw_body

    async def json(self) -> Any:
        return self.parsed


def offloaded_route(precheck: Precheck | None = None) -> type[APIRoute]:
    """A route class (``APIRouter(route_class=...)``) whose JSON bodies are parsed and
    prechecked in a worker thread (see the module docstring)."""
    read = _read_off_loop(precheck)

    class OffloadedRoute(APIRoute):
        def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
            handler = super().get_route_handler()

            async def offloaded(request: Request) -> Response:
                if request.method in ("POST", "PUT", "PATCH") and _is_json(
                        request.headers.get("content-type")):
                    body = await request.body()
                    if body:
                        settings: Settings = request.app.state.services.settings
                        if len(body) > GATE_BYTES:
                            await _through_gate(body, precheck, settings)
                        value = await asyncio.to_thread(read, body, settings)
                        request = ParsedRequest(request, body, value)
                return await handler(request)

            return offloaded

    return OffloadedRoute
