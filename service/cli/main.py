"""Command line: ``surfplan serve [--host] [--port] [--port-file] [--data-dir] [--workers]``,
and the client of a running service: ``surfplan import FILE``, ``surfplan plan
REQUEST.json``, ``surfplan matrix REQUEST.json`` (see :mod:`service.client`).

``surfplan serve --port 0`` listens on a port the system picks and reports it: in the
start-up log line ``surfplan listening`` and, with ``--port-file PATH``, in that file."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import ValidationError

__all__ = ["build_parser", "graceful_server", "listen", "main", "write_port_file"]

log = logging.getLogger("surfplan.serve")


def build_parser() -> argparse.ArgumentParser:
    """The ``surfplan`` argument parser (``serve`` and the client commands)."""
    parser = argparse.ArgumentParser(prog="surfplan", description="Surfplan REST service.")
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="run the HTTP service")
    serve.add_argument("--host", help="interface to bind (default 127.0.0.1, env SURFPLAN_HOST)")
    serve.add_argument("--port", type=int,
                       help="port (default 8000, env SURFPLAN_PORT); 0 lets the system pick a "
                       "free one, reported in the start-up log and the --port-file")
    serve.add_argument("--port-file", type=Path,
                       help="write the bound port to this file once the socket listens")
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
    imp.add_argument("--crs", help="the CRS of the file's coordinates when it names none "
                     "(e.g. EPSG:32633)")
    imp.add_argument("--frame", help="the metric CRS to store the map in (default: the "
                     "file's when metric, else the UTM zone of its centre)")
    imp.add_argument("--max-error", type=float,
                     help="mesh an error-bounded TIN: no cell further than this (metres)")
    imp.add_argument("--resolution", type=float,
                     help="resample the DEM to cells of this size (metres) first")
    imp.add_argument("--obstacles", type=Path,
                     help="JSON file: a list of obstacles, as in POST /v1/maps")
    plan = commands.add_parser("plan", parents=[common],
                               help="run a plan request (JSON file, - for stdin) as a job")
    plan.add_argument("request", help="the body of POST /v1/plan")
    matrix = commands.add_parser("matrix", parents=[common],
                                 help="run a matrix request (JSON file, - for stdin) as a job")
    matrix.add_argument("request", help="the body of POST /v1/maps/{map_id}/matrix")
    matrix.add_argument("--map-id", help="the map (or give map_id inside the request)")
    for command in (plan, matrix):
        command.add_argument("--crs", help="the CRS of the request's points and of the "
                             "answer's (e.g. EPSG:4326 for [lon, lat])")


def _run_client(args: argparse.Namespace) -> int:
    from service.client import ClientError, SurfplanClient

    try:
        with SurfplanClient(args.url, api_key=args.api_key, timeout_s=600.0) as client:
            answer = _client_command(client, args)
    except ClientError as exc:
        print(f"surfplan: {exc}", file=sys.stderr)
        if exc.body is not None:
            print(json.dumps(exc.body), file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f"surfplan: job {exc.args[0] if exc.args else ''} cancelled", file=sys.stderr)
        return 130
    except (OSError, ValueError) as exc:
        print(f"surfplan: {exc}", file=sys.stderr)
        return 2
    if isinstance(answer, int):
        return answer
    print(answer.model_dump_json(by_alias=True))
    return 0


def _client_command(client: Any, args: argparse.Namespace) -> Any:
    """Run one client command; its answer (a model) or an exit status."""
    from tqdm import tqdm

    from schemas.jobs import JobView

    if args.command == "import":
        options: dict[str, Any] = {}
        if args.name is not None:
            options["name"] = args.name
        if args.max_slope_deg is not None:
            options["max_slope_deg"] = args.max_slope_deg
        for key in ("crs", "frame", "max_error", "resolution"):
            if getattr(args, key) is not None:
                options[key] = getattr(args, key)
        if args.obstacles is not None:
            options["obstacles"] = json.loads(args.obstacles.read_text())
        with tqdm(total=args.file.stat().st_size, unit="B", unit_scale=True,
                  desc=f"upload {args.file.name}", file=sys.stderr, disable=args.quiet,
                  leave=False) as bar:
            return client.import_map(args.file, options or None, on_read=bar.update)
    text = sys.stdin.read() if args.request == "-" else Path(args.request).read_text()
    request = json.loads(text)
    if getattr(args, "crs", None) is not None and isinstance(request, dict):
        request["crs"] = args.crs
    body: dict[str, Any] = {"kind": args.command, "request": request}
    if getattr(args, "map_id", None) is not None:
        body["map_id"] = args.map_id
    job: JobView = client.create_job(body)
    with tqdm(total=1.0, desc=job.phase or job.status, file=sys.stderr, disable=args.quiet,
              bar_format="{desc:<10} {percentage:3.0f}%|{bar}| {elapsed}") as bar:

        def show(view: JobView) -> None:
            bar.set_description_str(view.status if view.status in ("done", "failed",
                                                                   "cancelled")
                                    else view.phase or view.status)
            bar.update(view.progress - bar.n)

        try:
            job = client.wait_job(job, on_progress=show)
        except KeyboardInterrupt:
            raise KeyboardInterrupt(job.job_id) from None
    if job.status != "done" or job.result is None:
        error = job.error.model_dump() if job.error is not None else {
            "code": "Cancelled", "message": job.status}
        print(f"surfplan: job {job.job_id} {job.status}: {error['code']}: "
              f"{error['message']}", file=sys.stderr)
        print(json.dumps(error), file=sys.stderr)
        return 1
    return job.result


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
    try:
        sock = listen(settings.host, settings.port)
    except OSError as exc:
        print(f"surfplan: cannot listen on {settings.host}:{settings.port}: {exc}",
              file=sys.stderr)
        return 2
    port = int(sock.getsockname()[1])
    if args.port_file is not None:
        write_port_file(args.port_file, port)
    logging.getLogger("surfplan.serve").info("surfplan listening", extra={
        "host": settings.host, "port": port, "url": f"http://{settings.host}:{port}"})
    # SIGTERM: stop accepting, let requests and running jobs finish within the grace,
    # hand back the jobs still running then (the app's lifespan does that)
    config = uvicorn.Config(app, host=settings.host, port=port, log_config=None,
                            access_log=False, server_header=False,
                            timeout_graceful_shutdown=math.ceil(settings.shutdown_grace_s))
    graceful_server(config, app.state.services.jobs.begin_stop,
                    settings.shutdown_grace_s).run(sockets=[sock])
    return 0


def listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: one the system picks)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)
        sock.set_inheritable(True)
    except OSError:
        sock.close()
        raise
    return sock


def write_port_file(path: Path, port: int) -> None:
    """Write ``port`` to ``path`` atomically: a reader sees the whole number or no file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(f"{port}\n")
    os.replace(tmp, path)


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
