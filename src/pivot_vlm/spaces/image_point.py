"""``ImagePoint``: a pixel location, drawn as a numbered circle (RefCOCO-style pointing)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pivot_vlm.errors import ConfigError
from pivot_vlm.marks import Mark
from pivot_vlm.spaces.base import as_actions, distance


@dataclass(frozen=True)
class ImagePoint:
    """Any point (x, y) of a ``width`` × ``height`` image; the action is the pixel itself."""

    width: int
    height: int

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"image size must be at least 1x1, got {self.width}x{self.height}")

    @property
    def low(self) -> np.ndarray:
        return np.zeros(2)

    @property
    def high(self) -> np.ndarray:
        return np.array([float(self.width), float(self.height)])

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.low, self.high, size=(n, 2))

    def clip(self, actions: np.ndarray) -> np.ndarray:
        return np.clip(as_actions(actions, 2), self.low, self.high)

    def from_pixel(self, pixel: tuple[float, float]) -> np.ndarray:
        """The action whose mark sits at ``pixel`` (used to start from a direct guess)."""
        return self.clip(np.asarray(pixel, float))[0]

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return distance(a, b)

    def mark_centers(self, actions: np.ndarray) -> np.ndarray:
        return as_actions(actions, 2)

    def to_marks(self, actions: np.ndarray, labels: Sequence[int], radius: float) -> list[Mark]:
        pts = as_actions(actions, 2).tolist()  # Python floats, at once
        return [
            Mark(label=int(lab), center=(x, y), radius=radius)
            for lab, (x, y) in zip(labels, pts, strict=True)
        ]
