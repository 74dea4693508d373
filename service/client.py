"""The command-line client of the long work: ``surfplan import``, ``plan`` and ``matrix``.

It talks to a running service over HTTP only, as any client of the contract would:
``import`` uploads a terrain file to ``POST /v1/maps/import`` (a bar follows the
upload); ``plan`` and ``matrix`` submit a job to ``POST /v1/jobs`` and follow it with
a progress bar named after the job's phase.  The answer's JSON goes to standard
output, the bar and messages to standard error.  Ctrl-C cancels the job
(``DELETE /v1/jobs/{id}``) before exiting.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, cast

import httpx
from tqdm import tqdm

__all__ = ["ClientError", "follow_job", "import_file", "submit_job"]

_FINISHED = ("done", "failed", "cancelled")
_POLL_S = 0.25


class ClientError(Exception):
    """The service answered an error (its envelope in ``body``) or could not be reached."""

    def __init__(self, message: str, body: Any = None, status: int | None = None) -> None:
        super().__init__(message)
        self.body = body
        self.status = status


def _client(url: str, api_key: str | None, timeout_s: float) -> httpx.Client:
    headers = {"X-API-Key": api_key} if api_key else {}
    return httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout_s)


def _answer(response: httpx.Response) -> Any:
    try:
        body = response.json()
    except ValueError:
        body = None
    if response.is_error:
        if isinstance(body, dict) and "code" in body:
            raise ClientError(f"{body['code']}: {body.get('message')}", body, response.status_code)
        raise ClientError(f"HTTP {response.status_code}: {response.text[:200]}", body,
                          response.status_code)
    return body


class _Reading:
    """A file whose reads move a progress bar (httpx streams the multipart part from it)."""

    def __init__(self, file: IO[bytes], bar: tqdm) -> None:
        self._file = file
        self._bar = bar

    def fileno(self) -> int:  # lets httpx send a Content-Length
        return self._file.fileno()

    def seek(self, offset: int, whence: int = 0) -> int:
        self._bar.reset()
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        return self._file.tell()

    def read(self, size: int = -1) -> bytes:
        data = self._file.read(size)
        self._bar.update(len(data))
        return data

    def __iter__(self) -> Iterator[bytes]:
        while chunk := self.read(1 << 16):
            yield chunk


def import_file(url: str, path: Path, *, api_key: str | None = None,
                options: dict[str, Any] | None = None, timeout_s: float = 600.0,
                quiet: bool = False) -> Any:
    """Upload the terrain file ``path``; the map's metadata (raises :class:`ClientError`)."""
    size = path.stat().st_size
    data = {"options": json.dumps(options)} if options else None
    with (_client(url, api_key, timeout_s) as client, open(path, "rb") as file,
          tqdm(total=size, unit="B", unit_scale=True, desc=f"upload {path.name}",
               file=sys.stderr, disable=quiet, leave=False) as bar):
        upload = cast(IO[bytes], _Reading(file, bar))
        try:
            response = client.post("/v1/maps/import", data=data,
                                   files={"file": (path.name, upload)})
        except httpx.HTTPError as exc:
            raise ClientError(f"cannot reach {url}: {exc}") from None
    return _answer(response)


def submit_job(url: str, kind: str, request: dict[str, Any], *, api_key: str | None = None,
               map_id: str | None = None, timeout_s: float = 60.0) -> dict[str, Any]:
    """``POST /v1/jobs``; the job as first answered."""
    body: dict[str, Any] = {"kind": kind, "request": request}
    if map_id is not None:
        body["map_id"] = map_id
    with _client(url, api_key, timeout_s) as client:
        try:
            job: dict[str, Any] = _answer(client.post("/v1/jobs", json=body))
        except httpx.HTTPError as exc:
            raise ClientError(f"cannot reach {url}: {exc}") from None
    return job


def _poll(client: httpx.Client, job_id: str, unreachable_s: float) -> dict[str, Any]:
    """``GET /v1/jobs/{job_id}``, retried while the service is away for a moment."""
    deadline = time.monotonic() + unreachable_s
    while True:
        try:
            response = client.get(f"/v1/jobs/{job_id}")
        except httpx.TransportError:
            if time.monotonic() > deadline:
                raise
        else:
            if response.status_code not in (502, 503, 504) or time.monotonic() > deadline:
                answer: dict[str, Any] = _answer(response)
                return answer
        time.sleep(_POLL_S)


def follow_job(url: str, job: dict[str, Any], *, api_key: str | None = None,
               quiet: bool = False, poll_s: float = _POLL_S,
               unreachable_s: float = 120.0) -> dict[str, Any]:
    """Poll a job until it finishes, moving a bar; the final job.  Ctrl-C cancels it
    (the final job then says ``cancelled``) and raises ``KeyboardInterrupt``.

    Jobs are kept in the service's database, so any replica answers for a job and it
    survives a restart: while ``url`` does not answer (a replica restarting, a load
    balancer switching over) or answers 502/503/504, polling goes on for up to
    ``unreachable_s`` seconds."""
    job_id = job["job_id"]
    with (_client(url, api_key, 30.0) as client,
          tqdm(total=1.0, desc=job["phase"] or job["status"], file=sys.stderr, disable=quiet,
               bar_format="{desc:<10} {percentage:3.0f}%|{bar}| {elapsed}") as bar):
        try:
            while job["status"] not in _FINISHED:
                bar.set_description_str(job["phase"] or job["status"])
                bar.update(job["progress"] - bar.n)
                time.sleep(poll_s)
                job = _poll(client, job_id, unreachable_s)
            bar.set_description_str(job["status"])
            bar.update(job["progress"] - bar.n)
        except KeyboardInterrupt:
            bar.set_description_str("cancelling")
            _answer(client.delete(f"/v1/jobs/{job_id}"))
            raise
        except httpx.HTTPError as exc:
            raise ClientError(f"lost {url} while following job {job_id}: {exc}") from None
    return job
