"""The typed Python client of the HTTP contract, on httpx and the contract's own models.

:class:`SurfplanClient` has one method per operation of ``/openapi.json`` (named after its
``operationId``): requests are the :mod:`schemas` models (or mappings validated into them
before anything is sent), answers come back as those models, and an error answer raises
:class:`ClientError` carrying the envelope as an :class:`~schemas.common.ErrorBody`::

    with SurfplanClient("http://127.0.0.1:8000") as client:
        meta = client.create_map(QUICK_START_MAP)
        plan = client.plan({"map_id": meta.map_id, "robots": [...], "targets": [...]})
        job = client.wait_job(client.create_job({"kind": "plan", "request": {...}}))

It talks to a running service over HTTP only, as any client of the contract would; the
``surfplan import``, ``plan`` and ``matrix`` commands use it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self, TypeVar, cast

import httpx
from pydantic import BaseModel, TypeAdapter

from schemas.common import ErrorBody
from schemas.jobs import JobCreate, JobView, MapJobCreate, MatrixJobCreate, PlanJobCreate
from schemas.maps import ImportOptions, MapCreate, MapList, MapMeta
from schemas.paths import MatrixRequest, MatrixResponse, RouteRequest, RouteResponse
from schemas.plan import PlanRequest, PlanResponse

__all__ = ["FINISHED", "ClientError", "SurfplanClient"]

FINISHED = ("done", "failed", "cancelled")
"""Job statuses after which a job does not change any more."""

_Model = TypeVar("_Model", bound=BaseModel)
_JOB_CREATE: TypeAdapter[PlanJobCreate | MatrixJobCreate | MapJobCreate] = TypeAdapter(JobCreate)


class ClientError(Exception):
    """The service answered an error, or could not be reached.

    Attributes
    ----------
    status : int or None
        The HTTP status (None: no answer).
    error : ErrorBody or None
        The contract's error envelope (None when the answer was not one).
    body : Any
        The answer's JSON as it came (None when there was none).
    retry_after : float or None
        Seconds the service asked to wait before trying again (a 503's ``Retry-After``).
    """

    def __init__(self, message: str, *, status: int | None = None,
                 error: ErrorBody | None = None, body: Any = None,
                 retry_after: float | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.error = error
        self.body = body
        self.retry_after = retry_after

    @property
    def code(self) -> str | None:
        """The envelope's ``code`` (``OutsideMap``, ``Timeout``, ...), if any."""
        return None if self.error is None else self.error.code


def _as(model: type[_Model], value: _Model | Mapping[str, Any]) -> _Model:
    return value if isinstance(value, model) else model.model_validate(value)


def _json(model: BaseModel) -> Any:
    # only what was set: the service applies its own defaults, as for any other client
    return model.model_dump(mode="json", by_alias=True, exclude_unset=True)


class SurfplanClient:
    """A client of one Surfplan service.

    Parameters
    ----------
    url : str
        The service's base URL.
    api_key : str, optional
        Sent as ``X-API-Key`` (needed when the service sets ``SURFPLAN_API_KEY``).
    timeout_s : float
        Bound of each HTTP exchange (a route, matrix or plan answers within it, or use a job).
    transport : httpx.BaseTransport, optional
        For an in-process app (``httpx.ASGITransport`` is async only; tests use a server).
    """

    def __init__(self, url: str = "http://127.0.0.1:8000", *, api_key: str | None = None,
                 timeout_s: float = 60.0, transport: httpx.BaseTransport | None = None) -> None:
        self.url = url.rstrip("/")
        headers = {"X-API-Key": api_key} if api_key else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s,
                                  transport=transport)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close the connections."""
        self._http.close()

    # --- maps
    def create_map(self, body: MapCreate | Mapping[str, Any]) -> MapMeta:
        """``POST /v1/maps``: store a terrain; its metadata (the same for the same content)."""
        request = _as(MapCreate, body)
        return MapMeta.model_validate(self._call("POST", "/v1/maps", json=_json(request)))

    def import_map(self, path: Path | str, options: ImportOptions | Mapping[str, Any] | None = None,
                   *, on_read: Callable[[int], None] | None = None) -> MapMeta:
        """``POST /v1/maps/import``: store a terrain file (GeoTIFF, PLY/OBJ/STL, LAS/LAZ).

        ``on_read(n)`` is called as the file's bytes are sent (a progress bar's update).
        """
        path = Path(path)
        data = None if options is None else {
            "options": json.dumps(_json(_as(ImportOptions, options)))}
        with open(path, "rb") as file:
            upload = cast(IO[bytes], _Reading(file, on_read)) if on_read else file
            answer = self._call("POST", "/v1/maps/import", data=data,
                                files={"file": (path.name, upload)})
        return MapMeta.model_validate(answer)

    def list_maps(self) -> list[MapMeta]:
        """``GET /v1/maps``: every stored map."""
        return MapList.model_validate(self._call("GET", "/v1/maps")).maps

    def get_map(self, map_id: str) -> MapMeta:
        """``GET /v1/maps/{map_id}``: one map's metadata."""
        return MapMeta.model_validate(self._call("GET", f"/v1/maps/{map_id}"))

    def delete_map(self, map_id: str) -> None:
        """``DELETE /v1/maps/{map_id}``."""
        self._call("DELETE", f"/v1/maps/{map_id}")

    def hillshade(self, map_id: str, width: int = 800) -> bytes:
        """``GET /v1/maps/{map_id}/hillshade.png``: the shaded map as PNG bytes."""
        response = self._send("GET", f"/v1/maps/{map_id}/hillshade.png",
                              params={"width": width})
        return response.content

    # --- paths and plans
    def route(self, map_id: str, body: RouteRequest | Mapping[str, Any]) -> RouteResponse:
        """``POST /v1/maps/{map_id}/route``: the shortest passable surface path."""
        request = _as(RouteRequest, body)
        return RouteResponse.model_validate(
            self._call("POST", f"/v1/maps/{map_id}/route", json=_json(request)))

    def matrix(self, map_id: str, body: MatrixRequest | Mapping[str, Any]) -> MatrixResponse:
        """``POST /v1/maps/{map_id}/matrix``: surface distances, None where unreachable."""
        request = _as(MatrixRequest, body)
        return MatrixResponse.model_validate(
            self._call("POST", f"/v1/maps/{map_id}/matrix", json=_json(request)))

    def plan(self, body: PlanRequest | Mapping[str, Any]) -> PlanResponse:
        """``POST /v1/plan``: allocate and sequence the targets over the fleet."""
        request = _as(PlanRequest, body)
        return PlanResponse.model_validate(self._call("POST", "/v1/plan", json=_json(request)))

    # --- jobs
    def create_job(self, body: PlanJobCreate | MatrixJobCreate | MapJobCreate
                   | Mapping[str, Any]) -> JobView:
        """``POST /v1/jobs``: start a plan, a matrix or a map upload in the background."""
        request = body if isinstance(body, BaseModel) else _JOB_CREATE.validate_python(body)
        return JobView.model_validate(self._call("POST", "/v1/jobs", json=_json(request)))

    def get_job(self, job_id: str) -> JobView:
        """``GET /v1/jobs/{job_id}``: status, progress, phase; result or error once finished."""
        return JobView.model_validate(self._call("GET", f"/v1/jobs/{job_id}"))

    def cancel_job(self, job_id: str) -> JobView:
        """``DELETE /v1/jobs/{job_id}``: cancel; the work stops."""
        return JobView.model_validate(self._call("DELETE", f"/v1/jobs/{job_id}"))

    def wait_job(self, job: JobView | str, *, poll_s: float = 0.25,
                 timeout_s: float | None = None,
                 on_progress: Callable[[JobView], None] | None = None,
                 unreachable_s: float = 120.0) -> JobView:
        """Poll a job until it finishes; the final job (``done``, ``failed`` or ``cancelled``).

        ``on_progress`` sees every state read.  Past ``timeout_s`` it raises
        :class:`TimeoutError` (the job goes on: cancel it or wait again).  Ctrl-C cancels
        the job and raises ``KeyboardInterrupt``.  Jobs live in the service's database, so
        any replica answers for them and they survive a restart: while the service does
        not answer, or answers 502/503/504 (a replica restarting, a load balancer
        switching over), polling goes on for up to ``unreachable_s`` seconds.
        """
        view = self.get_job(job) if isinstance(job, str) else job
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        try:
            while True:
                if on_progress is not None:
                    on_progress(view)
                if view.status in FINISHED:
                    return view
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"job {view.job_id} is still {view.status}")
                time.sleep(poll_s)
                view = self._poll_job(view.job_id, poll_s, unreachable_s)
        except KeyboardInterrupt:
            self.cancel_job(view.job_id)
            raise

    def _poll_job(self, job_id: str, poll_s: float, unreachable_s: float) -> JobView:
        """``get_job``, retried while the service is away for a moment."""
        away_until = time.monotonic() + unreachable_s
        while True:
            try:
                return self.get_job(job_id)
            except ClientError as exc:
                if exc.status not in (None, 502, 503, 504) or time.monotonic() > away_until:
                    raise
            time.sleep(poll_s)

    # --- operations
    def healthz(self) -> bool:
        """Whether the process answers ``/healthz``."""
        return self._send("GET", "/healthz", check=False).status_code == 200

    def readyz(self) -> bool:
        """Whether the service is ready (path kernels loaded, store usable)."""
        return self._send("GET", "/readyz", check=False).status_code == 200

    # --- the exchange
    def _call(self, method: str, path: str, **kwargs: Any) -> Any:
        response = self._send(method, path, **kwargs)
        return None if response.status_code == 204 or not response.content else response.json()

    def _send(self, method: str, path: str, *, check: bool = True,
              **kwargs: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ClientError(f"cannot reach {self.url}: {exc}") from None
        if check and response.is_error:
            raise _error(response)
        return response


def _error(response: httpx.Response) -> ClientError:
    try:
        body = response.json()
    except ValueError:
        body = None
    retry = response.headers.get("retry-after")
    retry_after = float(retry) if retry is not None and retry.replace(".", "", 1).isdigit() \
        else None
    try:
        error = ErrorBody.model_validate(body)
    except ValueError:
        return ClientError(f"HTTP {response.status_code}: {response.text[:200]}",
                           status=response.status_code, body=body, retry_after=retry_after)
    return ClientError(f"{error.code}: {error.message}", status=response.status_code,
                       error=error, body=body, retry_after=retry_after)


class _Reading:
    """A file whose reads are reported (httpx streams the multipart part from it)."""

    def __init__(self, file: IO[bytes], on_read: Callable[[int], None]) -> None:
        self._file = file
        self._on_read = on_read

    def fileno(self) -> int:  # lets httpx send a Content-Length
        return self._file.fileno()

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        return self._file.tell()

    def read(self, size: int = -1) -> bytes:
        data = self._file.read(size)
        self._on_read(len(data))
        return data

    def __iter__(self) -> Iterator[bytes]:
        while chunk := self.read(1 << 16):
            yield chunk
