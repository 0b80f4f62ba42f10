"""Loading images: any file, bytes, Pillow image or numpy array becomes one RGB Pillow image.

Everything downstream (sampling, drawing marks, encoding for the VLM) works on RGB images in
*display* coordinates: :func:`load_image` applies the EXIF orientation tag, so pixel (x, y) of
the result is pixel (x, y) of the image as a viewer shows it, not as the sensor stored it.

Bad input fails early with one :class:`~pivot_vlm.errors.ImageError` line that names the
source. Decompression bombs are refused from the header, before any pixel is decoded, and
without touching Pillow's global settings (``MAX_IMAGE_PIXELS``, ``LOAD_TRUNCATED_IMAGES``).
"""

from __future__ import annotations

import io
import os
import struct
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from pivot_vlm.errors import ConfigError, ImageError, ImageWarning, one_line

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "DEFAULT_MAX_SIDE",
    "ImageSource",
    "LoadedImage",
    "downscale",
    "load_image",
    "load_source",
    "plain_png",
    "to_rgb",
]

DEFAULT_MAX_PIXELS = 50_000_000
# The longest side an image is sent at unless asked otherwise: what hosted VLMs resize to
# anyway (Anthropic's limit), so marks stay sharp and answers map back exactly.
DEFAULT_MAX_SIDE = 1568
"""Largest width × height :func:`load_image` accepts unless told otherwise."""


@dataclass(frozen=True)
class LoadedImage:
    """An image as :func:`load_image` makes it, and ``png``: the PNG file it was decoded from
    when that file is exactly these pixels and nothing more (:func:`plain_png`), else None.
    The file can then stand for the image byte for byte, without encoding it again."""

    image: Image.Image
    png: bytes | None = None


ImageSource = str | os.PathLike[str] | bytes | Image.Image | np.ndarray | LoadedImage

_WHITE = (255, 255, 255)
_ORIENTATION_TAG = 0x0112
_ALPHA_MODES = frozenset({"RGBA", "RGBa", "LA", "La", "PA"})


def load_image(source: ImageSource, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> Image.Image:
    """Return ``source`` as a new, fully decoded RGB image in display orientation.

    ``source`` is a path, the bytes of an encoded image, a Pillow image (never modified), a
    numpy array (H×W, H×W×1, H×W×3 or H×W×4; uint8, uint16, bool, other integers within
    0–255, or floats within [0, 1]) or a :class:`LoadedImage`.

    Conversions: transparency is composited over white; 16-bit greys are scaled by 1/257
    (65535 → 255); 32-bit integer ('I') and float ('F') images are min–max normalised to
    0–255; palette, 1-bit, CMYK and other modes go through Pillow's conversion. The EXIF
    orientation tag is applied (``ImageOps.exif_transpose``), so coordinates are those of the
    image as displayed.

    Raises ``ImageError`` (one line, naming the source) for a missing, empty, unreadable,
    non-image, truncated or zero-sized image, or one with more than ``max_pixels`` pixels;
    the pixel count is checked from the header before decoding. Raises ``ConfigError`` when
    ``max_pixels`` is not a positive integer.
    """
    return _load_checked(source, max_pixels).image


def load_source(source: ImageSource, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> LoadedImage:
    """:func:`load_image`'s image with, when ``source`` is such a PNG (its bytes, a path to it
    or a :class:`LoadedImage` that has them), the PNG's bytes: a run's trace keeps them as its
    input image instead of encoding the image again. Raises as :func:`load_image` does."""
    return _load_checked(source, max_pixels)


def _load_checked(source: ImageSource, max_pixels: int) -> LoadedImage:
    if isinstance(max_pixels, bool) or not isinstance(max_pixels, int) or max_pixels < 1:
        raise ConfigError(f"max_pixels must be an integer >= 1, got {max_pixels!r}")
    with warnings.catch_warnings(record=True) as caught:  # Pillow warns once per bad tag
        warnings.simplefilter("always", UserWarning)
        loaded = _load(source, max_pixels)
    noted = [w for w in caught if not issubclass(w.category, Image.DecompressionBombWarning)]
    if noted:
        more = f" (and {len(noted) - 1} more)" if len(noted) > 1 else ""
        warnings.warn(
            f"image {_name(source)}: {one_line(noted[-1].message)}{more}; the pixels are used",
            ImageWarning,
            stacklevel=3,
        )
    return loaded


def _name(source: ImageSource) -> str:
    if isinstance(source, str | os.PathLike):
        return str(source)
    if isinstance(source, Image.Image | LoadedImage):
        return "<PIL image>"
    return f"<{type(source).__name__}>"


def _load(source: ImageSource, max_pixels: int) -> LoadedImage:
    if isinstance(source, LoadedImage):
        image = _finish(source.image, "<PIL image>", max_pixels, copy=True)
        same = source.image.mode == "RGB" and image.size == source.image.size
        return LoadedImage(image, source.png if same else None)
    if isinstance(source, Image.Image):
        return LoadedImage(_finish(source, "<PIL image>", max_pixels, copy=True))
    if isinstance(source, np.ndarray):
        return LoadedImage(_from_array(source, max_pixels))
    if isinstance(source, bytes | bytearray | memoryview):
        data = bytes(source)
        if not data:
            raise ImageError("cannot load image <bytes>: no data (0 bytes)")
        image, png = _decode(io.BytesIO(data), "<bytes>", max_pixels)
        return LoadedImage(image, data if png and plain_png(data, image.size) else None)
    if isinstance(source, str | os.PathLike):
        return _load_path(Path(source), max_pixels)
    raise ImageError(
        f"cannot load image: unsupported source type {type(source).__name__} "
        "(expected a path, bytes, PIL.Image.Image, numpy.ndarray or LoadedImage)"
    )


def downscale(img: Image.Image, max_side: int | None) -> tuple[Image.Image, float]:
    """``img`` shrunk once so its longer side is at most ``max_side`` (None: never), and the
    factor (sent pixels per original pixel) that maps answers back."""
    w, h = img.size
    if max_side is None or max(w, h) <= max_side:
        return img, 1.0
    scale = max_side / max(w, h)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return img.resize(size, Image.Resampling.BICUBIC), scale


def to_rgb(image: Image.Image) -> Image.Image:
    """Convert ``image`` of any mode to RGB the way :func:`load_image` does (no EXIF step).

    Returns ``image`` itself when it is already RGB; otherwise a new image.
    """
    mode = image.mode
    if mode == "RGB":
        return image
    if mode in _ALPHA_MODES or "transparency" in image.info:
        rgba = image.convert("RGBA")
        out = Image.new("RGB", rgba.size, _WHITE)
        out.paste(rgba, mask=rgba.getchannel("A"))
        return out
    if mode.startswith("I;16"):
        grey = np.asarray(image).astype(np.uint32)
        return _grey_to_rgb(((grey + 128) // 257).astype(np.uint8))
    if mode in ("I", "F"):
        return _grey_to_rgb(_min_max_to_uint8(np.asarray(image)))
    try:
        return image.convert("RGB")
    except (ValueError, OSError) as exc:
        raise ImageError(f"cannot convert image mode {mode!r} to RGB: {one_line(exc)}") from exc


def _load_path(path: Path, max_pixels: int) -> LoadedImage:
    name = str(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise ImageError(f"cannot load image {name}: file not found") from None
    except OSError as exc:
        raise ImageError(f"cannot load image {name}: {one_line(exc)}") from exc
    if path.is_dir():
        raise ImageError(f"cannot load image {name}: is a directory")
    if size == 0:
        raise ImageError(f"cannot load image {name}: file is empty (0 bytes)")
    try:
        with path.open("rb") as fp:
            image, png = _decode(fp, name, max_pixels)
            if not png:
                return LoadedImage(image)
            fp.seek(0)
            data = fp.read()  # the file just decoded, from the same handle
            return LoadedImage(image, data if plain_png(data, image.size) else None)
    except OSError as exc:  # opening or reading the file itself failed
        raise ImageError(f"cannot load image {name}: {one_line(exc)}") from exc


def _decode(fp: IO[bytes], name: str, max_pixels: int) -> tuple[Image.Image, bool]:
    """Open from a binary stream, check the header's size, then decode the first frame;
    also whether the stream is a PNG."""
    with warnings.catch_warnings():
        # Our own max_pixels check (below, from the header) is the limit; Pillow's warning
        # would only duplicate it. Its hard DecompressionBombError is still reported.
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            img = Image.open(fp)
        except Image.DecompressionBombError as exc:
            raise ImageError(f"cannot load image {name}: too large ({one_line(exc)})") from None
        except UnidentifiedImageError:
            raise ImageError(
                f"cannot load image {name}: not an image (unknown format or corrupt header)"
            ) from None
        except Exception as exc:  # corrupt headers surface as many exception types
            raise ImageError(
                f"cannot load image {name}: corrupt header ({one_line(exc)})"
            ) from None
        with img:
            _check_size(img.size, name, max_pixels)
            try:
                img.load()
            except Image.DecompressionBombError as exc:
                raise ImageError(f"cannot load image {name}: too large ({one_line(exc)})") from None
            except Exception as exc:
                raise ImageError(
                    f"cannot load image {name}: truncated or corrupt data ({one_line(exc)})"
                ) from None
            # copy=True: the result must not share this (about to be closed) image's object.
            return _finish(img, name, max_pixels, copy=True), img.format == "PNG"


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The ancillary chunks a plain PNG may hold: neither changes its pixels or how they are shown
# (sRGB is what a viewer assumes of an untagged image; pHYs is the print size).
_PNG_NEUTRAL = frozenset({b"pHYs", b"sRGB"})


def plain_png(data: bytes, size: tuple[int, int]) -> bool:
    """Whether ``data`` is a well-formed PNG of ``size`` that is 8-bit RGB pixels and nothing
    more: one frame, not interlaced, every chunk's CRC right, its compressed pixels complete,
    nothing after IEND, and no other chunk than pHYs or sRGB (no transparency, colour profile,
    gamma, text, EXIF or XMP). Any decoder reads such a file as the same pixels."""
    if not data.startswith(_PNG_SIGNATURE):
        return False
    pos, inflate = len(_PNG_SIGNATURE), zlib.decompressobj()
    expected = raw = 0  # the bytes of filtered rows the header says, and inflated so far
    while pos + 12 <= len(data):
        (length,) = struct.unpack_from(">I", data, pos)
        kind, start = data[pos + 4 : pos + 8], pos + 8
        end = start + length
        if end + 4 > len(data):
            return False
        body = memoryview(data)[start:end]
        if zlib.crc32(body, zlib.crc32(kind)) != struct.unpack_from(">I", data, end)[0]:
            return False
        pos = end + 4
        if not expected:  # the first chunk: IHDR
            if kind != b"IHDR" or length != 13:
                return False
            width, height, *rest = struct.unpack(">IIBBBBB", body)
            if (width, height) != size or rest != [8, 2, 0, 0, 0]:
                return False
            expected = height * (1 + 3 * width)  # a filter byte, then RGB, per row
        elif kind == b"IDAT":
            try:  # at most one byte more than the header says, however much is packed
                raw += len(inflate.decompress(body, expected + 1 - raw))
            except zlib.error:
                return False
            if inflate.unconsumed_tail:
                return False  # more pixels than the header says
        elif kind == b"IEND":
            return pos == len(data) and inflate.eof and not inflate.unused_data and raw == expected
        elif kind not in _PNG_NEUTRAL:
            return False
    return False


def _finish(img: Image.Image, name: str, max_pixels: int, *, copy: bool) -> Image.Image:
    """Check size, decode if lazy, apply EXIF orientation, convert to RGB; always a new image."""
    _check_size(img.size, name, max_pixels)
    try:
        img.load()
    except Exception as exc:
        raise ImageError(
            f"cannot load image {name}: truncated or corrupt data ({one_line(exc)})"
        ) from None
    try:
        orientation = img.getexif().get(_ORIENTATION_TAG, 1)
    except Exception:  # a malformed EXIF block should not make the pixels unusable
        orientation = 1
    if orientation not in (1, None):
        img = ImageOps.exif_transpose(img)  # a new image
        copy = False
        _check_size(img.size, name, max_pixels)
    out = to_rgb(img)
    if out is img and copy:
        out = img.copy()
    if out.info:
        out.info = {}  # keep no stale EXIF orientation, ICC profile or transparency key
    _check_size(out.size, name, max_pixels)
    return out


def _from_array(array: np.ndarray, max_pixels: int) -> Image.Image:
    name = "<numpy array>"
    arr = array
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ImageError(
            f"cannot load image {name}: shape {array.shape} is not H×W, H×W×1, H×W×3 or H×W×4"
        )
    _check_size((arr.shape[1], arr.shape[0]), name, max_pixels)
    arr = np.ascontiguousarray(_array_to_uint8(arr, name))
    return to_rgb(Image.fromarray(arr))


def _array_to_uint8(arr: np.ndarray, name: str) -> np.ndarray:
    kind = arr.dtype.kind
    if arr.dtype == np.uint8:
        return arr
    if kind == "b":
        return arr.astype(np.uint8) * np.uint8(255)
    if arr.dtype == np.uint16:
        return ((arr.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if kind in "iu":
        lo, hi = int(arr.min()), int(arr.max())
        if lo < 0 or hi > 255:
            raise ImageError(
                f"cannot load image {name}: {arr.dtype} values must lie in 0..255 "
                f"(got {lo}..{hi}); pass uint8, uint16 or floats in [0, 1]"
            )
        return arr.astype(np.uint8)
    if kind == "f":
        if not np.isfinite(arr).all():
            raise ImageError(f"cannot load image {name}: float array contains NaN or infinity")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0.0 or hi > 1.0:
            raise ImageError(
                f"cannot load image {name}: float values must lie in [0, 1] (got {lo:g}..{hi:g})"
            )
        return np.rint(arr.astype(np.float32) * 255.0).astype(np.uint8)
    raise ImageError(f"cannot load image {name}: unsupported dtype {arr.dtype}")


def _min_max_to_uint8(values: np.ndarray) -> np.ndarray:
    """Stretch to 0..255 (NaN → 0); a constant image becomes black."""
    v = values.astype(np.float64)
    finite = np.isfinite(v)
    if not finite.any():
        return np.zeros(v.shape, np.uint8)
    lo, hi = float(v[finite].min()), float(v[finite].max())
    if hi <= lo:
        return np.zeros(v.shape, np.uint8)
    out = np.rint((v - lo) * (255.0 / (hi - lo)))
    return np.where(finite, out, 0.0).astype(np.uint8)


def _grey_to_rgb(grey: np.ndarray) -> Image.Image:
    return Image.fromarray(np.ascontiguousarray(grey)).convert("RGB")


def _check_size(size: tuple[int, int], name: str, max_pixels: int) -> None:
    width, height = size
    if width <= 0 or height <= 0:
        raise ImageError(f"cannot load image {name}: zero-size image ({width}×{height})")
    if width * height > max_pixels:
        raise ImageError(
            f"cannot load image {name}: too large ({width}×{height} = {width * height} pixels "
            f"> max_pixels {max_pixels}); possible decompression bomb"
        )
