"""Framed files and atomic writes: the helpers the map store and the prepared files share.

A framed file starts with a format magic, its header's length (4 bytes, big-endian),
the header and the header's sha256; the payload follows.  A write in flight has a
:func:`temporary_name` (never listed) that tells which host, process and process start
wrote it, so a dead writer's file can be removed at the next start; a rename over the
final name and :func:`fsync_dir` make it durable.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import socket
import struct
from pathlib import Path
from typing import BinaryIO

__all__ = ["BOOT_TAG", "HOST_TAG", "TMP_PREFIX", "CorruptEntry", "fsync_dir", "process_alive",
           "read_header", "temporary_name", "write_header"]

_HLEN = struct.Struct(">I")
_DIGEST = 32
TMP_PREFIX = ".tmp-"
"""How the name of a write in flight starts."""
BOOT_TAG = secrets.token_hex(4)
"""Tells this process's temporary files from those of a dead process with the same pid."""
HOST_TAG = "h" + hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
"""The host a temporary file was written on: a pid means nothing on another host (or in
another container sharing the volume)."""


class CorruptEntry(Exception):
    """A stored entry failed a structural or checksum check."""


def write_header(f: BinaryIO, magic: bytes, header: bytes) -> None:
    """Write a file's framing: ``magic``, the header's length (4 bytes, big-endian), the
    header and its sha256 (the payload follows)."""
    f.write(magic + _HLEN.pack(len(header)) + header + hashlib.sha256(header).digest())


def read_header(f: BinaryIO, magic: bytes, max_header: int) -> bytes:
    """Read and check what :func:`write_header` wrote; the file is left at the payload.

    Raises :class:`CorruptEntry` on a wrong magic, a truncated or oversized header, or a
    header checksum mismatch.
    """
    head = f.read(len(magic) + _HLEN.size)
    if len(head) != len(magic) + _HLEN.size or not head.startswith(magic):
        raise CorruptEntry("bad magic or truncated header")
    (hlen,) = _HLEN.unpack(head[len(magic):])
    if hlen > max_header:
        raise CorruptEntry("header length out of range")
    header = f.read(hlen)
    if len(header) != hlen or hashlib.sha256(header).digest() != f.read(_DIGEST):
        raise CorruptEntry("header checksum mismatch")
    return header


def temporary_name() -> str:
    """A fresh name for a write in flight (never listed; a dead writer's is removed at
    the next start): host, pid and boot tags tell whose it is across replicas."""
    return f"{TMP_PREFIX}{HOST_TAG}-{os.getpid()}-{BOOT_TAG}-{secrets.token_hex(8)}"


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this host (one of another user counts)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fsync_dir(path: Path) -> None:
    """Make a rename or an unlink in directory ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
