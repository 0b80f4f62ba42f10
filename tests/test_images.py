"""Tests for pivot_vlm.prompting.images: loading every accepted input, refusing every bad one."""

from __future__ import annotations

import io
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image, ImageFile, PngImagePlugin

from pivot_vlm.errors import ConfigError, ImageError
from pivot_vlm.prompting.images import LoadedImage, load_image, load_source, plain_png, to_rgb


def _noise(size: tuple[int, int] = (64, 48), seed: int = 0) -> Image.Image:
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))


def _save(img: Image.Image, path: Path, fmt: str, **kw: object) -> Path:
    img.save(path, format=fmt, **kw)
    return path


def _patch_ihdr(png: bytes, width: int, height: int) -> bytes:
    """Rewrite the IHDR width/height (and its CRC) of a PNG."""
    assert png[12:16] == b"IHDR"
    data = struct.pack(">II", width, height) + png[24:29]
    crc = struct.pack(">I", zlib.crc32(b"IHDR" + data) & 0xFFFFFFFF)
    return png[:16] + data + crc + png[33:]


def _assert_one_line(exc: pytest.ExceptionInfo[BaseException], *parts: str) -> None:
    msg = str(exc.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg, msg


# --- accepted inputs -----------------------------------------------------------------------


def test_rgb_png_path_and_str_and_bytes(tmp_path: Path) -> None:
    src = _noise()
    path = _save(src, tmp_path / "a.png", "PNG")
    for source in (path, str(path), path.read_bytes()):
        out = load_image(source)
        assert out.mode == "RGB"
        assert out.size == src.size
        assert out.tobytes() == src.tobytes()


def test_pil_input_is_not_modified_and_result_is_a_new_image() -> None:
    src = _noise()
    before = src.tobytes()
    out = load_image(src)
    assert out is not src
    assert out.tobytes() == before
    out.putpixel((0, 0), (1, 2, 3))
    assert src.tobytes() == before


def test_grayscale_becomes_equal_channels(tmp_path: Path) -> None:
    grey = np.arange(256, dtype=np.uint8).reshape(16, 16)
    path = _save(Image.fromarray(grey), tmp_path / "g.png", "PNG")
    out = np.asarray(load_image(path))
    assert out.shape == (16, 16, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], grey)


def test_one_bit(tmp_path: Path) -> None:
    img = Image.new("1", (8, 4), 0)
    img.putpixel((3, 2), 1)
    out = load_image(_save(img, tmp_path / "b.png", "PNG"))
    assert out.getpixel((3, 2)) == (255, 255, 255)
    assert out.getpixel((0, 0)) == (0, 0, 0)


def test_rgba_is_composited_over_white(tmp_path: Path) -> None:
    arr = np.zeros((2, 3, 4), dtype=np.uint8)
    arr[0, 0] = (255, 0, 0, 0)  # fully transparent red -> white
    arr[0, 1] = (255, 0, 0, 255)  # opaque red
    arr[0, 2] = (0, 0, 0, 128)  # half-transparent black -> mid grey
    out = load_image(_save(Image.fromarray(arr), tmp_path / "t.png", "PNG"))
    assert out.mode == "RGB"
    assert out.getpixel((0, 0)) == (255, 255, 255)
    assert out.getpixel((1, 0)) == (255, 0, 0)
    grey = out.getpixel((2, 0))
    assert all(abs(c - 127) <= 1 for c in grey)


def test_la_is_composited_over_white() -> None:
    img = Image.new("LA", (2, 1), (0, 0))
    img.putpixel((1, 0), (0, 255))
    out = load_image(img)
    assert out.getpixel((0, 0)) == (255, 255, 255)
    assert out.getpixel((1, 0)) == (0, 0, 0)


def test_palette_with_transparency(tmp_path: Path) -> None:
    img = Image.new("P", (4, 4), 0)
    img.putpalette([0, 255, 0] + [255, 0, 0] + [0, 0, 0] * 254)
    img.putpixel((1, 1), 1)
    path = _save(img, tmp_path / "p.png", "PNG", transparency=0)
    with Image.open(path) as check:
        assert check.mode == "P" and "transparency" in check.info
    out = load_image(path)
    assert out.getpixel((0, 0)) == (255, 255, 255)  # transparent green -> white
    assert out.getpixel((1, 1)) == (255, 0, 0)


def test_palette_without_transparency(tmp_path: Path) -> None:
    img = Image.new("P", (2, 2), 0)
    img.putpalette([10, 20, 30] + [0, 0, 0] * 255)
    out = load_image(_save(img, tmp_path / "p.png", "PNG"))
    assert out.getpixel((1, 1)) == (10, 20, 30)


def test_cmyk(tmp_path: Path) -> None:
    img = Image.new("CMYK", (2, 1), (0, 0, 0, 0))
    img.putpixel((1, 0), (0, 0, 0, 255))
    out = load_image(_save(img, tmp_path / "c.jpg", "JPEG", quality=100))
    white, black = out.getpixel((0, 0)), out.getpixel((1, 0))
    assert all(c >= 250 for c in white)
    assert all(c <= 5 for c in black)


def test_sixteen_bit_png_scales_by_257(tmp_path: Path) -> None:
    arr = np.array([[0, 257 * 100, 65535, 128]], dtype=np.uint16)
    img = Image.fromarray(arr)
    assert img.mode == "I;16"
    out = load_image(_save(img, tmp_path / "s.png", "PNG"))
    assert [out.getpixel((x, 0))[0] for x in range(4)] == [0, 100, 255, 0]
    assert out.getpixel((2, 0)) == (255, 255, 255)


def test_sixteen_bit_big_endian() -> None:
    img = Image.new("I;16B", (2, 1), 0)
    img.putpixel((1, 0), 65535)
    out = load_image(img)
    assert out.getpixel((0, 0)) == (0, 0, 0)
    assert out.getpixel((1, 0)) == (255, 255, 255)


def test_32bit_int_and_float_are_min_max_normalised() -> None:
    ints = Image.fromarray(np.array([[-1000, 0, 1000]], dtype=np.int32))
    assert ints.mode == "I"
    out = load_image(ints)
    assert [out.getpixel((x, 0))[0] for x in range(3)] == [0, 128, 255]

    floats = Image.fromarray(np.array([[2.0, 3.0, 4.0]], dtype=np.float32))
    assert floats.mode == "F"
    out = load_image(floats)
    assert [out.getpixel((x, 0))[0] for x in range(3)] == [0, 128, 255]

    constant = Image.fromarray(np.full((2, 2), 7.0, dtype=np.float32))
    assert load_image(constant).getpixel((0, 0)) == (0, 0, 0)


def test_exif_orientation_is_applied(tmp_path: Path) -> None:
    arr = np.zeros((20, 40, 3), dtype=np.uint8)
    arr[:, :20] = (255, 0, 0)  # stored: left half red, right half black
    img = Image.fromarray(arr)
    exif = Image.Exif()
    exif[0x0112] = 6  # display rotated 90° clockwise
    path = _save(img, tmp_path / "rot.jpg", "JPEG", exif=exif.tobytes(), quality=95)
    out = load_image(path)
    assert out.size == (20, 40)  # displayed portrait
    top = np.asarray(out)[:20].astype(int)
    bottom = np.asarray(out)[20:].astype(int)
    assert top[..., 0].mean() > 200 and top[..., 1].mean() < 50  # the red half is on top
    assert bottom.mean() < 30
    assert 0x0112 not in out.getexif()


def test_exif_orientation_from_pil_input_does_not_modify_it() -> None:
    img = Image.new("RGB", (4, 2), (0, 0, 0))
    img.getexif()[0x0112] = 8
    out = load_image(img)
    assert out.size == (2, 4)
    assert img.size == (4, 2)


def test_a_plain_rgb_png_comes_with_its_own_bytes(tmp_path: Path) -> None:
    src = _noise()
    path = _save(src, tmp_path / "a.png", "PNG", pnginfo=None, dpi=(72, 72))
    data = path.read_bytes()
    for source in (path, str(path), data):
        loaded = load_source(source)
        assert loaded.png == data and loaded.image.tobytes() == src.tobytes()
    again = load_source(LoadedImage(src, data))  # kept, the image copied
    assert again.png == data and again.image is not src
    assert again.image.tobytes() == src.tobytes()
    tagged = _save(src, tmp_path / "s.png", "PNG", pnginfo=_chunks((b"sRGB", b"\0")))
    assert load_source(tagged).png == tagged.read_bytes()  # sRGB: what untagged means


def _png_16bit_rgb(width: int, height: int) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        return struct.pack(">I", len(body)) + kind + body + crc

    rows = b"".join(b"\0" + b"\x12\x34" * 3 * width for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, 16, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows))
            + chunk(b"IEND", b""))  # fmt: skip


def _chunks(*chunks: tuple[bytes, bytes]) -> PngImagePlugin.PngInfo:
    info = PngImagePlugin.PngInfo()
    for kind, body in chunks:
        info.add(kind, body)
    return info


def test_a_png_whose_file_is_not_its_pixels_comes_without_bytes(tmp_path: Path) -> None:
    src = _noise()
    exif = Image.Exif()
    exif[0x0112] = 6
    others = {
        "rgba": _save(src.convert("RGBA"), tmp_path / "a.png", "PNG"),
        "grey": _save(src.convert("L"), tmp_path / "l.png", "PNG"),
        "palette": _save(src.convert("P"), tmp_path / "p.png", "PNG"),
        "transparency": _save(src, tmp_path / "t.png", "PNG", transparency=(0, 0, 0)),
        "icc profile": _save(src, tmp_path / "c.png", "PNG", icc_profile=b"\0" * 128),
        "exif": _save(src, tmp_path / "e.png", "PNG", exif=exif.tobytes()),
        "jpeg": _save(src, tmp_path / "j.jpg", "JPEG"),
        "animated": _save(
            src, tmp_path / "n.png", "PNG", save_all=True, append_images=[_noise(seed=1)]
        ),
        "gamma": _save(src, tmp_path / "g.png", "PNG", pnginfo=_chunks((b"gAMA", b"\0\0\xb1\x8f"))),
        "text": _save(src, tmp_path / "x.png", "PNG", pnginfo=_chunks((b"tEXt", b"Comment\0hi"))),
    }
    plain = _save(src, tmp_path / "plain.png", "PNG").read_bytes()
    flipped = bytearray(plain)
    flipped[-13] ^= 0xFF  # the last IDAT's CRC (Pillow does not check it)
    others["bad crc"] = tmp_path / "crc.png"
    others["bad crc"].write_bytes(bytes(flipped))
    others["after IEND"] = tmp_path / "tail.png"
    others["after IEND"].write_bytes(plain + b"more")
    for name, path in others.items():
        loaded = load_source(path)
        assert loaded.png is None, name
        assert loaded.image.tobytes() == load_image(path).tobytes(), name
    assert plain_png(plain, src.size) and not plain_png(plain, (1, 1))
    deep = load_source(_png_16bit_rgb(5, 4))  # decodes as 8-bit RGB; the file has 16 bits
    assert deep.image.mode == "RGB" and deep.png is None
    assert load_source(src).png is None and load_source(np.asarray(src)).png is None


def test_numpy_inputs() -> None:
    grey = np.full((3, 5), 77, dtype=np.uint8)
    assert load_image(grey).getpixel((4, 2)) == (77, 77, 77)
    assert load_image(grey[:, :, None]).size == (5, 3)

    rgb = np.zeros((3, 5, 3), dtype=np.uint8)
    rgb[1, 2] = (1, 2, 3)
    out = load_image(rgb)
    assert out.size == (5, 3) and out.getpixel((2, 1)) == (1, 2, 3)

    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[0, 1] = (0, 0, 255, 255)
    out = load_image(rgba)
    assert out.getpixel((0, 0)) == (255, 255, 255)
    assert out.getpixel((1, 0)) == (0, 0, 255)

    u16 = np.array([[0, 65535]], dtype=np.uint16)
    assert load_image(u16).getpixel((1, 0)) == (255, 255, 255)

    f = np.array([[0.0, 0.5, 1.0]], dtype=np.float64)
    assert [load_image(f).getpixel((x, 0))[0] for x in range(3)] == [0, 128, 255]

    rgb_f = np.ones((2, 2, 3), dtype=np.float32)
    assert load_image(rgb_f).getpixel((0, 0)) == (255, 255, 255)

    b = np.array([[True, False]])
    assert load_image(b).getpixel((0, 0)) == (255, 255, 255)

    i64 = np.array([[0, 255]], dtype=np.int64)
    assert load_image(i64).getpixel((1, 0)) == (255, 255, 255)

    strided = np.zeros((4, 6, 3), dtype=np.uint8)[::2, ::2]
    assert load_image(strided).size == (3, 2)


@pytest.mark.parametrize(
    ("array", "needle"),
    [
        (np.zeros((2, 2, 2), dtype=np.uint8), "shape"),
        (np.zeros((2, 2, 3, 1), dtype=np.uint8), "shape"),
        (np.zeros(5, dtype=np.uint8), "shape"),
        (np.array([[0.0, 2.0]]), "[0, 1]"),
        (np.array([[np.nan, 0.5]]), "NaN"),
        (np.array([[-1, 3]], dtype=np.int32), "0..255"),
        (np.zeros((0, 4, 3), dtype=np.uint8), "zero-size"),
        (np.zeros((2, 2), dtype=np.complex64), "dtype"),
    ],
)
def test_bad_numpy_inputs(array: np.ndarray, needle: str) -> None:
    with pytest.raises(ImageError) as exc:
        load_image(array)
    _assert_one_line(exc, "<numpy array>", needle)


@settings(max_examples=30, deadline=None)
@given(
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    channels=st.sampled_from([None, 1, 3, 4]),
    dtype=st.sampled_from(["uint8", "uint16", "float32"]),
)
def test_any_valid_array_gives_rgb_of_same_size(
    h: int, w: int, channels: int | None, dtype: str
) -> None:
    shape = (h, w) if channels is None else (h, w, channels)
    rng = np.random.default_rng(h * 100 + w)
    if dtype == "float32":
        arr = rng.random(shape, dtype=np.float32)
    else:
        arr = rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype, endpoint=True)
    out = load_image(arr)
    assert out.mode == "RGB" and out.size == (w, h)


# --- refused inputs ------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.png"
    with pytest.raises(ImageError) as exc:
        load_image(path)
    _assert_one_line(exc, str(path), "not found")


def test_directory(tmp_path: Path) -> None:
    with pytest.raises(ImageError) as exc:
        load_image(tmp_path)
    _assert_one_line(exc, str(tmp_path), "directory")


def test_zero_size_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.png"
    path.write_bytes(b"")
    with pytest.raises(ImageError) as exc:
        load_image(path)
    _assert_one_line(exc, str(path), "empty")


def test_empty_bytes() -> None:
    with pytest.raises(ImageError) as exc:
        load_image(b"")
    _assert_one_line(exc, "<bytes>")


def test_text_file_named_png(tmp_path: Path) -> None:
    path = tmp_path / "fake.png"
    path.write_text("hello, I am not a picture\n")
    with pytest.raises(ImageError) as exc:
        load_image(path)
    _assert_one_line(exc, str(path), "not an image")


@pytest.mark.parametrize(("fmt", "suffix"), [("PNG", "png"), ("JPEG", "jpg")])
def test_truncated_file(tmp_path: Path, fmt: str, suffix: str) -> None:
    full = tmp_path / f"full.{suffix}"
    _save(_noise((128, 96)), full, fmt)
    data = full.read_bytes()
    cut = tmp_path / f"cut.{suffix}"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError) as exc:
        load_image(cut)
    _assert_one_line(exc, str(cut), "truncated")
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False


def test_truncated_header(tmp_path: Path) -> None:
    full = _save(_noise(), tmp_path / "full.png", "PNG").read_bytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(full[:20])
    with pytest.raises(ImageError) as exc:
        load_image(cut)
    _assert_one_line(exc, str(cut))


def _tiny_png() -> bytes:
    buf = io.BytesIO()
    Image.new("1", (1, 1)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize(
    ("width", "height"),
    [
        (100_000, 100_000),  # beyond Pillow's own hard limit (DecompressionBombError)
        (8_000, 8_000),  # 64 Mpx: over our 50 Mpx default, under Pillow's limit
    ],
)
def test_decompression_bomb_is_refused_before_decoding(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, width: int, height: int
) -> None:
    path = tmp_path / "bomb.png"
    path.write_bytes(_patch_ihdr(_tiny_png(), width, height))
    assert struct.unpack(">II", path.read_bytes()[16:24]) == (width, height)

    loads: list[object] = []
    real_load = ImageFile.ImageFile.load

    def spy(self: ImageFile.ImageFile) -> object:
        loads.append(self)
        return real_load(self)

    monkeypatch.setattr(ImageFile.ImageFile, "load", spy)
    max_before = Image.MAX_IMAGE_PIXELS
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no DecompressionBombWarning may escape
        with pytest.raises(ImageError) as exc:
            load_image(path)
    _assert_one_line(exc, str(path), "too large")
    assert loads == []  # refused from the header: no pixel was decoded
    assert Image.MAX_IMAGE_PIXELS == max_before


def test_max_pixels_limit() -> None:
    img = Image.new("RGB", (10, 10))
    assert load_image(img, max_pixels=100).size == (10, 10)
    with pytest.raises(ImageError) as exc:
        load_image(img, max_pixels=99)
    _assert_one_line(exc, "too large", "10×10")
    with pytest.raises(ImageError):
        load_image(np.zeros((10, 10), dtype=np.uint8), max_pixels=99)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "100"])
def test_max_pixels_must_be_positive_int(bad: object) -> None:
    with pytest.raises(ConfigError) as exc:
        load_image(Image.new("RGB", (1, 1)), max_pixels=bad)  # type: ignore[arg-type]
    _assert_one_line(exc, "max_pixels")


def test_zero_width_images(tmp_path: Path) -> None:
    with pytest.raises(ImageError) as exc:
        load_image(Image.new("RGB", (0, 5)))
    _assert_one_line(exc, "zero-size")

    path = tmp_path / "zero.png"
    path.write_bytes(_patch_ihdr(_tiny_png(), 0, 1))
    with pytest.raises(ImageError) as exc:
        load_image(path)
    _assert_one_line(exc, str(path))


def test_unsupported_source_type() -> None:
    with pytest.raises(ImageError) as exc:
        load_image(12345)  # type: ignore[arg-type]
    _assert_one_line(exc, "int")


def test_to_rgb_returns_rgb_input_itself() -> None:
    img = Image.new("RGB", (2, 2))
    assert to_rgb(img) is img
    assert to_rgb(Image.new("L", (2, 2), 9)).getpixel((0, 0)) == (9, 9, 9)
