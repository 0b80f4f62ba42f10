"""One evaluation example: a lazily loaded image, an instruction and its ground truth.

Every coordinate is in pixels of the original image as displayed (EXIF orientation applied,
the way :func:`~pivot_vlm.prompting.images.load_image` returns it): origin at the top-left
corner, x to the right, y down. Point (x, y) lies in pixel ``(floor(x), floor(y))``; a box
``(x0, y0, x1, y1)`` spans ``x0 <= x <= x1``, ``y0 <= y <= y1``.

Nothing is decoded when an :class:`Example` is built: the image and any mask are read only
when :meth:`Example.load_image` or :meth:`Example.judge` asks, so iterating over 10 000
examples keeps memory flat.

:meth:`Example.judge` checks the ground truth against the image (:func:`check_target`): a
point or box outside it (by more than :data:`EDGE_SLACK` pixels), a mask of another size or
with no pixel set, a reference action of the wrong length or drawn off the image, a bad hit
tolerance, or an :class:`InvalidTarget` (an annotation an adapter could not use) is a
``ConfigError`` that names the example: the evaluation records such an example as a bad row
with that reason and never scores it.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from pivot_vlm.datasets.shapes import header_size
from pivot_vlm.errors import ConfigError, ImageError
from pivot_vlm.judges import BoxJudge, Judge, MaskJudge, PointJudge
from pivot_vlm.prompting.images import ImageSource, load_image
from pivot_vlm.spaces.base import ActionSpace
from pivot_vlm.validation import is_number

__all__ = [
    "EDGE_SLACK",
    "ActionTarget",
    "BoxTarget",
    "Example",
    "ImageRef",
    "InvalidTarget",
    "MaskRef",
    "MaskTarget",
    "PointTarget",
    "Target",
    "check_target",
    "mask_from_image",
]

EDGE_SLACK = 1.0
"""How far (pixels) a point or box may pass the image's edges: published annotations round
(a COCO box can end at x + w = W + 0.5); anything beyond is outside the image."""

ImageRef = str | os.PathLike[str] | bytes | Callable[[], ImageSource]
"""Where an example's image comes from: a path, encoded bytes, or a zero-argument loader."""

MaskRef = str | os.PathLike[str] | bytes | Callable[[], "np.ndarray | Image.Image"]
"""Where a mask comes from: a PNG path, PNG bytes, or a zero-argument loader."""


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not is_number(v):
            raise ConfigError(f"{name} coordinates must be finite numbers, got {values!r}")


@dataclass(frozen=True)
class PointTarget:
    """A reference pixel (x, y)."""

    x: float
    y: float

    def __post_init__(self) -> None:
        _finite("point", self.x, self.y)


@dataclass(frozen=True)
class BoxTarget:
    """An axis-aligned box (x0, y0, x1, y1) with x1 > x0 and y1 > y0."""

    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        _finite("box", self.x0, self.y0, self.x1, self.y1)
        if not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ConfigError(
                "box must have x1 > x0 and y1 > y0, "
                f"got [{self.x0:g}, {self.y0:g}, {self.x1:g}, {self.y1:g}]"
            )


@dataclass(frozen=True)
class MaskTarget:
    """A binary mask of the image's size, read only by :meth:`load`.

    ``source`` is a mask image path (PNG, or JPEG as some benchmarks ship), its bytes, or a
    zero-argument loader returning an array or a Pillow image. A pixel is on target when its
    value is above ``threshold``: the largest channel of a colour mask, the grey level of a
    grey one, alpha where the mask has transparency; a boolean array as is. The default 0
    suits exact 0/1 or 0/255 masks; use 127 for lossy (JPEG) masks.
    """

    source: MaskRef
    threshold: int = 0

    def __post_init__(self) -> None:
        t = self.threshold
        if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < 255:
            raise ConfigError(f"mask threshold must be an integer in 0..254, got {t!r}")

    def load(self) -> np.ndarray:
        """The mask as a boolean (H, W) array; ``ImageError`` if it cannot be read."""
        src = self.source
        if callable(src) and not isinstance(src, str | os.PathLike):
            value = src()
            if isinstance(value, Image.Image):
                return mask_from_image(value, self.threshold)
            return _mask_from_array(np.asarray(value), self.threshold)
        name = "<bytes>" if isinstance(src, bytes) else str(src)
        try:
            fp = io.BytesIO(src) if isinstance(src, bytes) else Path(src).open("rb")
        except OSError as exc:
            raise ImageError(f"cannot load mask {name}: {exc.strerror or exc}") from None
        with fp:
            try:
                with Image.open(fp) as img:
                    img.load()
                    return mask_from_image(img, self.threshold)
            except (UnidentifiedImageError, OSError, ValueError) as exc:
                raise ImageError(f"cannot load mask {name}: {' '.join(str(exc).split())}") from None


@dataclass(frozen=True)
class ActionTarget:
    """A reference action in the example's action space (e.g. an arrow's (dx, dy) from its
    origin, as in the paper's offline manipulation evaluation), scored by cosine similarity;
    its pixel (where the space draws it) is the target the simulator and distances use."""

    action: tuple[float, ...]

    def __post_init__(self) -> None:
        values = tuple(self.action)
        if not values:
            raise ConfigError("action must have at least one number")
        _finite("action", *values)
        object.__setattr__(self, "action", tuple(float(v) for v in values))


@dataclass(frozen=True)
class InvalidTarget:
    """A ground truth a dataset gave that cannot be used (a zero-area or non-numeric box, …).

    Adapters keep such an example, so one bad annotation does not stop a whole dataset: the
    evaluation records it as a bad row with ``reason`` and never scores it, and
    :meth:`Example.judge` raises a ``ConfigError`` that says why.
    """

    reason: str

    def __post_init__(self) -> None:
        if not isinstance(self.reason, str) or not self.reason.strip():
            raise ConfigError("an invalid target needs a reason")
        object.__setattr__(self, "reason", " ".join(self.reason.split()))


Target = PointTarget | BoxTarget | MaskTarget | ActionTarget | InvalidTarget


def check_target(target: Target, size: tuple[int, int]) -> None:
    """Raise ``ConfigError`` (the reason, one line) unless ``target`` can be scored on an
    image of ``size`` (width, height): a point or box inside it (to within
    :data:`EDGE_SLACK`), never an :class:`InvalidTarget`. A mask is checked by
    :meth:`Example.judge`, which reads it; an action by where its space draws it."""
    if isinstance(target, InvalidTarget):
        raise ConfigError(target.reason)
    if isinstance(target, PointTarget):
        check_inside("point", (target.x, target.y), size)
    elif isinstance(target, BoxTarget):
        check_inside("box", (target.x0, target.y0, target.x1, target.y1), size)


def check_inside(what: str, coords: tuple[float, ...], size: tuple[int, int]) -> None:
    """Raise ``ConfigError`` unless ``coords`` (x, y pairs, pixels) lie in an image of
    ``size``, to within :data:`EDGE_SLACK`; ``what`` starts the message."""
    w, h = size
    xs, ys = coords[0::2], coords[1::2]
    inside = all(-EDGE_SLACK <= x <= w + EDGE_SLACK for x in xs) and all(
        -EDGE_SLACK <= y <= h + EDGE_SLACK for y in ys
    )
    if not inside:
        raise ConfigError(
            f"{what} [{_shown(coords)}] is outside the {w}×{h} image (x in 0..{w}, y in 0..{h})"
        )


def _shown(values: tuple[float, ...]) -> str:
    return ", ".join(f"{v:g}" for v in values)


def _check_tolerance(tolerance: Any) -> float:
    t = tolerance
    if not is_number(t) or t < 0:
        raise ConfigError(f"the hit tolerance must be a number of pixels >= 0, got {t!r}")
    return float(t)


def mask_from_image(img: Image.Image, threshold: int = 0) -> np.ndarray:
    """A boolean (H, W) array of the pixels above ``threshold`` (see :class:`MaskTarget`)."""
    if img.mode in ("RGBA", "LA", "PA", "RGBa", "La") or "transparency" in img.info:
        alpha = np.asarray(img.convert("RGBA").getchannel("A"))
        if alpha.min() < 255:  # a real alpha channel marks the object
            return alpha > threshold
    if img.mode in ("1", "L", "I", "I;16", "F"):
        return _mask_from_array(np.asarray(img), threshold)
    return _mask_from_array(np.asarray(img.convert("RGB")), threshold)


def _mask_from_array(arr: np.ndarray, threshold: int) -> np.ndarray:
    if arr.ndim == 3:
        arr = arr.max(axis=2)
    if arr.ndim != 2:
        raise ImageError(f"mask must be a 2-D array, got shape {arr.shape}")
    return arr.astype(bool) if arr.dtype == bool else arr > threshold


def _load(src: ImageRef, **kwargs: Any) -> Image.Image:
    if callable(src) and not isinstance(src, str | os.PathLike):
        return load_image(src(), **kwargs)
    return load_image(src, **kwargs)


def _frozen(meta: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return MappingProxyType(dict(meta or {}))


@dataclass(frozen=True)
class Example:
    """An image, an instruction and its ground truth, in pixels of the image as displayed.

    ``image`` is a path, encoded bytes, or a zero-argument loader (returning anything
    :func:`pivot_vlm.prompting.images.load_image` accepts); it is read only when asked for.
    ``meta`` keeps source-specific fields (split, object ids, the original annotation).
    ``context`` holds earlier views from other places (each like ``image``), sent before the
    current view by PIVOT when the target may not be visible in it.
    """

    id: str
    instruction: str
    target: Target
    image: ImageRef = field(repr=False)
    category: str | None = None
    meta: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    context: tuple[ImageRef, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ConfigError(f"example id must be a non-empty string, got {self.id!r}")
        if not isinstance(self.instruction, str) or not self.instruction.strip():
            raise ConfigError(f"example {self.id}: instruction must be a non-empty string")
        kinds = PointTarget | BoxTarget | MaskTarget | ActionTarget | InvalidTarget
        if not isinstance(self.target, kinds):
            raise ConfigError(
                f"example {self.id}: target must be a PointTarget, BoxTarget, MaskTarget, "
                f"ActionTarget or InvalidTarget, got {type(self.target).__name__}"
            )
        if not isinstance(self.context, tuple | list):
            raise ConfigError(
                f"example {self.id}: context must be a list of images, "
                f"got {type(self.context).__name__}"
            )
        for what, img in (("image", self.image), *(("context image", c) for c in self.context)):
            usable = isinstance(img, str | os.PathLike | bytes) or callable(img)
            if not usable or img in ("", b""):
                raise ConfigError(
                    f"example {self.id}: {what} must be a path, encoded bytes or a zero-argument "
                    f"loader, got {type(img).__name__}"
                )
        object.__setattr__(self, "meta", _frozen(self.meta))
        object.__setattr__(self, "context", tuple(self.context))

    def load_image(self, **kwargs: Any) -> Image.Image:
        """The image as a new RGB Pillow image (keyword arguments go to ``load_image``)."""
        return _load(self.image, **kwargs)

    def load_context(self, **kwargs: Any) -> list[Image.Image]:
        """The context images, in order, as new RGB Pillow images (read now)."""
        return [_load(src, **kwargs) for src in self.context]

    def image_size(self) -> tuple[int, int]:
        """(width, height) as displayed; read from the header alone for a path or bytes."""
        src = self.image
        if callable(src) and not isinstance(src, str | os.PathLike):
            return self.load_image().size
        return header_size(src)

    def judge(
        self,
        *,
        tolerance: float = 0.0,
        space: ActionSpace | None = None,
        size: tuple[int, int] | None = None,
    ) -> Judge:
        """The ground truth as a judge, checked against the image (see :func:`check_target`).

        ``tolerance`` is the hit radius, in pixels, of a point or action target; an action
        target needs the example's ``space`` to know where it is drawn. ``size`` is the
        image's (width, height) when the caller has decoded it already; otherwise it is read
        from the header (a loader's image is decoded). A mask is read now and must have that
        size. Anything unusable is a one-line ``ConfigError`` naming the example.
        """
        try:
            tol = _check_tolerance(tolerance)
            return self._judge(tol, space, size)
        except ConfigError as exc:
            msg = " ".join(str(exc).split())
            prefix = f"example {self.id}: "
            raise ConfigError(msg if msg.startswith(prefix) else prefix + msg) from None

    def _judge(
        self, tolerance: float, space: ActionSpace | None, size: tuple[int, int] | None
    ) -> Judge:
        t = self.target
        if isinstance(t, InvalidTarget):
            raise ConfigError(t.reason)
        if isinstance(t, MaskTarget):
            mask = t.load()
            w, h = size or self.image_size()
            if mask.shape != (h, w):
                raise ConfigError(
                    f"mask is {mask.shape[1]}×{mask.shape[0]} but the image is {w}×{h}; the "
                    "mask must have the image's size"
                )
            if not mask.any():
                raise ConfigError("mask has no pixel set")
            return MaskJudge(mask)
        size = size or self.image_size()
        check_target(t, size)
        if isinstance(t, PointTarget):
            return PointJudge(t.x, t.y, tolerance)
        if isinstance(t, BoxTarget):
            return BoxJudge(t.x0, t.y0, t.x1, t.y1)
        if space is None:
            raise ConfigError("an action target needs its action space")
        if len(t.action) != len(space.low):
            raise ConfigError(
                f"the action has {len(t.action)} numbers, its space {type(space).__name__} "
                f"takes {len(space.low)}"
            )
        x, y = space.to_marks(np.array([t.action]), [0], 1.0)[0].center
        what = f"the reference action [{_shown(t.action)}] at pixel"
        check_inside(what, (float(x), float(y)), size)
        return PointJudge(float(x), float(y), tolerance)
