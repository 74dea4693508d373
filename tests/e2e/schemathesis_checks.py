"""A schemathesis check of this project, loaded by ``test_schemathesis.py`` as hooks.

Schemathesis's own ``positive_data_acceptance`` refuses every 422 to a schema-valid
request, but a schema cannot say everything the service checks: that a point lies on
the map, that a polygon does not cross itself, that a grid's rows have one length. So
the test lets 413 and 422 through that check and runs this stricter one instead: a
request generated to match the schema may be refused for what the schema cannot say
(a domain code such as ``OutsideMap``, or a value rule), never for what it does say (a
missing or unknown field, a wrong type, a bound, a length, an enum).
"""

from __future__ import annotations

from typing import Any

import schemathesis

__all__ = ["JSON_TEXT_PARTS", "SCHEMA_RULES", "schema_valid_is_not_refused_by_shape"]

SCHEMA_RULES = frozenset({
    "missing", "extra_forbidden", "literal_error", "enum", "none_required",
    "union_tag_invalid", "union_tag_not_found", "model_type", "model_attributes_type",
    "dict_type", "list_type", "string_type", "int_type", "int_from_float", "float_type",
    "bool_type", "int_parsing", "float_parsing", "finite_number", "too_short", "too_long",
    "string_too_short", "string_too_long", "string_pattern_mismatch", "greater_than",
    "greater_than_equal", "less_than", "less_than_equal", "json_invalid", "json_type",
    "multiple_of",
})
"""pydantic error types of rules a JSON schema states (type, required, bounds, lengths,
enums, patterns)."""


JSON_TEXT_PARTS = [["body", "options"]]
"""Parts the document gives as a JSON text (a string whose ``contentSchema`` no generator
fills in): the rules of the text are the service's to check."""


@schemathesis.check
def schema_valid_is_not_refused_by_shape(ctx: Any, response: Any, case: Any) -> bool | None:
    """A schema-valid request refused with 422 ``InvalidInput`` names no schema rule."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return None
    try:
        body = response.json()
    except ValueError:
        raise AssertionError("a 422 answer is not JSON") from None
    if body.get("code") != "InvalidInput" or not isinstance(body.get("detail"), list):
        return None
    broken = [item for item in body["detail"]
              if isinstance(item, dict) and item.get("type") in SCHEMA_RULES
              and list(item.get("loc", []))[:2] not in JSON_TEXT_PARTS]
    if broken:
        raise AssertionError(
            "a request that matches the schema was refused for a rule the schema states "
            f"otherwise: {broken[:3]}")
    return None
