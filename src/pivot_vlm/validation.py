"""Range checks for configuration values: one-line ConfigErrors that name the field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pivot_vlm.errors import ConfigError


def is_number(value: Any) -> bool:
    """Whether ``value`` is a finite int or float (a bool is not a number here)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def check_int(name: str, value: int, low: int, high: int) -> None:
    """Raise unless ``value`` is an integer in [low, high]."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or not low <= value <= high
    ):
        raise ConfigError(f"{name} must be an integer from {low} to {high}, got {value!r}")


def check_float(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    """Raise unless ``value`` is a finite number in [low, high] (or (low, high])."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (low < value if low_open else low <= value) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ConfigError(f"{name} must be in {bracket}{low:g}, {high:g}], got {value!r}")
