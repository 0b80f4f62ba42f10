"""The action-space protocol: what PIVOT needs to know about the thing it optimises.

A space is a set of valid actions in R^d (gymnasium-style ``low``/``high`` bounds, plus
whatever finer validity its ``sample``/``clip`` encode) and the geometry of the visual
prompt: ``to_marks`` says where each action is drawn on the image. The optimiser samples and
refits in action coordinates; only ``to_marks`` knows about pixels; ``distance`` is how
answers are compared (evaluations score with it). A new space needs these six members and
nothing else in the package changes; one that can map a pixel back to an action also
implements :class:`PixelSpace`, and one that can say where its marks sit without drawing
them implements :class:`MarkCenters` (the optimiser then builds marks only for the actions
it keeps).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from pivot_vlm.marks import Mark


@runtime_checkable
class ActionSpace(Protocol):
    """A space of continuous actions that can be drawn as labelled marks."""

    @property
    def low(self) -> np.ndarray:
        """Lower bounds of the actions, shape (d,)."""
        ...

    @property
    def high(self) -> np.ndarray:
        """Upper bounds of the actions, shape (d,)."""
        ...

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` actions drawn uniformly from the whole valid set, shape (n, d)."""
        ...

    def clip(self, actions: np.ndarray) -> np.ndarray:
        """The nearest valid action to each row of ``actions``, shape (n, d)."""
        ...

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """How far apart actions are, in the space's own units (broadcasting over rows)."""
        ...

    def to_marks(self, actions: np.ndarray, labels: Sequence[int], radius: float) -> list[Mark]:
        """Where each action is drawn: one mark per row, with the given label and radius."""
        ...


@runtime_checkable
class PixelSpace(Protocol):
    """A space that can also map a pixel back to an action: the inverse of ``to_marks`` for
    an answer given as a point (``init="direct"`` and the direct baseline need it)."""

    def from_pixel(self, pixel: tuple[float, float]) -> np.ndarray:
        """The action whose mark is drawn at ``pixel``, shape (d,)."""
        ...


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between actions, broadcasting over leading axes."""
    return np.linalg.norm(np.asarray(a, float) - np.asarray(b, float), axis=-1)


def as_actions(actions: np.ndarray | Sequence[Sequence[float]], dim: int) -> np.ndarray:
    """``actions`` as a float array of shape (n, dim); a single action becomes one row."""
    arr = np.asarray(actions, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"actions must have shape (n, {dim}), got {arr.shape}")
    return arr


def extent(space: ActionSpace) -> np.ndarray:
    """Size of the space's bounding box along each dimension."""
    return np.asarray(space.high, float) - np.asarray(space.low, float)


@runtime_checkable
class MarkCenters(Protocol):
    """A space whose marks' centres can be computed for many actions at once: for every
    ``actions``, ``labels`` and ``radius``, ``to_marks`` gives marks centred exactly at
    these points (the same floats) with radius ``radius``, each mark a function of its own
    action alone (the optimiser makes the marks of the draws it keeps in a later call)."""

    def mark_centers(self, actions: np.ndarray) -> np.ndarray:
        """Where each action's mark sits, shape (n, 2) pixels."""
        ...
