"""Command line: ``surfplan serve [--host] [--port] [--data-dir] [--workers]``, and the
client of a running service: ``surfplan import FILE``, ``surfplan plan REQUEST.json``,
``surfplan matrix REQUEST.json`` (see :mod:`service.client`)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import ValidationError

__all__ = ["build_parser", "graceful_server", "main"]

log = logging.getLogger("surfplan.serve")


def build_parser() -> argparse.ArgumentParser:
    """The ``surfplan`` argument parser (``serve`` and the client commands)."""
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
    _client_commands(commands)
    return parser


def _client_commands(commands: Any) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--url", default="http://127.0.0.1:8000",
                        help="the service (default http://127.0.0.1:8000)")
    common.add_argument("--api-key", default=os.environ.get("SURFPLAN_API_KEY"),
                        help="sent as X-API-Key (default env SURFPLAN_API_KEY)")
    common.add_argument("--quiet", action="store_true", help="no progress bar")
    imp = commands.add_parser("import", parents=[common],
                              help="upload a terrain file (GeoTIFF, PLY/OBJ/STL, LAS/LAZ)")
    imp.add_argument("file", type=Path)
    imp.add_argument("--name", help="the map's name")
    imp.add_argument("--max-slope-deg", type=float, help="faces steeper than this are impassable")
    imp.add_argument("--obstacles", type=Path,
                     help="JSON file: a list of obstacles, as in POST /v1/maps")
    plan = commands.add_parser("plan", parents=[common],
                               help="run a plan request (JSON file, - for stdin) as a job")
    plan.add_argument("request", help="the body of POST /v1/plan")
    matrix = commands.add_parser("matrix", parents=[common],
                                 help="run a matrix request (JSON file, - for stdin) as a job")
    matrix.add_argument("request", help="the body of POST /v1/maps/{map_id}/matrix")
    matrix.add_argument("--map-id", help="the map (or give map_id inside the request)")


def _run_client(args: argparse.Namespace) -> int:
    from service import client

    try:
        if args.command == "import":
            options: dict[str, Any] = {}
            if args.name is not None:
                options["name"] = args.name
            if args.max_slope_deg is not None:
                options["max_slope_deg"] = args.max_slope_deg
            if args.obstacles is not None:
                options["obstacles"] = json.loads(args.obstacles.read_text())
            answer = client.import_file(args.url, args.file, api_key=args.api_key,
                                        options=options or None, quiet=args.quiet)
        else:
            text = sys.stdin.read() if args.request == "-" else Path(args.request).read_text()
            job = client.submit_job(args.url, args.command, json.loads(text),
                                    api_key=args.api_key, map_id=getattr(args, "map_id", None))
            try:
                job = client.follow_job(args.url, job, api_key=args.api_key, quiet=args.quiet)
            except KeyboardInterrupt:
                print(f"surfplan: job {job['job_id']} cancelled", file=sys.stderr)
                return 130
            if job["status"] != "done":
                error = job.get("error") or {"code": "Cancelled", "message": job["status"]}
                print(f"surfplan: job {job['job_id']} {job['status']}: {error['code']}: "
                      f"{error['message']}", file=sys.stderr)
                print(json.dumps(error), file=sys.stderr)
                return 1
            answer = job["result"]
    except client.ClientError as exc:
        print(f"surfplan: {exc}", file=sys.stderr)
        if exc.body is not None:
            print(json.dumps(exc.body), file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        print(f"surfplan: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(answer))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``surfplan`` console script."""
    args = build_parser().parse_args(argv)
    if args.command != "serve":
        return _run_client(args)
    overrides: dict[str, Any] = {
        key: value for key, value in (("host", args.host), ("port", args.port),
                                      ("data_dir", args.data_dir), ("workers", args.workers))
        if value is not None
    }
    import uvicorn

    from service.app import create_app
    from service.core.logs import configure_logging
    from service.core.settings import Settings

    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        print(f"surfplan: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    configure_logging(settings.log_level)
    # the path kernels are compiled or loaded in the background once the server runs
    # (service.compute.kernels): /healthz answers at once, /readyz when they are ready
    from service.core.errors import ClusterUnavailable

    try:
        app = create_app(settings)
    except ClusterUnavailable as exc:
        print(f"surfplan: {exc.message} (SURFPLAN_DASK_SCHEDULER)", file=sys.stderr)
        return 2
    # SIGTERM: stop accepting, let requests and running jobs finish within the grace,
    # hand back the jobs still running then (the app's lifespan does that)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_config=None,
                            access_log=False, server_header=False,
                            timeout_graceful_shutdown=math.ceil(settings.shutdown_grace_s))
    graceful_server(config, app.state.services.jobs.begin_stop,
                    settings.shutdown_grace_s).run()
    return 0


def graceful_server(config: Any, on_stop: Callable[[], None], grace_s: float) -> Any:
    """A uvicorn server that calls ``on_stop`` (from the signal handler) as soon as it is
    told to stop, before it waits for the open requests."""
    import uvicorn

    class GracefulServer(uvicorn.Server):
        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            if not self.should_exit:
                log.info("stop requested: finishing requests and jobs",
                         extra={"signal": signal.Signals(sig).name, "grace_s": grace_s})
                on_stop()
            super().handle_exit(sig, frame)

    return GracefulServer(config)


if __name__ == "__main__":
    sys.exit(main())
