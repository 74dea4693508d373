"""Settings from the environment and their validation at start-up."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from service.core.settings import Settings


@pytest.fixture(autouse=True)
def _clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in list(os.environ):
        if name.startswith("SURFPLAN_"):
            monkeypatch.delenv(name)


def test_defaults_match_the_contract() -> None:
    s = Settings()
    assert s.data_dir == Path("data")
    assert s.max_body_bytes == 256 * 1024 * 1024
    assert (s.max_map_vertices, s.max_matrix_cells) == (4_000_000, 250_000)
    assert (s.max_plan_robots, s.max_plan_targets, s.max_time_limit_ms) == (100, 2_000, 60_000)
    assert s.api_key is None and s.cors_origins == []


def test_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SURFPLAN_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("SURFPLAN_MAX_MATRIX_CELLS", "10")
    monkeypatch.setenv("SURFPLAN_API_KEY", "k")
    monkeypatch.setenv("SURFPLAN_CORS_ORIGINS", "https://a.example, https://b.example")
    s = Settings()
    assert (s.data_dir, s.max_matrix_cells, s.api_key) == (tmp_path, 10, "k")
    assert s.cors_origins == ["https://a.example", "https://b.example"]
    monkeypatch.setenv("SURFPLAN_CORS_ORIGINS", '["https://c.example"]')
    assert Settings().cors_origins == ["https://c.example"]


@pytest.mark.parametrize("field", [{"workers": 0}, {"max_body_bytes": -1}, {"solver_cache_size": 0},
                                   {"api_key": ""}, {"compute_timeout_s": 0}, {"port": 70000},
                                   {"unknown_setting": 1}])
def test_invalid_settings_are_refused(field: dict) -> None:
    with pytest.raises(ValidationError):
        Settings(**field)
