"""Test-session set-up shared by every test directory."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

# shared test helpers (tests/server_process.py) importable under --import-mode=importlib
sys.path.insert(0, str(Path(__file__).parent / "tests"))


# The [test] extra's modules the suite needs: oracles (pygeodesic, networkx), the browser
# driver, the fuzzers and the per-test time limit.  A missing one fails the run at once
# instead of turning the tests that need it into skips or silent passes.
REQUIRED = {"pygeodesic": "pygeodesic", "networkx": "networkx", "playwright": "playwright",
            "hypothesis": "hypothesis", "schemathesis": "schemathesis",
            "pytest_timeout": "pytest-timeout", "xdist": "pytest-xdist", "yaml": "pyyaml",
            "matplotlib": "matplotlib"}


def missing_test_dependencies() -> list[str]:
    """The distributions of :data:`REQUIRED` whose module cannot be imported."""
    return sorted(dist for module, dist in REQUIRED.items()
                  if importlib.util.find_spec(module) is None)


def pytest_configure(config: pytest.Config) -> None:
    missing = missing_test_dependencies()
    if missing:
        raise pytest.UsageError(
            f"test dependencies missing: {', '.join(missing)}; install them with "
            f"pip install -e '.[test]'")
    # Compile the numba kernels once in the controlling process, before xdist
    # starts its workers and the end-to-end tests start servers: they then all
    # load the kernels from numba's on-disk cache instead of compiling each.
    if not hasattr(config, "workerinput"):
        from planner.warmup import warmup

        warmup()


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Close the run with what some tests measured (their ``record_property("note", ...)``
    and ``record_property("schemathesis", ...)``: e.g. the schemathesis run's case count)."""
    notes = [f"{report.nodeid}: {value}"
             for reports in terminalreporter.stats.values() for report in reports
             if getattr(report, "when", None) == "call"
             for name, value in getattr(report, "user_properties", ())
             if name in ("note", "schemathesis")]
    if notes:
        terminalreporter.section("notes")
        for note in notes:
            terminalreporter.write_line(note)
