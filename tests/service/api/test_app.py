"""The ASGI door ``service.app``: the app uvicorn imports."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in list(os.environ):
        if name.startswith("SURFPLAN_"):
            monkeypatch.delenv(name)


def test_module_level_app_is_built_lazily(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """``service.app:app`` (what uvicorn imports) is built from the environment on access."""
    import importlib

    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    monkeypatch.setenv("SURFPLAN_DATA_DIR", str(tmp_path / "lazy"))
    module = importlib.import_module("service.app")
    built = importlib.import_module("service.api.app")
    if "app" in vars(built):  # built by an earlier test of this process
        monkeypatch.delitem(vars(built), "app")
    assert not (tmp_path / "lazy").exists()  # importing has no side effect
    app = module.app
    assert isinstance(app, FastAPI) and module.app is app
    with TestClient(app) as c:
        assert c.get("/readyz").status_code == 200
    assert (tmp_path / "lazy" / "maps").is_dir()
