"""Command line: ``surfplan serve [--host] [--port] [--data-dir] [--workers]``."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="surfplan", description="Surfplan REST service.")
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="run the HTTP service")
    serve.add_argument("--host", help="interface to bind (default 127.0.0.1, env SURFPLAN_HOST)")
    serve.add_argument("--port", type=int, help="port (default 8000, env SURFPLAN_PORT)")
    serve.add_argument("--data-dir", type=Path,
                       help="map store directory (default ./data, env SURFPLAN_DATA_DIR)")
    serve.add_argument("--workers", type=int,
                       help="worker threads for meshing, routes, matrices and plans "
                       "(env SURFPLAN_WORKERS); the HTTP server is one process")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``surfplan`` console script."""
    args = _parser().parse_args(argv)
    overrides: dict[str, Any] = {
        key: value for key, value in (("host", args.host), ("port", args.port),
                                      ("data_dir", args.data_dir), ("workers", args.workers))
        if value is not None
    }
    import uvicorn

    from service.app import create_app
    from service.logs import configure_logging
    from service.settings import Settings

    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        print(f"surfplan: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    configure_logging(settings.log_level)
    from planner.warmup import warmup

    # compile (first run after an install, about a minute) or load the path kernels now,
    # so the first request does not pay for it
    seconds = warmup()
    logging.getLogger("surfplan").info("path kernels ready", extra={"seconds": round(seconds, 2)})
    from service.errors import ClusterUnavailable

    try:
        app = create_app(settings)
    except ClusterUnavailable as exc:
        print(f"surfplan: {exc.message} (SURFPLAN_DASK_SCHEDULER)", file=sys.stderr)
        return 2
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None,
                access_log=False, server_header=False, timeout_graceful_shutdown=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
