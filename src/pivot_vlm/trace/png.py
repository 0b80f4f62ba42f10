"""A fast lossless PNG writer for a trace's ``input.png`` and ``answer.png``.

Pillow's PNG encoder tries every row filter on every row (adaptive filtering), which costs
about as much as the compression itself; here each row gets the "up" filter (a numpy
subtraction) and zlib at level 1, so the file is about as small and written in half the time.
The pixels are the same; only 8-bit ``L``, ``LA``, ``RGB`` and ``RGBA`` images without
metadata Pillow would write (an ICC profile, a transparent colour) take this path, any
other image is saved by Pillow."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

__all__ = ["save_png"]

_COLOUR_TYPE = {"L": 0, "LA": 4, "RGB": 2, "RGBA": 6}
_INFO_WRITTEN = ("icc_profile", "transparency", "exif", "dpi", "gamma", "srgb")
_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bytes(image: Image.Image) -> bytes | None:
    """``image`` as PNG, or None where this writer does not take it (Pillow then saves it)."""
    colour = _COLOUR_TYPE.get(image.mode)
    if colour is None or any(key in image.info for key in _INFO_WRITTEN):
        return None
    width, height = image.size
    if width == 0 or height == 0:
        return None
    rows = np.asarray(image, dtype=np.uint8).reshape(height, -1)
    raw = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    raw[:, 0] = 2  # the "up" filter: each byte less the one above it (the first row: itself)
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # uint8: wraps modulo 256, as PNG's does
    header = struct.pack(">IIBBBBB", width, height, 8, colour, 0, 0, 0)
    return b"".join(
        (
            _SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"IDAT", zlib.compress(raw.tobytes(), 1)),
            _chunk(b"IEND", b""),
        )
    )


def save_png(image: Image.Image, path: str | Path) -> None:
    """Write ``image`` losslessly to ``path`` as PNG."""
    data = png_bytes(image)
    if data is None:
        image.save(path, format="PNG", compress_level=1)
    else:
        Path(path).write_bytes(data)
