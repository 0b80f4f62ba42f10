"""``Arrow2D``: an offset from an origin pixel, drawn as an arrow ending in a numbered circle.

The origin is the robot's end-effector in the image, the image centre (wrist camera) or the
bottom centre (navigation from a head camera). The action is the offset (dx, dy) in pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pivot_vlm.errors import ConfigError
from pivot_vlm.marks import Mark, Point
from pivot_vlm.spaces.base import as_actions, distance

ORIGINS = ("center", "bottom")


@dataclass(frozen=True)
class Arrow2D:
    """Offsets from ``origin`` that keep the arrow's end inside the image.

    ``max_length`` (pixels) bounds the offset's length; None means only the image bounds it.
    """

    width: int
    height: int
    origin: Point
    max_length: float | None = None

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"image size must be at least 1x1, got {self.width}x{self.height}")
        ox, oy = self.origin
        if not (0 <= ox <= self.width and 0 <= oy <= self.height):
            raise ConfigError(
                f"arrow origin {ox:g},{oy:g} is outside the {self.width}x{self.height} image"
            )
        if self.max_length is not None and not self.max_length > 0:
            raise ConfigError(f"max_length must be > 0 pixels, got {self.max_length}")

    @classmethod
    def from_image(
        cls,
        width: int,
        height: int,
        origin: str | Point = "center",
        max_length: float | None = None,
    ) -> Arrow2D:
        """An arrow space whose origin is ``"center"``, ``"bottom"`` (centre) or a pixel."""
        if isinstance(origin, str):
            if origin == "center":
                origin = (width / 2, height / 2)
            elif origin == "bottom":
                origin = (width / 2, float(height))
            else:
                raise ConfigError(f"origin must be one of {ORIGINS} or a pixel x,y, got {origin!r}")
        return cls(width, height, (float(origin[0]), float(origin[1])), max_length)

    @property
    def low(self) -> np.ndarray:
        lo = -np.asarray(self.origin, float)
        if self.max_length is not None:
            lo = np.maximum(lo, -self.max_length)
        return lo

    @property
    def high(self) -> np.ndarray:
        hi = np.array([self.width, self.height], float) - np.asarray(self.origin, float)
        if self.max_length is not None:
            hi = np.minimum(hi, self.max_length)
        return hi

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform over the valid set: the image rectangle intersected with the length disc."""
        if self.max_length is None:
            return rng.uniform(self.low, self.high, size=(n, 2))
        out = np.empty((0, 2))
        while len(out) < n:  # the disc covers ≥ 1/4 of its box around an in-image origin
            draws = rng.uniform(self.low, self.high, size=(4 * n, 2))
            out = np.concatenate([out, draws[np.linalg.norm(draws, axis=1) <= self.max_length]])
        return out[:n]

    def clip(self, actions: np.ndarray) -> np.ndarray:
        arr = np.clip(as_actions(actions, 2), self.low, self.high)
        if self.max_length is not None:
            norms = np.linalg.norm(arr, axis=1, keepdims=True)
            arr = np.where(
                norms > self.max_length, arr * (self.max_length / np.maximum(norms, 1e-12)), arr
            )
        return arr

    def from_pixel(self, pixel: tuple[float, float]) -> np.ndarray:
        """The offset whose arrow ends at ``pixel`` (clipped into the valid set)."""
        return self.clip(np.asarray(pixel, float) - np.asarray(self.origin, float))[0]

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return distance(a, b)

    def mark_centers(self, actions: np.ndarray) -> np.ndarray:
        return np.asarray(self.origin, float) + as_actions(actions, 2)

    def to_marks(self, actions: np.ndarray, labels: Sequence[int], radius: float) -> list[Mark]:
        ox, oy = self.origin
        tips = self.mark_centers(actions).tolist()  # where mark_centers says, by construction
        return [
            Mark(label=int(lab), center=(x, y), radius=radius, origin=(ox, oy))
            for lab, (x, y) in zip(labels, tips, strict=True)
        ]
