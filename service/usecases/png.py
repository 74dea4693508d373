"""PNG encoding of palette pictures, compressed in parallel pieces.

A PNG's pixels are one zlib stream (split over ``IDAT`` chunks as the writer likes).
The rows are cut into a few pieces, each compressed as raw deflate on its own thread
(zlib releases the GIL) and ended with a sync flush, which closes its last block on
a byte boundary; the pieces then join into one valid deflate stream (what pigz
does), behind the zlib header and followed by the Adler-32 of all the rows.  Every
row has filter type 0 (none): a palette picture's indices are not magnitudes, and
the other filters only cost time on them.  Each piece forgets the window of the one
before it, which costs a few hundred bytes a piece.
"""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import NDArray

__all__ = ["encode_indexed"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PIECE_BYTES = 1 << 20  # rows per piece: about this many bytes of them


def encode_indexed(index: NDArray[np.uint8], palette: NDArray[np.uint8], *, level: int = 1,
                   threads: int = 2) -> bytes:
    """A palette PNG of ``index``.

    Parameters
    ----------
    index : (rows, cols) uint8
        Palette indices, row 0 at the top.
    palette : (K, 4) uint8
        RGBA colour of each index (K <= 256); an alpha below 255 is written as the
        picture's transparency (``tRNS``).
    level : int
        zlib level of every piece (1: fastest).
    threads : int
        Pieces compressed side by side.

    Returns
    -------
    bytes
        The PNG file.
    """
    rows, cols = index.shape
    if rows < 1 or cols < 1 or not 1 <= len(palette) <= 256:
        raise ValueError(f"cannot encode a {rows} x {cols} picture of {len(palette)} colours")
    raw = np.zeros((rows, cols + 1), dtype=np.uint8)  # a filter byte (0) before each row
    raw[:, 1:] = index
    per_piece = max(1, _PIECE_BYTES // (cols + 1))
    pieces = [raw[r:r + per_piece] for r in range(0, rows, per_piece)]

    def deflate(k: int) -> bytes:
        packer = zlib.compressobj(level, zlib.DEFLATED, -15)
        last = k == len(pieces) - 1
        return packer.compress(pieces[k].data) + packer.flush(
            zlib.Z_FINISH if last else zlib.Z_SYNC_FLUSH)

    if threads > 1 and len(pieces) > 1:
        with ThreadPoolExecutor(max_workers=min(threads, len(pieces))) as run:
            parts = list(run.map(deflate, range(len(pieces))))
    else:
        parts = [deflate(k) for k in range(len(pieces))]
    stream = b"".join([b"\x78\x01", *parts, struct.pack(">I", zlib.adler32(raw.data))])
    alpha = np.asarray(palette[:, 3], dtype=np.uint8)
    opaque_from = len(alpha)
    while opaque_from > 0 and alpha[opaque_from - 1] == 255:
        opaque_from -= 1
    chunks = [_chunk(b"IHDR", struct.pack(">IIBBBBB", cols, rows, 8, 3, 0, 0, 0)),
              _chunk(b"PLTE", np.ascontiguousarray(palette[:, :3], dtype=np.uint8).tobytes())]
    if opaque_from:
        chunks.append(_chunk(b"tRNS", alpha[:opaque_from].tobytes()))
    chunks += [_chunk(b"IDAT", stream), _chunk(b"IEND", b"")]
    return b"".join([_SIGNATURE, *chunks])


def _chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC-32 of type and data."""
    return b"".join([struct.pack(">I", len(data)), kind, data,
                     struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))])
