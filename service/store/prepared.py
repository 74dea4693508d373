"""Prepared solver arrays kept beside each stored map, so a restart loads instead of rebuilding.

Layout: ``prepared/m_<12 hex>.prep`` under the data directory, one per stored map::

    b"SFPPRE2\\n"                   8 bytes, format magic
    header length                   4 bytes, big-endian
    header                          JSON: {"map_id", "map_sha256", "arrays": [[name, dtype,
                                    shape, offset, nbytes], ...], "payload_bytes",
                                    "payload_blake3"}
    sha256(header)                  32 bytes
    payload                         the arrays' raw bytes, from a page boundary of the
                                    file (the header ends in blanks to get there), each
                                    array at an 8-byte boundary

The header names the map payload's checksum it was computed from, so a prepared file
never outlives its map's content.  A write in flight is a ``.tmp-`` file in the same
folder; one left by a killed process is removed at the next start once it is an hour
old (another replica may still be writing a younger one).  Writes are atomic like the
map store's (a temporary name in the same directory, fsync, rename, fsync of the
directory); a reader verifies
the header checksum, the size and the payload checksum, and a file that fails any
check is deleted and reported absent: the caller rebuilds it (so is a file of an
earlier format).  Arrays are plain numbers read with ``np.frombuffer``, never
unpickled.

The payload's checksum is BLAKE3, a cryptographic hash like the map store's SHA-256
but five times faster here: a 1M-vertex map's 650 MB are checked in 0.13 s instead of
0.63 s, which is most of a restart's first route.
"""

from __future__ import annotations

import json
import logging
import mmap
import os
import time
from collections.abc import Mapping
from contextlib import suppress
from pathlib import Path
from typing import Any

import numpy as np
from blake3 import blake3
from numpy.typing import NDArray

from service.store.files import (
    CorruptEntry,
    fsync_dir,
    read_header,
    temporary_name,
    write_header,
)
from service.store.maps import MAP_ID_RE, MapStore

__all__ = ["PreparedStore"]

log = logging.getLogger("surfplan.prepared")

_MAGIC = b"SFPPRE2\n"
_SUFFIX = ".prep"
_MAX_HEADER = 1 << 22
_ALIGN = 8
_PAGE = 4096  # where the payload starts in the file, so that mapped arrays are aligned


class PreparedStore:
    """Prepared arrays of the maps in ``store``, one file per map.

    Parameters
    ----------
    store : MapStore
        The maps they belong to (its directory, and each map's payload checksum).
    """

    def __init__(self, store: MapStore) -> None:
        self._store = store
        self.dir = store.root / "prepared"

    def path(self, map_id: str) -> Path:
        return self.dir / f"{map_id}{_SUFFIX}"

    def remove_stale(self, older_than_s: float = 3600.0) -> None:
        """Remove writes in flight left by a killed process (older than an hour)."""
        with suppress(OSError):
            for entry in os.scandir(self.dir):
                if entry.name.startswith(".tmp-") and \
                        time.time() - entry.stat().st_mtime > older_than_s:
                    with suppress(OSError):
                        os.unlink(entry.path)

    def put(self, map_id: str, arrays: Mapping[str, NDArray[Any]]) -> bool:
        """Write the arrays of ``map_id`` atomically; False (logged) if the disk refused."""
        map_sha = self._store.payload_sha256(map_id)
        index: list[list[object]] = []
        chunks: list[memoryview] = []
        offset = 0
        for name, value in arrays.items():
            data = np.asarray(value, order="C")  # 0-d stays 0-d
            # the arrays' own bytes, not copies: a 1M-vertex map's are 650 MB, and
            # copying them holds the interpreter's lock from the requests beside it
            raw = data.reshape(-1).view(np.uint8).data
            pad = -len(raw) % _ALIGN
            index.append([name, data.dtype.str, list(data.shape), offset, len(raw)])
            chunks += [raw, memoryview(b"\0" * pad)]
            offset += len(raw) + pad
        h = blake3()
        for chunk in chunks:
            h.update(chunk)
        header = json.dumps({"map_id": map_id, "map_sha256": map_sha, "arrays": index,
                             "payload_bytes": offset, "payload_blake3": h.hexdigest()},
                            separators=(",", ":")).encode()
        # trailing blanks (still JSON) start the payload at a page boundary, so that the
        # reader can map the file and every array is aligned as numpy and numba want
        framed = len(_MAGIC) + 4 + len(header) + 32
        header += b" " * (-framed % _PAGE)
        tmp = self.dir / temporary_name()
        try:
            self.dir.mkdir(exist_ok=True)
            with open(tmp, "xb") as f:
                write_header(f, _MAGIC, header)
                for chunk in chunks:
                    f.write(chunk)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path(map_id))
            fsync_dir(self.dir)
        except OSError as exc:
            with suppress(OSError):
                tmp.unlink()
            log.warning("could not keep the prepared arrays of map %s: %s", map_id, exc)
            return False
        return True

    def load(self, map_id: str) -> dict[str, NDArray[Any]] | None:
        """The arrays of ``map_id``, checked; None when absent, stale or damaged (deleted)."""
        path = self.path(map_id)
        try:
            with open(path, "rb") as f:
                arrays = self._read(map_id, f, os.fstat(f.fileno()).st_size)
            with suppress(OSError):
                os.utime(path)  # used: first in recent()
            return arrays
        except FileNotFoundError:
            return None
        except (OSError, CorruptEntry, ValueError, KeyError, TypeError) as exc:
            log.warning("prepared arrays of map %s are unusable (%s); rebuilding them",
                        map_id, exc)
            self.delete(map_id)
            return None

    def recent(self) -> list[str]:
        """Map ids with a prepared file, the most recently written or loaded first."""
        found: list[tuple[float, str]] = []
        with suppress(OSError):
            for entry in os.scandir(self.dir):
                name = entry.name.removesuffix(_SUFFIX)
                if entry.name.endswith(_SUFFIX) and MAP_ID_RE.fullmatch(name):
                    with suppress(OSError):
                        found.append((entry.stat().st_mtime, name))
        return [name for _, name in sorted(found, reverse=True)]

    def delete(self, map_id: str) -> None:
        if not MAP_ID_RE.fullmatch(map_id):  # never a file name of ours
            return
        with suppress(FileNotFoundError):
            self.path(map_id).unlink()

    def _read(self, map_id: str, f: Any, size: int) -> dict[str, NDArray[Any]]:
        header = read_header(f, _MAGIC, _MAX_HEADER)
        doc = json.loads(header)
        if doc["map_id"] != map_id or doc["map_sha256"] != self._store.payload_sha256(map_id):
            raise ValueError("made for another version of the map")
        nbytes = int(doc["payload_bytes"])
        if size != f.tell() + nbytes:
            raise ValueError("file size does not match its header")
        start = f.tell()
        if start % _ALIGN:
            raise ValueError("payload not aligned")
        # mapped copy-on-write, not read: the arrays are the page cache's pages (no copy
        # into fresh memory, which cost as much as the checksum), writable like any array.
        # Files are only ever replaced by a rename, never truncated in place, so the
        # mapping stays whole while the arrays live.
        mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY)
        with suppress(AttributeError, OSError):
            mapped.madvise(mmap.MADV_WILLNEED)
        payload = np.frombuffer(mapped, dtype=np.uint8, count=nbytes, offset=start)
        if blake3(memoryview(mapped)[start:start + nbytes]).hexdigest() != doc["payload_blake3"]:
            raise ValueError("payload checksum mismatch")
        out: dict[str, NDArray[Any]] = {}
        for name, dtype, shape, offset, length in doc["arrays"]:
            kind = np.dtype(dtype)
            if kind.hasobject or offset + length > nbytes:
                raise ValueError(f"array {name} is out of range")
            out[name] = np.frombuffer(payload, dtype=kind, count=length // kind.itemsize,
                                      offset=offset).reshape(shape)
        return out
