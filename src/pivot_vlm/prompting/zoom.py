"""Zoom (``PivotConfig.zoom``, beyond the paper): a query that shows the crop around the
current distribution instead of the whole image.

The crop is centred on the distribution's mean (moved inside the image), spans ±3σ on each
axis, keeps the image's aspect ratio and is never smaller than ``min_frac`` of the image's
sides. It is cut from the image as given and resized to the working size (the size the
whole image is sent at), and the marks are drawn on it at the working radius, so each
covers a smaller part of the image as given and candidates can lie closer together: with
non-overlapping marks the resolution is bounded by the mark size, and zoom lowers that
bound. Candidates are still sampled, and answers still mapped, in pixels of the image as
given: only where a mark is drawn changes (:meth:`View.place`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from PIL import Image

from pivot_vlm.marks import Mark, Point

SIGMAS = 3.0  # the crop spans the mean ± this many standard deviations
DEFAULT_MIN_FRAC = 0.25  # --zoom's smallest crop, as a fraction of the image's sides

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class View:
    """A crop ``box`` (x0, y0, x1, y1) of the image as given, shown at ``size`` (the working
    size): ``scale`` shown pixels per pixel of the image as given."""

    box: Box
    size: tuple[int, int]

    @property
    def scale(self) -> float:
        return self.size[0] / (self.box[2] - self.box[0])

    def place(self, marks: Sequence[Mark]) -> list[Mark]:
        """``marks`` (pixels of the image as given) where they are drawn on the crop."""
        return [_moved(m, self.box[:2]).scaled(self.scale) for m in marks]

    def crop(self, image: Image.Image) -> Image.Image:
        """The crop of ``image`` (the image as given), resized to the working size."""
        return image.resize(self.size, Image.Resampling.BICUBIC, box=self.box)


def zoom_view(
    mean: Sequence[float],
    std: Sequence[float],
    image_size: tuple[int, int],
    work_size: tuple[int, int],
    min_frac: float,
) -> View | None:
    """The crop around a distribution of pixels (``mean``, per-axis ``std``) on an image of
    ``image_size`` sent at ``work_size``; None when the crop would be the whole image."""
    w, h = image_size
    ww, wh = work_size
    aspect = wh / ww  # the crop's height per width: exactly the working size's, so both
    sx, sy = float(std[0]), float(std[1])  # axes are scaled alike
    half_w = max(SIGMAS * sx, SIGMAS * sy / aspect, min_frac * w / 2)
    half_h = half_w * aspect
    if half_w >= w / 2 or half_h >= h / 2:
        return None
    cx = float(np.clip(mean[0], half_w, w - half_w))
    cy = float(np.clip(mean[1], half_h, h - half_h))
    return View((cx - half_w, cy - half_h, cx + half_w, cy + half_h), (ww, wh))


def _moved(mark: Mark, offset: tuple[float, float]) -> Mark:
    dx, dy = offset

    def move(p: Point) -> Point:
        return (p[0] - dx, p[1] - dy)

    return replace(
        mark,
        center=move(mark.center),
        origin=None if mark.origin is None else move(mark.origin),
        path=tuple(move(p) for p in mark.path),
    )
