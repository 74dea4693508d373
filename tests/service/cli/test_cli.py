"""The command line's argument handling and its refusal of invalid settings."""

from __future__ import annotations

import pytest

from service.cli import main


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in list(os.environ):
        if name.startswith("SURFPLAN_"):
            monkeypatch.delenv(name)


def test_cli_rejects_invalid_settings(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--workers", "0"]) == 2
    assert "invalid settings" in capsys.readouterr().err


def test_cli_requires_a_command() -> None:
    with pytest.raises(SystemExit):
        main([])
