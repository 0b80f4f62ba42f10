"""Drawing the visual prompt: candidate marks as numbered circles (optionally at the head of an
arrow) on a copy of the image, and encoding the result for a VLM.

Coordinates follow :mod:`pivot_vlm.marks`: continuous (x, y) with the origin at the image's
top-left corner, so pixel (i, j) covers the unit square [i, i+1) × [j, j+1) and its centre is
(i + 0.5, j + 0.5). A mark of radius r covers exactly the pixels whose centres lie within r of
its centre, with a one-pixel anti-aliased edge straddling the circle (coverage computed
analytically on a small patch, so no supersampling). :func:`mark_radius` gives the radius a
style draws on an image of a given size; the optimizer uses it to keep marks apart.

Drawing order is all arrows, then all circles, then all labels, so no arrow ever covers a
label. Output is deterministic: the bundled Pillow font (``ImageFont.load_default``) is used,
never a system font.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from pivot_vlm.errors import ConfigError
from pivot_vlm.marks import RGB, Mark
from pivot_vlm.prompting.encoding import PNG_COMPRESS_LEVEL, EncodedImage, encode_image
from pivot_vlm.prompting.images import to_rgb

__all__ = [  # the encoding names are re-exported from prompting/encoding.py
    "MIN_RADIUS",
    "PNG_COMPRESS_LEVEL",
    "TRUTH_COLOUR",
    "EncodedImage",
    "MarkStyle",
    "draw_truth",
    "encode_image",
    "mark_radius",
    "render_marks",
]

MIN_RADIUS = 10.0
"""Smallest radius (pixels) a scaled radius is clamped to, so labels stay readable."""

_Font = ImageFont.FreeTypeFont | ImageFont.ImageFont


def _check_rgb(owner: str, name: str, value: object) -> RGB:
    if (
        isinstance(value, tuple | list)
        and len(value) == 3
        and all(isinstance(c, int | np.integer) and not isinstance(c, bool) for c in value)
        and all(0 <= int(c) <= 255 for c in value)
    ):
        return (int(value[0]), int(value[1]), int(value[2]))
    raise ConfigError(f"{owner}.{name} must be an (r, g, b) tuple of ints in 0..255, got {value!r}")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _check_optional_number(name: str, value: object, *, minimum: float, strict: bool) -> None:
    if value is None:
        return
    ok = _is_number(value) and math.isfinite(float(value))  # type: ignore[arg-type]
    if ok:
        ok = float(value) > minimum if strict else float(value) >= minimum  # type: ignore[arg-type]
    if not ok:
        op = ">" if strict else ">="
        raise ConfigError(
            f"MarkStyle.{name} must be None or a finite number {op} {minimum:g}, got {value!r}"
        )


def _check_optional_int(name: str, value: object, *, minimum: int) -> None:
    if value is None:
        return
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or int(value) < minimum:
        raise ConfigError(
            f"MarkStyle.{name} must be None or an integer >= {minimum}, got {value!r}"
        )


@dataclass(frozen=True)
class MarkStyle:
    """How marks look. Sizes left as ``None`` are derived from the radius being drawn.

    ``radius`` fixes the circle radius in pixels; when ``None`` it is ``radius_frac`` of the
    image's shorter side, at least :data:`MIN_RADIUS`. ``outline_width`` 0 draws no outline;
    ``text_stroke_width`` 0 draws no stroke around the digits (the stroke, in
    ``text_stroke``, keeps numbers legible on any fill or background). When a mark's fill
    is closer in luminance to ``text_color`` than to ``text_stroke`` (a dark depth colour
    under black digits, say), the two are swapped for that mark so its digits stay readable.
    """

    radius: float | None = None
    radius_frac: float = 0.022
    fill: RGB = (255, 255, 255)
    outline: RGB = (0, 0, 0)
    outline_width: float | None = None
    text_color: RGB = (0, 0, 0)
    text_stroke: RGB = (255, 255, 255)
    text_stroke_width: int | None = None
    arrow_color: RGB = (255, 64, 64)
    arrow_width: float | None = None
    arrowhead_size: float | None = None
    font_size: int | None = None

    def __post_init__(self) -> None:
        _check_optional_number("radius", self.radius, minimum=0.0, strict=True)
        frac = self.radius_frac
        if not (_is_number(frac) and math.isfinite(float(frac)) and 0.0 < float(frac) <= 0.5):
            raise ConfigError(f"MarkStyle.radius_frac must be a number in (0, 0.5], got {frac!r}")
        for name in ("fill", "outline", "text_color", "text_stroke", "arrow_color"):
            object.__setattr__(self, name, _check_rgb("MarkStyle", name, getattr(self, name)))
        _check_optional_number("outline_width", self.outline_width, minimum=0.0, strict=False)
        _check_optional_number("arrow_width", self.arrow_width, minimum=1.0, strict=False)
        _check_optional_number("arrowhead_size", self.arrowhead_size, minimum=0.0, strict=True)
        _check_optional_int("text_stroke_width", self.text_stroke_width, minimum=0)
        _check_optional_int("font_size", self.font_size, minimum=1)


_DEFAULT_STYLE = MarkStyle()


def mark_radius(width: int, height: int, style: MarkStyle = _DEFAULT_STYLE) -> float:
    """The circle radius (pixels) ``style`` draws on a ``width`` × ``height`` image.

    Marks built with this radius are drawn at exactly this size by :func:`render_marks`.
    """
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"mark_radius: {name} must be an integer >= 1, got {value!r}")
    if style.radius is not None:
        return float(style.radius)
    return max(MIN_RADIUS, float(style.radius_frac) * min(int(width), int(height)))


# --- derived sizes -----------------------------------------------------------------------


def _outline_width(r: float, style: MarkStyle) -> float:
    if style.outline_width is not None:
        return min(float(style.outline_width), r)
    return max(1.0, round(r * 0.1))


def _arrow_width(r: float, style: MarkStyle) -> float:
    if style.arrow_width is not None:
        return float(style.arrow_width)
    return max(2.0, round(r * 0.2))


def _arrowhead_size(r: float, style: MarkStyle) -> float:
    if style.arrowhead_size is not None:
        return float(style.arrowhead_size)
    return max(6.0, r * 0.8)


def _stroke_width(font_size: int, style: MarkStyle) -> int:
    if style.text_stroke_width is not None:
        return int(style.text_stroke_width)
    return max(1, round(font_size * 0.08))


@lru_cache(maxsize=64)
def _font(size: int) -> _Font:
    """The bundled scalable font at ``size`` px (bitmap default font on Pillow < 10.1)."""
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow < 10.1 has no size argument
        return ImageFont.load_default()


@lru_cache(maxsize=1024)
def _label_layout(
    text: str, r: float, style: MarkStyle
) -> tuple[_Font, int, tuple[int, int, int, int]]:
    """Font, stroke width and ink bbox for ``text`` in a circle of radius ``r``.

    An automatic font size is about 1.2 r, shrunk so that the inked text (stroke included)
    is at most 1.75 r wide, which keeps three-digit labels inside the circle.
    """
    if style.font_size is not None:
        size = int(style.font_size)
    else:
        size = max(6, round(r * 1.2))
    font = _font(size)
    stroke = _stroke_width(size, style)
    bbox = font.getbbox(text, stroke_width=stroke)
    if style.font_size is None:
        ink_w = bbox[2] - bbox[0]
        limit = 1.75 * r
        if ink_w > limit:
            size = max(6, math.floor(size * limit / ink_w))
            font = _font(size)
            stroke = _stroke_width(size, style)
            bbox = font.getbbox(text, stroke_width=stroke)
    return font, stroke, (int(bbox[0]), int(bbox[1]), int(bbox[2]), int(bbox[3]))


_STAMP_PAD = 2  # pixels of empty margin around a label's ink on its stamp


@lru_cache(maxsize=1024)
def _label_stamp(
    text: str, font: _Font, stroke: int, bbox: tuple[int, int, int, int]
) -> tuple[tuple[int, int], Image.Image | None, Image.Image]:
    """``text`` drawn once, as coverage masks: (where the masks' top-left corner sits from
    the text's origin, the stroke's mask or None, the digits' mask). Drawing a label pastes
    its colours through them, which is exactly what ``ImageDraw.text`` does for the same
    text at an integer position (its stroke pass, then its fill pass), without rendering the
    glyphs again for every mark."""
    b0, b1, b2, b3 = bbox
    pad = _STAMP_PAD
    size = (b2 - b0 + 2 * pad, b3 - b1 + 2 * pad)
    at = (pad - b0, pad - b1)

    def mask(width: int) -> Image.Image:
        canvas = Image.new("L", size, 0)
        ImageDraw.Draw(canvas).text(at, text, fill=255, font=font, stroke_width=width)
        return canvas

    return (b0 - pad, b1 - pad), (mask(stroke) if stroke > 0 else None), mask(0)


def _luma(c: RGB) -> float:
    return 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]


def _label_colours(fill: RGB, style: MarkStyle) -> tuple[RGB, RGB]:
    """(digit colour, stroke colour) for a circle filled with ``fill``."""
    f = _luma(fill)
    if abs(f - _luma(style.text_color)) < abs(f - _luma(style.text_stroke)):
        return style.text_stroke, style.text_color
    return style.text_color, style.text_stroke


# --- drawing -----------------------------------------------------------------------------


def _check_mark(mark: Mark) -> None:
    def finite_point(p: object) -> bool:
        return (
            isinstance(p, tuple | list)
            and len(p) == 2
            and all(_is_number(v) and math.isfinite(float(v)) for v in p)  # type: ignore[arg-type]
        )

    if not finite_point(mark.center):
        raise ConfigError(
            f"mark {mark.label}: center must be two finite numbers, got {mark.center!r}"
        )
    if not (_is_number(mark.radius) and math.isfinite(float(mark.radius)) and mark.radius > 0):
        raise ConfigError(
            f"mark {mark.label}: radius must be a finite number > 0, got {mark.radius!r}"
        )
    if mark.origin is not None and not finite_point(mark.origin):
        raise ConfigError(
            f"mark {mark.label}: origin must be two finite numbers, got {mark.origin!r}"
        )
    if mark.path and (mark.origin is None or not all(finite_point(p) for p in mark.path)):
        raise ConfigError(f"mark {mark.label}: a path needs an origin and finite (x, y) vertices")
    if mark.color is not None:
        _check_rgb(f"mark {mark.label}", "color", mark.color)


def _colour(mark: Mark, default: RGB) -> RGB:
    """The mark's own colour (a depth cue: its circle and arrow), else ``default``."""
    return default if mark.color is None else _check_rgb("mark", "color", mark.color)


def _arrow_polygon(mark: Mark, style: MarkStyle) -> list[tuple[float, float]] | None:
    """Shaft + head as one polygon in Pillow's pixel-index coordinates; None if no arrow."""
    assert mark.origin is not None
    ox, oy = float(mark.origin[0]), float(mark.origin[1])
    cx, cy = float(mark.center[0]), float(mark.center[1])
    r = float(mark.radius)
    dx, dy = cx - ox, cy - oy
    dist = math.hypot(dx, dy)
    if dist <= r:  # the tail is inside the circle: nothing to point with
        return None
    ux, uy = dx / dist, dy / dist
    nx, ny = -uy, ux
    w2 = _arrow_width(r, style) / 2.0
    tipx, tipy = cx - ux * r, cy - uy * r  # the head's point touches the circle
    head = min(_arrowhead_size(r, style), dist - r)
    hw = max(head * 0.55, w2 * 1.5)
    bx, by = tipx - ux * head, tipy - uy * head
    pts = [
        (ox + nx * w2, oy + ny * w2),
        (bx + nx * w2, by + ny * w2),
        (bx + nx * hw, by + ny * hw),
        (tipx, tipy),
        (bx - nx * hw, by - ny * hw),
        (bx - nx * w2, by - ny * w2),
        (ox - nx * w2, oy - ny * w2),
    ]
    # Continuous coordinates -> Pillow's, where pixel i is centred on integer i.
    return [(x - 0.5, y - 0.5) for x, y in pts]


_PATCH_BATCH = 1 << 20  # float32 coverage values computed at once, at most (about 4 MB)


def _draw_circles(out: Image.Image, marks: Sequence[Mark], style: MarkStyle) -> None:
    """Anti-aliased discs (outline ring + fill), one mark after another, each on a small patch
    around its mark. The patches' coverage is computed a batch of marks at a time, in
    float32, with the values (and so the pixels) that computing each mark's alone gives."""
    width, height = out.size
    placed = []  # (mark, its patch's x0, y0, x1, y1)
    for mark in marks:
        cx, cy, r = float(mark.center[0]), float(mark.center[1]), float(mark.radius)
        x0 = max(0, math.floor(cx - r - 1.0))
        y0 = max(0, math.floor(cy - r - 1.0))
        x1 = min(width, math.ceil(cx + r + 1.0))
        y1 = min(height, math.ceil(cy + r + 1.0))
        if x0 < x1 and y0 < y1:  # else entirely off the image
            placed.append((mark, x0, y0, x1, y1))
    start = 0
    while start < len(placed):
        end, most = (
            start + 1,
            (placed[start][3] - placed[start][1]) * (placed[start][4] - placed[start][2]),
        )
        while end < len(placed):
            _, x0, y0, x1, y1 = placed[end]
            most = max(most, (x1 - x0) * (y1 - y0))
            if most * (end + 1 - start) > _PATCH_BATCH:
                break
            end += 1
        _draw_batch(out, placed[start:end], style)
        start = end


def _draw_batch(
    out: Image.Image, placed: list[tuple[Mark, int, int, int, int]], style: MarkStyle
) -> None:
    boxes = np.array([p[1:] for p in placed])
    cx = np.array([float(p[0].center[0]) for p in placed])
    cy = np.array([float(p[0].center[1]) for p in placed])
    radii = [float(p[0].radius) for p in placed]
    wide = int((boxes[:, 2] - boxes[:, 0]).max())
    tall = int((boxes[:, 3] - boxes[:, 1]).max())
    # pixel centres less the mark's centre: exactly np.arange(x0, x1, float32) + f32(0.5 - cx)
    xs = (np.arange(wide)[None, :] + boxes[:, :1]).astype(np.float32)
    xs += (0.5 - cx).astype(np.float32)[:, None]
    ys = (np.arange(tall)[None, :] + boxes[:, 1:2]).astype(np.float32)
    ys += (0.5 - cy).astype(np.float32)[:, None]
    dist = np.sqrt(ys[:, :, None] ** 2 + xs[:, None, :] ** 2)

    def coverage(edge: list[float]) -> np.ndarray:
        limit = np.array([e + 0.5 for e in edge]).astype(np.float32)[:, None, None]
        return np.rint(np.clip(limit - dist, 0.0, 1.0) * 255.0).astype(np.uint8)

    outline = [_outline_width(r, style) for r in radii]
    rim = coverage(radii)
    inner = coverage([r - ow for r, ow in zip(radii, outline, strict=True)])
    for k, (mark, x0, y0, x1, y1) in enumerate(placed):
        fill = _colour(mark, style.fill)
        if outline[k] <= 0:
            layers = [(fill, rim)]
        elif radii[k] - outline[k] > 0:
            layers = [(style.outline, rim), (fill, inner)]
        else:
            layers = [(style.outline, rim)]
        for colour, cover in layers:
            mask = np.ascontiguousarray(cover[k, : y1 - y0, : x1 - x0])
            out.paste(colour, (x0, y0, x1, y1), Image.fromarray(mask))


def render_marks(
    image: Image.Image, marks: Sequence[Mark], style: MarkStyle = _DEFAULT_STYLE
) -> Image.Image:
    """Return a new RGB copy of ``image`` with ``marks`` drawn on it; ``image`` is untouched.

    Each mark is a circle of radius ``mark.radius`` filled with ``mark.color`` (or
    ``style.fill``) and labelled with its number (label 0: no number); a mark with an
    ``origin`` also gets an arrow from the origin whose head touches the circle (through the
    vertices of its ``path``, if any), in ``mark.color`` too (a depth cue colours the arrow
    as well as its circle), else ``style.arrow_color``. All arrows are drawn first, then all
    circles, then all labels. Raises ``ConfigError`` for a mark with a non-finite position
    or a radius that is not > 0.
    """
    for mark in marks:
        _check_mark(mark)
    out = to_rgb(image)
    out = out.copy() if out is image else out
    draw = ImageDraw.Draw(out)

    for mark in marks:
        if mark.origin is not None:
            last, ink = mark, _colour(mark, style.arrow_color)
            if mark.path:  # a polyline: straight segments, then the arrow into the circle
                points = [mark.origin, *mark.path]
                width = max(1, round(_arrow_width(float(mark.radius), style)))
                shifted = [(float(x) - 0.5, float(y) - 0.5) for x, y in points]
                draw.line(shifted, fill=ink, width=width, joint="curve")
                last = replace(mark, origin=mark.path[-1])
            polygon = _arrow_polygon(last, style)
            if polygon is not None:
                draw.polygon(polygon, fill=ink)

    _draw_circles(out, marks, style)

    for mark in marks:
        if mark.label == 0:
            continue  # an unlabelled mark (the final answer in a report)
        fill = _colour(mark, style.fill)
        ink, stroke_ink = _label_colours(fill, style)
        text = str(mark.label)
        font, stroke, (b0, b1, b2, b3) = _label_layout(text, float(mark.radius), style)
        x = round(float(mark.center[0]) - (b0 + b2) / 2.0)
        y = round(float(mark.center[1]) - (b1 + b3) / 2.0)
        if stroke_ink == fill:
            stroke = 0  # the stroke would not show on the fill: skip its costly second pass
        (dx, dy), stroke_mask, digits = _label_stamp(text, font, stroke, (b0, b1, b2, b3))
        box = (x + dx, y + dy, x + dx + digits.width, y + dy + digits.height)
        if stroke_mask is not None:
            out.paste(stroke_ink, box, stroke_mask)
        if stroke_mask is None or ink != stroke_ink:
            out.paste(ink, box, digits)
    return out


# --- the ground truth ---------------------------------------------------------------------


TRUTH_COLOUR: RGB = (255, 215, 0)


def draw_truth(
    img: Image.Image, truth: Mapping[str, Any] | None, scale: float = 1.0
) -> Image.Image:
    """``img`` with a recorded ground truth outlined in yellow, drawn in place: a box as a
    rectangle, a point as a cross (``truth`` in pixels of the original image; ``scale`` maps
    them onto ``img``), so a report shows how far off an answer is."""
    if not truth:
        return img
    draw = ImageDraw.Draw(img)
    width = max(2, round(min(img.size) / 200))
    if "box" in truth:
        x0, y0, x1, y1 = (float(v) * scale for v in truth["box"])
        draw.rectangle((x0, y0, x1, y1), outline=TRUTH_COLOUR, width=width)
    elif "point" in truth:
        x, y = (float(v) * scale for v in truth["point"])
        r = 4 * width
        draw.line((x - r, y, x + r, y), fill=TRUTH_COLOUR, width=width)
        draw.line((x, y - r, x, y + r), fill=TRUTH_COLOUR, width=width)
    return img
