"""Embedded on-disk map store.

Layout under the data directory::

    maps/m_<12 hex>.map      one committed map per file
    maps/.tmp-h<host>-<pid>-<boot>-<rand>   a write in flight (never listed)
    locks/<nn>.lock          64 lock files; a writer of an id flocks the one its id hashes to
    quarantine/              entries that failed their checks, set aside for inspection
    prepared/                prepared solver arrays of the maps (service.store.prepared)

A map file is::

    b"SFPMAP1\\n"                   8 bytes, format magic
    header length                   4 bytes, big-endian
    header                          JSON: {"meta": {...}, "payload_bytes": n,
                                           "payload_sha256": "<hex>"}
    sha256(header)                  32 bytes
    payload                         n bytes: an ``np.savez`` archive of plain numeric arrays

Writes are atomic: the file is written under a temporary name in the same directory,
fsynced, renamed over the final name and the directory fsynced, so a crash leaves
either the old state or the new one (plus an unlisted temporary file, removed at the
next start).  Reads verify the header checksum, the file size and the payload checksum
and take the arrays in place from the payload read (never unpickled).  An entry that
fails a check is logged, moved to ``quarantine/`` and reported absent; the other maps
are unaffected.

Several processes (service replicas, cluster workers, on one host or on several
sharing the directory) may use one store: every read looks at the file itself (the
in-memory index only remembers which file, by inode, size and mtime, was already
verified), so a map written or deleted by another process is seen at once; writers
of one id take its lock file, so two replicas receiving the same upload store it
once; and an unfinished write is removed at start-up only when its writer is
provably gone (a dead process of this host, or a file of another host older than
an hour).
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import logging
import math
import os
import re
import secrets
import threading
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from schemas.maps import MapMeta
from service.core.errors import MapNotFound, StoreUnavailable
from service.store.files import (
    BOOT_TAG,
    HOST_TAG,
    TMP_PREFIX,
    CorruptEntry,
    fsync_dir,
    process_alive,
    read_header,
    temporary_name,
    write_header,
)

__all__ = ["MAP_ID_RE", "MapStore"]

log = logging.getLogger("surfplan.store")

MAP_ID_RE = re.compile(r"^m_[0-9a-f]{12}$")
_MAGIC = b"SFPMAP1\n"
_SUFFIX = ".map"
_FOREIGN_STALE_S = 3600.0  # another host's unfinished write older than this is abandoned
_LOCK_STRIPES = 64  # lock files, made once: a request never adds files to the store
_MAX_HEADER = 1 << 20


@dataclass(frozen=True)
class _Verified:
    stat_key: tuple[int, int, int]
    meta: MapMeta
    payload_offset: int
    payload_bytes: int
    payload_sha256: str


class MapStore:
    """Maps on disk, addressed by content id.

    Parameters
    ----------
    data_dir : Path
        Root of the store; created on :meth:`open`.
    on_corrupt : callable, optional
        Called with the map id whenever an entry fails its checks (for metrics).
    """

    def __init__(self, data_dir: Path, *, on_corrupt: Callable[[str], None] | None = None
                 ) -> None:
        self.root = Path(data_dir)
        self.maps_dir = self.root / "maps"
        self.quarantine_dir = self.root / "quarantine"
        self.locks_dir = self.root / "locks"
        self._on_corrupt = on_corrupt
        self._index: dict[str, _Verified] = {}
        self._index_lock = threading.Lock()
        self._id_locks: dict[str, _IdLock] = {}
        self._error: str | None = "not opened"

    # -- lifecycle -----------------------------------------------------------------

    def open(self) -> None:
        """Create the directories, remove dead writers' temporary files, verify every entry.

        A store that cannot be created is reported by :meth:`ready` instead of raising,
        so the process still answers ``/healthz``.
        """
        try:
            self.maps_dir.mkdir(parents=True, exist_ok=True)
            self.quarantine_dir.mkdir(parents=True, exist_ok=True)
            self.locks_dir.mkdir(parents=True, exist_ok=True)
            for stripe in range(_LOCK_STRIPES):
                (self.locks_dir / f"{stripe:02d}.lock").touch()
            self._remove_stale_temporaries()
            self._error = None
        except OSError as exc:
            self._error = f"cannot open the map store at {self.root}: {exc}"
            log.error("%s", self._error)
            return
        maps = self.list()
        log.info("map store at %s: %d maps", self.root, len(maps))

    def ready(self) -> str | None:
        """``None`` when the store can be read and written, else why not."""
        if self._error is not None:
            self.open()
            if self._error is not None:
                return self._error
        probe = self.maps_dir / (f"{TMP_PREFIX}{HOST_TAG}-{os.getpid()}-{BOOT_TAG}-probe-"
                                 f"{secrets.token_hex(4)}")
        try:
            try:
                with open(probe, "xb") as f:
                    f.write(b"ok")
            finally:
                probe.unlink(missing_ok=True)
            os.listdir(self.maps_dir)
        except OSError as exc:
            return f"map store at {self.root} is not writable: {exc}"
        return None

    # -- queries -------------------------------------------------------------------

    def count(self) -> int:
        """Number of map files in the store (whichever process wrote them)."""
        try:
            names = os.listdir(self.maps_dir)
        except OSError:
            return 0
        return sum(1 for n in names
                   if n.endswith(_SUFFIX) and MAP_ID_RE.fullmatch(n.removesuffix(_SUFFIX)))

    def list(self) -> list[MapMeta]:
        """Metadata of every intact map, oldest first."""
        try:
            names = sorted(os.listdir(self.maps_dir))
        except OSError as exc:
            raise StoreUnavailable(f"cannot list the map store: {exc}") from exc
        found: list[MapMeta] = []
        on_disk = set()
        for name in names:
            map_id = name.removesuffix(_SUFFIX)
            if not name.endswith(_SUFFIX) or not MAP_ID_RE.fullmatch(map_id):
                continue
            on_disk.add(map_id)
            with suppress(MapNotFound):
                found.append(self.get(map_id))
        with self._index_lock:
            for gone in set(self._index) - on_disk:
                del self._index[gone]
        found.sort(key=lambda m: (m.created_at, m.map_id))
        return found

    def get(self, map_id: str) -> MapMeta:
        """Metadata of ``map_id``; raises :class:`MapNotFound` if absent or corrupt."""
        return self._verified(map_id).meta

    def payload_sha256(self, map_id: str) -> str:
        """The checksum of the stored map's payload (its content's version)."""
        return self._verified(map_id).payload_sha256

    def exists(self, map_id: str) -> bool:
        """Whether an intact entry ``map_id`` is stored."""
        try:
            self._verified(map_id)
        except MapNotFound:
            return False
        return True

    def load_arrays(self, map_id: str) -> tuple[MapMeta, dict[str, np.ndarray]]:
        """Metadata and arrays of ``map_id``, checksum verified; never unpickles."""
        entry = self._verified(map_id)
        path = self._path(map_id)
        inode = entry.stat_key[0]
        try:
            with open(path, "rb") as f:
                inode = os.fstat(f.fileno()).st_ino
                if _stat_key(os.fstat(f.fileno())) != entry.stat_key:
                    entry = self._verify_open_file(map_id, f)
                f.seek(entry.payload_offset)
                payload = bytearray(entry.payload_bytes)  # writable: the arrays are views
                if f.readinto(payload) != entry.payload_bytes:
                    raise CorruptEntry("payload truncated")
        except FileNotFoundError:
            self._forget(map_id)
            raise MapNotFound(f"map {map_id} not found", {"map_id": map_id}) from None
        except CorruptEntry as exc:
            self._quarantine(map_id, str(exc), inode)
            raise _corrupt_error(map_id) from None
        if hashlib.sha256(payload).hexdigest() != entry.payload_sha256:
            self._quarantine(map_id, "payload checksum mismatch", inode)
            raise _corrupt_error(map_id)
        try:
            arrays = _archive_arrays(payload)
        except (ValueError, OSError, KeyError, zipfile.BadZipFile) as exc:
            self._quarantine(map_id, f"payload is not a valid array archive: {exc}", inode)
            raise _corrupt_error(map_id) from None
        return entry.meta, arrays

    # -- mutations -----------------------------------------------------------------

    @contextmanager
    def lock(self, map_id: str) -> Iterator[None]:
        """Serialise writers of one id, in this process and in every other one sharing the
        directory (two identical uploads store the map once).  Re-entrant in a thread."""
        lock = self._id_lock(map_id)
        with lock.thread:
            if lock.depth == 0:
                lock.fd = self._lock_file(map_id)
            lock.depth += 1
            try:
                yield
            finally:
                lock.depth -= 1
                if lock.depth == 0 and lock.fd is not None:
                    os.close(lock.fd)  # releases the flock
                    lock.fd = None

    def _id_lock(self, map_id: str) -> _IdLock:
        with self._index_lock:
            return self._id_locks.setdefault(map_id, _IdLock())

    def _lock_file(self, map_id: str) -> int:
        """Open and flock the lock file of ``map_id`` (blocks while another process, or
        another thread writing an id of the same file, holds it)."""
        stripe = int(_check_id(map_id)[2:6], 16) % _LOCK_STRIPES
        path = self.locks_dir / f"{stripe:02d}.lock"
        try:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except FileNotFoundError:
                self.locks_dir.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StoreUnavailable(f"cannot lock map {map_id}: {exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            os.close(fd)
            raise StoreUnavailable(f"cannot lock map {map_id}: {exc}") from exc
        return fd

    def put(self, meta: MapMeta, arrays: Mapping[str, np.ndarray]) -> None:
        """Store ``meta`` and ``arrays`` atomically under ``meta.map_id`` (replacing it)."""
        map_id = _check_id(meta.map_id)
        buffer = io.BytesIO()
        np.savez(buffer, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
        payload = buffer.getbuffer()
        header = json.dumps({
            "meta": meta.model_dump(mode="json"),
            "payload_bytes": len(payload),
            "payload_sha256": hashlib.sha256(payload).hexdigest(),
        }, sort_keys=True, separators=(",", ":")).encode()
        final = self._path(map_id)
        tmp = self.maps_dir / temporary_name()
        with self.lock(map_id):
            try:
                with open(tmp, "xb") as f:
                    write_header(f, _MAGIC, header)
                    f.write(payload)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, final)
                fsync_dir(self.maps_dir)
            except OSError as exc:
                with suppress(OSError):
                    tmp.unlink()
                raise StoreUnavailable(f"cannot write map {map_id}: {exc}") from exc
            self._forget(map_id)
            self._verified(map_id)

    def delete(self, map_id: str) -> None:
        """Remove ``map_id``; raises :class:`MapNotFound` if it is not stored."""
        self._verified(map_id)
        with self.lock(map_id):
            try:
                self._path(map_id).unlink()
            except FileNotFoundError:
                raise MapNotFound(f"map {map_id} not found", {"map_id": map_id}) from None
            except OSError as exc:
                raise StoreUnavailable(f"cannot delete map {map_id}: {exc}") from exc
            finally:
                self._forget(map_id)
            fsync_dir(self.maps_dir)

    # -- internals -----------------------------------------------------------------

    def _path(self, map_id: str) -> Path:
        return self.maps_dir / f"{_check_id(map_id)}{_SUFFIX}"

    def _forget(self, map_id: str) -> None:
        with self._index_lock:
            self._index.pop(map_id, None)

    def _verified(self, map_id: str) -> _Verified:
        path = self._path(map_id)
        try:
            key = _stat_key(os.stat(path))
        except FileNotFoundError:
            self._forget(map_id)
            raise MapNotFound(f"map {map_id} not found", {"map_id": map_id}) from None
        except OSError as exc:
            raise StoreUnavailable(f"cannot read map {map_id}: {exc}") from exc
        with self._index_lock:
            entry = self._index.get(map_id)
        if entry is not None and entry.stat_key == key:
            return entry
        with self._id_lock(map_id).thread:  # readers need no lock of other processes
            try:
                with open(path, "rb") as f:
                    entry = self._verify_open_file(map_id, f)
            except FileNotFoundError:
                self._forget(map_id)
                raise MapNotFound(f"map {map_id} not found", {"map_id": map_id}) from None
            except CorruptEntry as exc:
                self._quarantine(map_id, str(exc))
                raise _corrupt_error(map_id) from None
            except OSError as exc:
                raise StoreUnavailable(f"cannot read map {map_id}: {exc}") from exc
        with self._index_lock:
            self._index[map_id] = entry
        return entry

    def _verify_open_file(self, map_id: str, f: io.BufferedReader) -> _Verified:
        """Check magic, header checksum, size and payload checksum of an open entry."""
        key = _stat_key(os.fstat(f.fileno()))
        header = read_header(f, _MAGIC, _MAX_HEADER)
        try:
            doc = json.loads(header)
            meta = MapMeta.model_validate(doc["meta"])
            nbytes = int(doc["payload_bytes"])
            sha = str(doc["payload_sha256"])
        except (ValueError, KeyError, TypeError, ValidationError) as exc:
            raise CorruptEntry(f"unreadable header: {exc}") from None
        if meta.map_id != map_id:
            raise CorruptEntry(f"header names map {meta.map_id}")
        offset = f.tell()
        if key[1] != offset + nbytes:
            raise CorruptEntry(f"file is {key[1]} bytes, header says {offset + nbytes}")
        h = hashlib.sha256()
        remaining = nbytes
        while remaining:
            chunk = f.read(min(remaining, 1 << 20))
            if not chunk:
                raise CorruptEntry("payload truncated")
            h.update(chunk)
            remaining -= len(chunk)
        if h.hexdigest() != sha:
            raise CorruptEntry("payload checksum mismatch")
        return _Verified(key, meta, offset, nbytes, sha)

    def _quarantine(self, map_id: str, reason: str, inode: int | None = None) -> None:
        """Log a corrupt entry and move it aside so it is never served.

        With ``inode``, the file is moved only if it is still that file (a concurrent
        upload may have replaced it with a good one meanwhile).
        """
        log.error("map %s is corrupt (%s); moved to %s", map_id, reason, self.quarantine_dir)
        self._forget(map_id)
        if self._on_corrupt is not None:
            self._on_corrupt(map_id)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        with self.lock(map_id), suppress(OSError):
            if inode is not None and os.stat(self._path(map_id)).st_ino != inode:
                return
            os.replace(self._path(map_id),
                       self.quarantine_dir / f"{map_id}.{stamp}.{secrets.token_hex(2)}")
            fsync_dir(self.maps_dir)

    def _remove_stale_temporaries(self) -> None:
        for name in os.listdir(self.maps_dir):
            if not name.startswith(TMP_PREFIX):
                continue
            parts = name[len(TMP_PREFIX):].split("-")
            host = parts.pop(0) if parts and parts[0].startswith("h") else HOST_TAG
            try:
                pid, boot = int(parts[0]), parts[1]
            except (ValueError, IndexError):
                pid, boot = -1, ""
            if host != HOST_TAG:
                # another host's (or container's) writer: its pid cannot be checked here
                try:
                    age = time.time() - os.stat(self.maps_dir / name).st_mtime
                except OSError:
                    continue
                if age < _FOREIGN_STALE_S:
                    continue
            elif boot == BOOT_TAG and process_alive(pid):
                continue  # a writer of this very process
            elif boot != BOOT_TAG and pid != os.getpid() and process_alive(pid):
                continue  # possibly another live process sharing the directory
            log.warning("removing unfinished write %s", name)
            with suppress(OSError):
                (self.maps_dir / name).unlink()


class _IdLock:
    """The writer lock of one id in this process: a re-entrant thread lock, and the
    lock file's descriptor while a thread holds it (flock is per open file)."""

    def __init__(self) -> None:
        self.thread = threading.RLock()
        self.depth = 0
        self.fd: int | None = None


def _archive_arrays(payload: bytearray) -> dict[str, np.ndarray]:
    """The arrays of an ``np.savez`` archive held in ``payload``, never unpickled.

    An uncompressed member (what :meth:`MapStore.put` writes) is read in place: a view
    of ``payload`` (copied only where its data does not start at a multiple of its
    item size), with no second pass over it (the payload's checksum covers it); any
    other member goes through :func:`numpy.load`.
    """
    out: dict[str, np.ndarray] = {}
    view = memoryview(payload)
    with zipfile.ZipFile(io.BytesIO(payload)) as archive:
        for info in archive.infolist():
            name = info.filename.removesuffix(".npy")
            if info.compress_type != zipfile.ZIP_STORED:
                with archive.open(info) as member:
                    out[name] = np.lib.format.read_array(member, allow_pickle=False)
                continue
            local = bytes(view[info.header_offset:info.header_offset + 30])
            if len(local) < 30 or local[:4] != b"PK\x03\x04":
                raise ValueError(f"member {info.filename}: no local header")
            start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + \
                int.from_bytes(local[28:30], "little")
            head = io.BytesIO(view[start:start + min(info.file_size, 1 << 16)])
            version = np.lib.format.read_magic(head)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(head)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(head)
            if dtype.hasobject:
                raise ValueError(f"member {info.filename} holds objects")
            offset = start + head.tell()
            count = math.prod(shape)
            if offset + count * dtype.itemsize > start + info.file_size:
                raise ValueError(f"member {info.filename} is shorter than its header says")
            array = np.frombuffer(payload, dtype=dtype, count=count, offset=offset)
            if offset % max(dtype.alignment, 1):
                array = array.copy()
            out[name] = array.reshape(shape, order="F" if fortran else "C")
    return out


def _corrupt_error(map_id: str) -> MapNotFound:
    return MapNotFound(
        f"map {map_id} failed its integrity check and was set aside; upload it again",
        {"map_id": map_id, "reason": "corrupt"},
    )


def _check_id(map_id: str) -> str:
    if not MAP_ID_RE.fullmatch(map_id):
        raise MapNotFound(f"map {map_id!r} not found (ids look like m_1f3a9c0d2b4e)",
                          {"map_id": map_id[:64]})
    return map_id


def _stat_key(st: os.stat_result) -> tuple[int, int, int]:
    return (st.st_ino, st.st_size, st.st_mtime_ns)
