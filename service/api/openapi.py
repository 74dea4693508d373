"""The OpenAPI document as the contract a generated client is built from.

FastAPI writes the document from the routes; :func:`contract_document` finishes it so it
says what the server does: the two bodies parsed off the event loop (``MapCreate``,
``JobCreate``) as components, the ``X-API-Key`` security scheme on every ``/v1``
operation, ``Location`` on 202 and ``Retry-After`` on 503 answers, examples of the path
parameters, a schema for every non-JSON answer (PNG as binary), and no FastAPI
``HTTPValidationError`` (every validation error answers the envelope).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from pydantic import TypeAdapter

from schemas.jobs import JobCreate
from schemas.maps import QUICK_START_MAP_ID, MapCreate

__all__ = ["API_KEY_SCHEME", "RAW_BODIES", "contract_document", "operation_id"]

API_KEY_SCHEME = "ApiKey"
"""Name of the security scheme of ``X-API-Key`` in the document."""

RAW_BODIES: dict[str, TypeAdapter[Any]] = {
    "MapCreate": TypeAdapter(MapCreate),
    "JobCreate": TypeAdapter(JobCreate),
}
"""Bodies the routes read as bytes and validate in a worker thread (a map may be 256 MiB
of JSON), declared as components by name."""

_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")
_PATH_PARAMETERS: dict[str, dict[str, Any]] = {
    "map_id": {"description": "A stored map's id (`m_` + 12 hex digits, content-derived).",
               "examples": [QUICK_START_MAP_ID]},
    "job_id": {"description": "A job's id (`j_` + 16 hex digits), as `POST /v1/jobs` "
               "answered it.", "examples": ["j_3f9a0c1d2b4e5f60"]},
}
_LOCATION = {"description": "Where to follow the job: `/v1/jobs/{job_id}`.", "required": True,
             "schema": {"type": "string", "examples": ["/v1/jobs/j_3f9a0c1d2b4e5f60"]}}
_RETRY_AFTER = {"description": "Seconds to wait before trying again.", "required": True,
                "schema": {"type": "integer", "minimum": 0, "examples": [2]}}
_FRAMEWORK_ERRORS = ("HTTPValidationError", "ValidationError")
_NAMED_ENUMS = {"method": "Method", "effort": "Effort", "objective": "Objective",
                "status": "JobStatus", "phase": "JobPhase", "kind": "JobKind",
                "source": "TerrainSource", "reason": "UnassignedReason", "code": "ErrorCode",
                "cause": "Cause"}
"""Enums (pydantic writes a ``Literal`` inline) named once as components, by the property
that holds them, so a generated client has one ``Method`` type, not one per model."""


def operation_id(route: Any) -> str:
    """A route's ``operationId``: its function's name (``create_map``, ``route``, ...)."""
    return str(route.name)


def contract_document(document: dict[str, Any], *, api_key_required: bool) -> dict[str, Any]:
    """Finish FastAPI's ``document`` in place (see the module docstring); returns it.

    ``api_key_required`` says whether this service sets ``SURFPLAN_API_KEY``: when it
    does not, the ``/v1`` operations take the key but do not need it.
    """
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    for name, adapter in RAW_BODIES.items():
        schema = adapter.json_schema(ref_template="#/components/schemas/{model}")
        schemas.update(schema.pop("$defs", {}))
        schemas[name] = schema
    document["components"]["securitySchemes"] = {API_KEY_SCHEME: {
        "type": "apiKey", "in": "header", "name": "X-API-Key",
        "description": "Needed on every `/v1` request when the service sets "
                       "`SURFPLAN_API_KEY` (401 `Unauthorized` otherwise)."}}
    for path, operation in _operations(document):
        if path == "/v1" or path.startswith("/v1/"):
            operation["security"] = [{API_KEY_SCHEME: []}] + ([] if api_key_required else [{}])
        for parameter in operation.get("parameters", []):
            extra = _PATH_PARAMETERS.get(parameter["name"]) if parameter["in"] == "path" else None
            if extra is not None:
                parameter.setdefault("description", extra["description"])
                parameter["schema"] = {**parameter.get("schema", {}),
                                       "examples": extra["examples"]}
        responses = operation.get("responses", {})
        for status in [s for s, r in responses.items() if _is_framework_error(r)]:
            del responses[status]
        for status, response in responses.items():
            if status == "202":
                response.setdefault("headers", {})["Location"] = _LOCATION
            if status == "503":
                response.setdefault("headers", {})["Retry-After"] = _RETRY_AFTER
            for media, content in response.get("content", {}).items():
                if not content.get("schema"):
                    content["schema"] = ({"type": "string", "format": "binary"}
                                         if media.startswith("image/") else {"type": "string"})
    for name in _FRAMEWORK_ERRORS:
        schemas.pop(name, None)
    _name_enums(schemas)
    return document


def _name_enums(schemas: dict[str, Any]) -> None:
    """Replace the inline enums of :data:`_NAMED_ENUMS` by a reference to one component
    each (only where the values are those of the first one met)."""
    named: dict[str, dict[str, Any]] = {}
    for schema in list(schemas.values()):
        for variant in [schema, *schema.get("oneOf", [])]:
            for prop, spec in variant.get("properties", {}).items():
                name = _NAMED_ENUMS.get(prop)
                if name is None:
                    continue
                for holder in [spec, *spec.get("anyOf", [])]:
                    if "enum" not in holder or holder.get("type") != "string":
                        continue
                    enum = {"type": "string", "enum": holder["enum"], "title": name}
                    if named.setdefault(name, enum)["enum"] != holder["enum"]:
                        continue
                    for key in ("enum", "type", "title", "const"):
                        holder.pop(key, None)
                    holder["$ref"] = f"#/components/schemas/{name}"
    schemas.update(named)


def _operations(document: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    for path, item in document.get("paths", {}).items():
        for method in _METHODS:
            if method in item:
                yield path, item[method]


def _is_framework_error(response: dict[str, Any]) -> bool:
    refs = [c.get("schema", {}).get("$ref", "") for c in response.get("content", {}).values()]
    return any(ref.rsplit("/", 1)[-1] in _FRAMEWORK_ERRORS for ref in refs)
