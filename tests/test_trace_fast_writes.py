"""The trace's fast writers give what the slow ones did: PNG pixels, indented JSON text, and a
trace.json rewritten over a longer one keeps no tail of it."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pivot_vlm.trace.jsontext import dumps_indented
from pivot_vlm.trace.png import png_bytes, save_png
from pivot_vlm.trace.records import _preallocated


@pytest.mark.parametrize(
    ("mode", "shape"),
    [("L", (7, 5)), ("LA", (3, 9, 2)), ("RGB", (1, 1, 3)), ("RGBA", (13, 4, 4))],
)
def test_png_keeps_the_pixels(mode: str, shape: tuple[int, ...], tmp_path: Path) -> None:
    pixels = np.random.default_rng(len(shape)).integers(0, 256, shape, dtype=np.uint8)
    image = Image.fromarray(pixels, mode)
    assert png_bytes(image) is not None
    save_png(image, tmp_path / "a.png")
    back = Image.open(tmp_path / "a.png")
    assert back.mode == mode
    assert np.array_equal(np.asarray(back), pixels)


def test_png_leaves_other_images_to_pillow(tmp_path: Path) -> None:
    palette = Image.new("P", (4, 3), 5)
    with_profile = Image.new("RGB", (4, 3), (1, 2, 3))
    with_profile.info["icc_profile"] = b"profile"
    assert png_bytes(palette) is None and png_bytes(with_profile) is None
    save_png(palette, tmp_path / "p.png")
    back = Image.open(io.BytesIO((tmp_path / "p.png").read_bytes()))
    assert np.array_equal(np.asarray(back.convert("RGB")), np.asarray(palette.convert("RGB")))


VALUES = [
    1, -0.0, 1e300, 1 / 3, float("nan"), float("-inf"), True, False, None, "é\n\"\\x\u2028",
    [], {}, [[]], {"a": {}}, {"a": [1, {"b": [2.5, None]}], "c": "d"}, (1, (2, 3)),
    {1: 2, "x": {True: 1, None: 2, 1.5: 3}}, np.float64(0.1), [np.float64(1 / 7)],
    {"k": [float("nan"), {"z": []}]},
]  # fmt: skip


@pytest.mark.parametrize("value", VALUES, ids=range(len(VALUES)))
def test_indented_json_is_the_standard_text(value: object) -> None:
    assert dumps_indented(value) == json.dumps(value, indent=1)
    assert dumps_indented(value, "\n  ") == json.dumps(value, indent=1).replace("\n", "\n  ")


@pytest.mark.parametrize("value", [{"a": object()}, {"a": np.int64(1)}, [{(1, 2): 1}]])
def test_indented_json_fails_as_the_standard(value: object) -> None:
    with pytest.raises(TypeError) as standard:
        json.dumps(value, indent=1)
    with pytest.raises(TypeError) as ours:
        dumps_indented(value)
    assert str(ours.value) == str(standard.value)


def test_preallocated_file_is_cut_to_what_was_written(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    with _preallocated(path, 100_000) as out:
        out.write(b"{}")
    assert path.read_bytes() == b"{}"
    with _preallocated(path, 2) as out:  # more than expected: all of it
        out.write(b"x" * 50_000)
    assert path.read_bytes() == b"x" * 50_000
