"""The layers below ``service.api`` load no web framework, and the domain errors answer
as the framework's own validation errors do."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pydantic import BaseModel, ValidationError

from service.core.errors import InvalidInput, error_body, invalid_input


@pytest.mark.parametrize("module", ["service.core.errors", "service.store.prepared",
                                    "service.compute.solvers", "service.cluster.worker",
                                    "service.cluster.client", "service.jobs.registry",
                                    "service.usecases.plan", "service.usecases.terrain_files"])
def test_no_web_framework_below_the_api(module: str) -> None:
    code = (f"import sys, {module}; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('fastapi', 'starlette')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=300)
    assert done.stdout.strip() == "[]"


class _Point(BaseModel):
    x: float
    y: float


def test_a_validation_error_becomes_invalid_input() -> None:
    with pytest.raises(ValidationError) as caught:
        _Point.model_validate({"x": "east"})
    exc = invalid_input(caught.value, ("body", "start"))
    assert isinstance(exc, InvalidInput)
    status, body = error_body(exc)
    assert status == 422 and body["code"] == "InvalidInput"
    assert [item["loc"] for item in body["detail"]] == [["body", "start", "x"],
                                                       ["body", "start", "y"]]
    assert body["message"].startswith("body.start.x: ") and body["message"].endswith("(and 1 more)")
