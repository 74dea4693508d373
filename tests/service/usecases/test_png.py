"""The palette PNG encoder: what Pillow decodes is what was encoded."""

from __future__ import annotations

import io
import zlib

import numpy as np
import pytest
from PIL import Image

from service.usecases.png import encode_indexed


def palette(n: int, rng: np.random.Generator) -> np.ndarray:
    colours = rng.integers(0, 256, (n, 4)).astype(np.uint8)
    colours[1:, 3] = 255
    colours[0, 3] = 0  # index 0 transparent, as the hillshade's
    return colours


@pytest.mark.parametrize(("rows", "cols"), [(1, 1), (3, 700), (2500, 1001), (4096, 333)])
def test_the_decoded_picture_is_the_encoded_one(rows: int, cols: int) -> None:
    rng = np.random.default_rng(rows * cols)
    colours = palette(256, rng)
    index = rng.integers(0, 256, (rows, cols)).astype(np.uint8)
    index[: rows // 2] = 7  # runs as well as noise
    data = encode_indexed(index, colours, threads=2)
    picture = Image.open(io.BytesIO(data))
    assert picture.mode == "P" and picture.size == (cols, rows)
    assert np.array_equal(np.asarray(picture), index)
    assert np.array_equal(np.asarray(picture.convert("RGBA")), colours[index])
    assert encode_indexed(index, colours, threads=1) == data  # the pieces do not depend on it


def test_the_stream_is_one_valid_zlib_stream_in_several_pieces() -> None:
    index = np.random.default_rng(1).integers(0, 60, (3000, 1024)).astype(np.uint8)
    data = encode_indexed(index, palette(60, np.random.default_rng(2)))
    at = data.index(b"IDAT")
    length = int.from_bytes(data[at - 4:at], "big")
    stream = data[at + 4:at + 4 + length]
    raw = zlib.decompress(stream)  # checks the Adler-32 of all the rows
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(3000, 1025)
    assert (rows[:, 0] == 0).all() and np.array_equal(rows[:, 1:], index)
    assert b"tRNS" in data


def test_an_opaque_palette_has_no_transparency_and_bad_input_is_refused() -> None:
    colours = palette(4, np.random.default_rng(3))
    colours[:, 3] = 255
    data = encode_indexed(np.zeros((2, 2), dtype=np.uint8), colours)
    assert b"tRNS" not in data and Image.open(io.BytesIO(data)).size == (2, 2)
    with pytest.raises(ValueError, match="picture"):
        encode_indexed(np.zeros((0, 3), dtype=np.uint8), colours)
