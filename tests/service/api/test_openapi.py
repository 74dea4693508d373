"""``/openapi.json`` says what the server does (the contract's "Generated clients")."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

OPERATIONS = {"create_map", "import_map", "list_maps", "get_map", "delete_map", "route",
              "read_point", "matrix", "plan", "create_job", "get_job", "cancel_job", "hillshade",
              "healthz",
              "readyz", "metrics", "viewer"}


def operations(doc: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in doc["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def test_operation_ids_are_short_verbs(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    assert {op["operationId"] for _, _, op in operations(doc)} == OPERATIONS


def test_every_error_is_the_envelope_and_no_framework_error_is_left(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    assert "HTTPValidationError" not in json.dumps(doc)
    for path, method, op in operations(doc):
        for status, response in op["responses"].items():
            if int(status) >= 400:
                schema = response["content"]["application/json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/ErrorBody"}, (path, method)
            if status == "503":
                assert response["headers"]["Retry-After"]["required"], (path, method)
            if status == "202":
                assert response["headers"]["Location"]["required"], (path, method)
        if path.startswith("/v1/"):
            assert {"401", "503"} <= set(op["responses"]), (path, method)
        if "requestBody" in op:
            assert {"413", "422"} <= set(op["responses"]), (path, method)
    code = doc["components"]["schemas"]["ErrorBody"]["properties"]["code"]
    assert code["$ref"] == "#/components/schemas/ErrorCode"
    codes = doc["components"]["schemas"]["ErrorCode"]["enum"]
    assert {"InvalidInput", "MapNotFound", "TooBig", "OutsideMap", "InObstacle", "Unreachable",
            "Timeout", "JobNotFound", "ClusterUnavailable", "Interrupted", "NotReady"} <= set(codes)


def test_bodies_and_answers_are_typed(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    terrains = schemas["MapCreate"]["oneOf"]
    assert [v["required"] for v in terrains] == [["heightmap"], ["points"], ["mesh"]]
    assert all(v["additionalProperties"] is False for v in terrains)
    job = schemas["JobCreate"]
    assert job["discriminator"]["propertyName"] == "kind"
    assert set(job["discriminator"]["mapping"]) == {"plan", "matrix", "map"}
    assert schemas["PlanJobCreate"]["properties"]["request"] == {
        "$ref": "#/components/schemas/PlanRequest"}
    result = {s.get("$ref", "").rsplit("/", 1)[-1]
              for s in schemas["JobView"]["properties"]["result"]["anyOf"]}
    assert result == {"PlanResponse", "MatrixResponse", "MapMeta", ""}
    assert schemas["MapMeta"]["properties"]["created_at"]["format"] == "date-time"
    # one named enum each, not one per model
    for model, prop, enum in (("RouteRequest", "method", "Method"), ("PlanRequest", "method",
                               "Method"), ("JobView", "phase", "JobPhase"),
                              ("MapMeta", "source", "TerrainSource")):
        assert f"#/components/schemas/{enum}" in json.dumps(schemas[model]["properties"][prop])
    png = doc["paths"]["/v1/maps/{map_id}/hillshade.png"]["get"]["responses"]["200"]
    assert png["content"]["image/png"]["schema"] == {"type": "string", "format": "binary"}


def test_every_request_body_has_an_example(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]

    def examples(schema: dict[str, Any]) -> list[Any]:
        if "$ref" in schema:
            schema = schemas[schema["$ref"].rsplit("/", 1)[-1]]
        found = list(schema.get("examples", []))
        for variant in schema.get("oneOf", []):
            found += examples(variant)
        return found

    for path, method, op in operations(doc):
        content = op.get("requestBody", {}).get("content", {})
        if "application/json" in content:
            assert examples(content["application/json"]["schema"]), (path, method)


def test_the_api_key_is_a_security_scheme_on_v1(client: TestClient,
                                                make_app: Callable[..., FastAPI]) -> None:
    doc = client.get("/openapi.json").json()
    scheme = doc["components"]["securitySchemes"]["ApiKey"]
    assert (scheme["type"], scheme["in"], scheme["name"]) == ("apiKey", "header", "X-API-Key")
    for path, _, op in operations(doc):
        # optional while the service sets no key
        assert op.get("security") == ([{"ApiKey": []}, {}] if path.startswith("/v1/") else None)
    with TestClient(make_app(api_key="k")) as keyed:
        doc = keyed.get("/openapi.json").json()
    assert {json.dumps(op.get("security")) for path, _, op in operations(doc)
            if path.startswith("/v1/")} == {json.dumps([{"ApiKey": []}])}
