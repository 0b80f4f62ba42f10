"""Tests for pivot_vlm.prompting.render: marks drawn exactly where and as large as promised."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from pivot_vlm.errors import ConfigError
from pivot_vlm.marks import Mark
from pivot_vlm.prompting.render import (
    MIN_RADIUS,
    EncodedImage,
    MarkStyle,
    encode_image,
    mark_radius,
    render_marks,
)

BG = (90, 120, 150)


def _plain(width: int = 200, height: int = 120, color: tuple[int, int, int] = BG) -> Image.Image:
    return Image.new("RGB", (width, height), color)


def _changed(before: Image.Image, after: Image.Image) -> np.ndarray:
    """Boolean H×W mask of pixels that differ."""
    return np.any(np.asarray(before) != np.asarray(after), axis=2)


def _centre_dist(shape: tuple[int, int], cx: float, cy: float) -> np.ndarray:
    """Distance of each pixel's centre (i + 0.5, j + 0.5) from (cx, cy)."""
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    return np.hypot(xs + 0.5 - cx, ys + 0.5 - cy)


def _photo(width: int = 320, height: int = 180) -> Image.Image:
    rng = np.random.default_rng(7)
    return Image.fromarray(rng.integers(0, 256, (height, width, 3), dtype=np.uint8))


# --- render_marks --------------------------------------------------------------------------


def test_returns_new_rgb_image_of_same_size_and_leaves_input_alone() -> None:
    img = _photo()
    before = img.tobytes()
    marks = [Mark(1, (50.0, 50.0), 10.0), Mark(2, (200.0, 90.0), 10.0, origin=(10.0, 170.0))]
    out = render_marks(img, marks)
    assert out is not img
    assert out.mode == "RGB" and out.size == img.size
    assert img.tobytes() == before
    assert out.tobytes() != before


def test_no_marks_gives_an_identical_copy() -> None:
    img = _photo()
    out = render_marks(img, [])
    assert out is not img and out.tobytes() == img.tobytes()


def test_non_rgb_input_gives_rgb_output() -> None:
    img = Image.new("L", (60, 40), 30)
    out = render_marks(img, [Mark(1, (30.0, 20.0), 9.0)])
    assert out.mode == "RGB" and out.size == (60, 40)
    assert img.mode == "L"


def test_circle_is_drawn_and_number_is_inside() -> None:
    img = _plain()
    r = 20.0
    out = render_marks(img, [Mark(7, (100.0, 60.0), r)])
    arr = np.asarray(out).astype(int)
    dist = _centre_dist(arr.shape[:2], 100.0, 60.0)
    inside = dist < r - 3
    changed = _changed(img, out)
    assert changed[inside].all()  # the whole disc differs from the background
    dark = (arr.max(axis=2) < 100) & inside
    assert dark.sum() >= 10  # the black digit
    white = (arr.min(axis=2) > 240) & inside
    assert white.sum() > dark.sum()  # on a white fill
    # the digit is centred: its dark pixels' centroid is near the mark's centre
    ys, xs = np.nonzero(dark)
    assert abs(xs.mean() + 0.5 - 100.0) < 2.5 and abs(ys.mean() + 0.5 - 60.0) < 2.5


@pytest.mark.parametrize("label", [1, 42, 123])
def test_labels_stay_inside_their_circle(label: int) -> None:
    img = _plain()
    r = 14.0
    out = render_marks(img, [Mark(label, (100.0, 60.0), r)])
    arr = np.asarray(out).astype(int)
    dist = _centre_dist(arr.shape[:2], 100.0, 60.0)
    dark = arr.max(axis=2) < 100
    assert dark[dist < r - 1.5].sum() > 0
    # nothing at all is drawn outside the circle
    assert not _changed(img, out)[dist >= r + 0.5].any()


@pytest.mark.parametrize("r", [8.0, 10.3, 12.96, 25.5])
@pytest.mark.parametrize("centre", [(100.5, 60.5), (100.0, 60.0), (77.3, 41.8)])
def test_drawn_radius_is_exactly_mark_radius(r: float, centre: tuple[float, float]) -> None:
    img = _plain()
    out = render_marks(img, [Mark(3, centre, r)])
    changed = _changed(img, out)
    dist = _centre_dist(changed.shape, *centre)
    assert changed[dist <= r - 0.5].all()  # every pixel just inside is drawn
    assert not changed[dist >= r + 0.5].any()  # every pixel just outside is untouched


def test_mark_radius_is_what_render_draws() -> None:
    for width, height in [(200, 120), (1280, 720), (640, 1000)]:
        img = _plain(width, height)
        r = mark_radius(width, height)
        cx, cy = width / 2 + 0.5, height / 2 + 0.5
        out = render_marks(img, [Mark(1, (cx, cy), r)])
        px, py = int(cx), int(cy)  # pixel whose centre is the mark's centre
        inside = (px + math.floor(r - 0.5), py)
        outside = (px + math.ceil(r + 0.5), py)
        assert out.getpixel(inside) != BG
        assert out.getpixel(outside) == BG
        assert out.getpixel((px, py - math.ceil(r + 0.5))) == BG
        assert out.getpixel((px, py - math.floor(r - 0.5))) != BG


def test_mark_radius_values() -> None:
    assert mark_radius(1280, 720) == pytest.approx(0.022 * 720)
    assert mark_radius(100, 100) == MIN_RADIUS == 10.0  # clamped
    assert mark_radius(1280, 720, MarkStyle(radius=5.0)) == 5.0  # explicit: as given
    assert mark_radius(1000, 2000, MarkStyle(radius_frac=0.05)) == pytest.approx(50.0)
    for bad in [(0, 10), (10, -1), (1.5, 10)]:
        with pytest.raises(ConfigError, match="mark_radius"):
            mark_radius(*bad)  # type: ignore[arg-type]


def test_mark_color_overrides_fill() -> None:
    img = _plain()
    r = 20.0
    out = render_marks(img, [Mark(1, (100.0, 60.0), r, color=(0, 200, 0))])
    # a pixel inside the fill, away from the digit and the outline
    assert out.getpixel((100, int(60 - r + 4))) == (0, 200, 0)
    white = render_marks(img, [Mark(1, (100.0, 60.0), r)])
    assert white.getpixel((100, int(60 - r + 4))) == (255, 255, 255)


def test_style_colours_are_used() -> None:
    style = MarkStyle(
        fill=(10, 20, 30), outline=(200, 0, 0), outline_width=3, text_color=(0, 255, 0)
    )
    img = _plain()
    out = render_marks(img, [Mark(5, (100.5, 60.5), 20.0)], style)
    assert out.getpixel((100, 60 - 18)) == (200, 0, 0)  # in the outline ring (distance 18)
    assert out.getpixel((100, 60 - 15)) == (10, 20, 30)  # fill
    arr = np.asarray(out).astype(int)
    green = (arr[..., 1] > 200) & (arr[..., 0] < 60)
    assert green.sum() > 5  # the digit in text_color


def test_arrow_draws_along_the_segment_and_its_head_touches_the_circle() -> None:
    img = _plain(300, 200)
    style = MarkStyle()
    centre, origin, r = (250.5, 60.5), (20.5, 180.5), 12.0
    out = render_marks(img, [Mark(1, centre, r, origin=origin)], style)
    arr = np.asarray(out)
    dx, dy = centre[0] - origin[0], centre[1] - origin[1]
    length = math.hypot(dx, dy)
    ux, uy = dx / length, dy / length
    is_arrow = np.all(arr == np.array(style.arrow_color, dtype=np.uint8), axis=2)
    # along the shaft from the origin to the circle's edge, the pixel under each point or one
    # of its neighbours is arrow-coloured (Pillow rasterises polygons on whole pixels)
    for t in np.linspace(0.0, length - r - 1.0, 25):
        x, y = int(origin[0] + ux * t), int(origin[1] + uy * t)
        assert is_arrow[y - 1 : y + 2, x - 1 : x + 2].any(), (t, x, y)
    # and the drawn pixels are all close to the segment (within the head's half-width)
    ys, xs = np.nonzero(is_arrow)
    px, py = xs + 0.5 - origin[0], ys + 0.5 - origin[1]
    along = px * ux + py * uy
    across = np.abs(-px * uy + py * ux)
    assert along.min() > -2.0 and along.max() < length - r + 2.0
    assert across.max() < 8.0
    # the head (about 0.8 r long) is much wider than the 2 px shaft near its base, on both sides
    back = r + 0.8 * r - 1.5
    for side in (1.0, -1.0):
        nx, ny = -uy * side, ux * side
        x, y = centre[0] - ux * back + nx * 3.5, centre[1] - uy * back + ny * 3.5
        assert is_arrow[int(y), int(x)], (x, y)
    # its point touches the circle: the pixel just outside the circle towards the origin
    x, y = centre[0] - ux * (r + 1.0), centre[1] - uy * (r + 1.0)
    assert is_arrow[int(y) - 1 : int(y) + 2, int(x) - 1 : int(x) + 2].any()
    # nothing is drawn beyond the origin
    x, y = origin[0] - ux * 5, origin[1] - uy * 5
    assert tuple(arr[int(y), int(x)]) == BG
    # and the circle sits on top of the arrow's tip
    assert tuple(arr[int(centre[1]), int(centre[0] - 5)]) != style.arrow_color


def test_arrow_with_origin_inside_the_circle_draws_no_arrow() -> None:
    img = _plain()
    plain = render_marks(img, [Mark(1, (100.0, 60.0), 12.0)])
    inside = render_marks(img, [Mark(1, (100.0, 60.0), 12.0, origin=(103.0, 61.0))])
    assert plain.tobytes() == inside.tobytes()


def test_short_arrow_keeps_its_head_between_origin_and_circle() -> None:
    img = _plain()
    out = render_marks(img, [Mark(1, (100.5, 60.5), 10.0, origin=(86.5, 60.5))])
    changed = _changed(img, out)
    assert changed[60, 87:90].all()
    assert not changed[60, :84].any()


def test_circles_and_labels_are_drawn_over_arrows() -> None:
    img = _plain(300, 120)
    style = MarkStyle()
    # mark 1's arrow runs straight through mark 2's circle
    marks = [
        Mark(1, (280.5, 60.5), 10.0, origin=(10.5, 60.5)),
        Mark(2, (150.5, 60.5), 15.0),
    ]
    out = render_marks(img, marks, style)
    arr = np.asarray(out)
    dist = _centre_dist(arr.shape[:2], 150.5, 60.5)
    is_arrow = np.all(arr == np.array(style.arrow_color, dtype=np.uint8), axis=2)
    assert not is_arrow[dist < 14.5].any()
    assert is_arrow[60, 20:130].all()
    # the order in the list does not matter: arrows always come first
    flipped = render_marks(img, marks[::-1], style)
    assert flipped.tobytes() == out.tobytes()


def test_marks_partly_or_wholly_off_the_image() -> None:
    img = _plain()
    marks = [
        Mark(1, (0.0, 0.0), 12.0),
        Mark(2, (199.0, 119.0), 12.0, origin=(100.0, 60.0)),
        Mark(3, (-500.0, -500.0), 12.0, origin=(100.0, 60.0)),
        Mark(4, (1e6, 50.0), 12.0),
    ]
    out = render_marks(img, marks)
    assert out.size == img.size
    assert out.getpixel((2, 2)) != BG


def test_rendering_is_deterministic() -> None:
    img = _photo()
    marks = [
        Mark(i, (20.0 + 27.3 * i, 30.0 + 11.1 * i), 11.0, origin=(160.0, 175.0) if i % 2 else None)
        for i in range(1, 11)
    ]
    a = render_marks(img, marks)
    b = render_marks(img.copy(), list(marks))
    assert a.tobytes() == b.tobytes()
    assert encode_image(a).data == encode_image(b).data
    assert encode_image(a, format="jpeg").data == encode_image(b, format="jpeg").data


@pytest.mark.parametrize(
    "mark",
    [
        Mark(1, (10.0, 10.0), 0.0),
        Mark(1, (10.0, 10.0), -3.0),
        Mark(1, (10.0, 10.0), float("nan")),
        Mark(1, (float("inf"), 10.0), 5.0),
        Mark(1, (10.0, 10.0), 5.0, origin=(float("nan"), 0.0)),
        Mark(1, (10.0, 10.0), 5.0, color=(300, 0, 0)),
    ],
)
def test_invalid_marks_raise_config_error(mark: Mark) -> None:
    with pytest.raises(ConfigError, match="mark 1"):
        render_marks(_plain(), [mark])


# --- MarkStyle -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"radius": 0}, "radius"),
        ({"radius": -2.0}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"radius": "5"}, "radius"),
        ({"radius_frac": 0.0}, "radius_frac"),
        ({"radius_frac": 0.7}, "radius_frac"),
        ({"fill": (256, 0, 0)}, "fill"),
        ({"fill": (1, 2)}, "fill"),
        ({"outline": (0.5, 0, 0)}, "outline"),
        ({"text_color": "black"}, "text_color"),
        ({"text_stroke": (0, 0, -1)}, "text_stroke"),
        ({"arrow_color": (True, 0, 0)}, "arrow_color"),
        ({"outline_width": -1}, "outline_width"),
        ({"arrow_width": 0.5}, "arrow_width"),
        ({"arrowhead_size": 0}, "arrowhead_size"),
        ({"font_size": 0}, "font_size"),
        ({"font_size": 12.5}, "font_size"),
        ({"text_stroke_width": -1}, "text_stroke_width"),
    ],
)
def test_style_validation(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        MarkStyle(**kwargs)  # type: ignore[arg-type]
    msg = str(exc.value)
    assert f"MarkStyle.{field} " in msg and "\n" not in msg


def test_style_normalises_colour_lists_and_is_hashable() -> None:
    style = MarkStyle(fill=[1, 2, 3])  # type: ignore[arg-type]
    assert style.fill == (1, 2, 3)
    assert hash(style) == hash(MarkStyle(fill=(1, 2, 3)))


def test_fixed_sizes_and_zero_outline_and_stroke() -> None:
    style = MarkStyle(
        outline_width=0, text_stroke_width=0, font_size=30, arrow_width=6, arrowhead_size=10
    )
    img = _plain()
    out = render_marks(img, [Mark(8, (100.5, 60.5), 25.0, origin=(10.5, 60.5))], style)
    # no outline: the pixel next to the edge is fill, not black
    assert out.getpixel((100, 60 - 23)) == (255, 255, 255)
    changed = _changed(img, out)
    assert changed[58:63, 15].all()  # a 6 px wide shaft at x=15: rows 58..62 drawn
    assert not changed[55, 15] and not changed[66, 15]


# --- encode_image --------------------------------------------------------------------------


def _decode(enc: EncodedImage) -> Image.Image:
    img = Image.open(io.BytesIO(enc.data))
    img.load()
    return img


def test_encode_png_and_jpeg() -> None:
    img = _photo(320, 180)
    png = encode_image(img)
    assert png.mime == "image/png" and png.data[:8] == b"\x89PNG\r\n\x1a\n"
    assert (png.width, png.height, png.scale) == (320, 180, 1.0)
    decoded = _decode(png)
    assert decoded.format == "PNG" and decoded.size == (320, 180)
    assert decoded.convert("RGB").tobytes() == img.tobytes()  # lossless

    jpg = encode_image(img, format="jpeg", quality=80)
    assert jpg.mime == "image/jpeg" and jpg.data[:2] == b"\xff\xd8"
    decoded = _decode(jpg)
    assert decoded.format == "JPEG" and decoded.size == (320, 180) and decoded.mode == "RGB"
    assert len(encode_image(img, format="jpeg", quality=30).data) < len(jpg.data)


def test_encode_downscales_keeping_aspect() -> None:
    img = _photo(400, 200)
    enc = encode_image(img, max_side=100)
    assert (enc.width, enc.height) == (100, 50)
    assert enc.scale == pytest.approx(0.25)
    assert _decode(enc).size == (100, 50)

    portrait = encode_image(_photo(300, 900), max_side=450, format="jpeg")
    assert (portrait.width, portrait.height) == (150, 450)
    assert portrait.scale == pytest.approx(0.5)
    assert _decode(portrait).size == (150, 450)

    odd = encode_image(_photo(1280, 720), max_side=1000)
    assert (odd.width, odd.height) == (1000, 563)  # 562.5 rounded
    assert odd.scale == pytest.approx(1000 / 1280)


def test_encode_never_upscales() -> None:
    img = _photo(320, 180)
    for max_side in (320, 321, 5000):
        enc = encode_image(img, max_side=max_side)
        assert (enc.width, enc.height, enc.scale) == (320, 180, 1.0)


def test_encode_converts_to_rgb_and_leaves_input_alone() -> None:
    rgba = Image.new("RGBA", (10, 10), (255, 0, 0, 0))
    enc = encode_image(rgba, format="jpeg")
    decoded = _decode(enc)
    assert decoded.mode == "RGB"
    assert all(c > 245 for c in decoded.getpixel((5, 5)))  # transparent -> white
    assert rgba.mode == "RGBA" and rgba.getpixel((0, 0)) == (255, 0, 0, 0)
    assert _decode(encode_image(Image.new("L", (4, 4), 9))).convert("RGB").getpixel((0, 0)) == (
        9,
        9,
        9,
    )


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"format": "gif"}, "format"),
        ({"format": "PNG"}, "format"),
        ({"max_side": 0}, "max_side"),
        ({"max_side": 10.5}, "max_side"),
        ({"quality": 0}, "quality"),
        ({"quality": 101}, "quality"),
    ],
)
def test_encode_validation(kwargs: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        encode_image(_photo(8, 8), **kwargs)  # type: ignore[arg-type]


def test_digits_on_a_dark_fill_swap_to_the_stroke_colour() -> None:
    img = _plain()
    r = 20.0
    out = render_marks(img, [Mark(8, (100.0, 60.0), r, color=(0, 0, 90))])
    arr = np.asarray(out).astype(int)
    inside = _centre_dist(arr.shape[:2], 100.0, 60.0) < r - 3
    bright = (arr.min(axis=2) > 200) & inside
    assert bright.sum() >= 10  # white digits (black stroke) instead of black on dark blue


def test_label_zero_draws_no_number() -> None:
    base = Image.new("RGB", (60, 60), (90, 90, 90))
    numbered = np.asarray(render_marks(base, [Mark(1, (30.0, 30.0), 15.0)]))
    bare = np.asarray(render_marks(base, [Mark(0, (30.0, 30.0), 15.0)]))
    inner = (slice(24, 37), slice(24, 37))
    assert (bare[inner] == 255).all() and not (numbered[inner] == 255).all()


def test_a_path_is_drawn_as_one_polyline_into_the_circle() -> None:
    img = Image.new("RGB", (200, 200), (255, 255, 255))
    style = MarkStyle(arrow_color=(255, 0, 0))
    mark = Mark(1, (180.0, 20.0), 8.0, (20.0, 180.0), path=((20.0, 40.0), (100.0, 40.0)))
    out = np.asarray(render_marks(img, [mark], style))
    red = np.all(out == (255, 0, 0), axis=2)
    for x, y in [(20, 110), (60, 40), (140, 30)]:  # on each segment, the last one the arrow's
        assert red[y - 1 : y + 2, x - 1 : x + 2].any(), (x, y)
    assert tuple(out[150, 150]) == (255, 255, 255)  # the straight line origin → centre is not drawn
    with pytest.raises(ConfigError, match="a path needs an origin"):
        render_marks(img, [Mark(1, (50.0, 50.0), 8.0, path=((1.0, 2.0),))])


# --- drawn as one mark at a time would draw them (the fast paths keep every pixel) ------------


def _one_mark_at_a_time(image: Image.Image, marks: list[Mark], style: MarkStyle) -> Image.Image:
    """The reference: each circle's coverage computed alone, pasted, then each label with
    ``ImageDraw.text`` (no arrows: the marks here have none)."""
    from PIL import ImageDraw

    from pivot_vlm.prompting import render

    out = image.copy()
    for mark in marks:
        cx, cy, r = float(mark.center[0]), float(mark.center[1]), float(mark.radius)
        x0, y0 = max(0, math.floor(cx - r - 1.0)), max(0, math.floor(cy - r - 1.0))
        x1 = min(out.width, math.ceil(cx + r + 1.0))
        y1 = min(out.height, math.ceil(cy + r + 1.0))
        if x0 >= x1 or y0 >= y1:
            continue
        xs = np.arange(x0, x1, dtype=np.float32) + np.float32(0.5 - cx)
        ys = np.arange(y0, y1, dtype=np.float32) + np.float32(0.5 - cy)
        dist = np.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)

        def cover(radius: float, dist: np.ndarray = dist) -> Image.Image:
            cov = np.clip(np.float32(radius + 0.5) - dist, 0.0, 1.0)
            return Image.fromarray(np.rint(cov * 255.0).astype(np.uint8))

        fill = mark.color or style.fill
        ow = render._outline_width(r, style)
        if ow > 0:
            out.paste(style.outline, (x0, y0, x1, y1), cover(r))
            if r - ow > 0:
                out.paste(fill, (x0, y0, x1, y1), cover(r - ow))
        else:
            out.paste(fill, (x0, y0, x1, y1), cover(r))
    draw = ImageDraw.Draw(out)
    for mark in marks:
        if mark.label == 0:
            continue
        fill = mark.color or style.fill
        ink, stroke_ink = render._label_colours(fill, style)
        font, stroke, (b0, b1, b2, b3) = render._label_layout(str(mark.label), mark.radius, style)
        x = round(float(mark.center[0]) - (b0 + b2) / 2.0)
        y = round(float(mark.center[1]) - (b1 + b3) / 2.0)
        stroke = 0 if stroke_ink == fill else stroke
        draw.text((x, y), str(mark.label), fill=ink, font=font, stroke_width=stroke,
                  stroke_fill=stroke_ink if stroke else None)  # fmt: skip
    return out


@pytest.mark.parametrize(
    "style",
    [
        MarkStyle(),
        MarkStyle(outline_width=0, text_stroke_width=0),
        MarkStyle(text_stroke_width=3, fill=(20, 20, 200), text_color=(255, 255, 0)),
        MarkStyle(radius=6.5, font_size=8),
    ],
)
def test_every_pixel_is_what_drawing_one_mark_at_a_time_gives(style: MarkStyle) -> None:
    rng = np.random.default_rng(11)
    for _ in range(30):
        w, h = int(rng.integers(30, 300)), int(rng.integers(30, 200))
        image = Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        marks = [
            Mark(
                int(rng.choice([i + 1, 0, int(rng.integers(1, 130))])),
                (float(rng.uniform(-20, w + 20)), float(rng.uniform(-20, h + 20))),
                float(rng.choice([10.0, 3.5, float(rng.uniform(4, 40))])),
                color=None if rng.random() < 0.7 else (0, 0, 0),
            )
            for i in range(int(rng.integers(1, 14)))
        ]
        got = np.asarray(render_marks(image, marks, style))
        want = np.asarray(_one_mark_at_a_time(image, marks, style))
        assert np.array_equal(got, want)
