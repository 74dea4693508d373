"""Fixtures of the job tests: a real PostgreSQL server (tests/pg_server.py)."""

from pg_server import postgres, postgres_url  # noqa: F401  (fixtures)
