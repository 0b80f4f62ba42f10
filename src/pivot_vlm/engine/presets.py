"""Named presets: sets of settings one flag away (``--preset paper``).

``paper`` is the algorithm as the paper describes it and as this library ran it before
issue 13: 10 samples on every iteration (the first included), the fit as it is, each
instance answering the candidate the VLM ranked first, the instances' answers averaged,
no zoom.
``default`` is the library's defaults, ``PivotConfig()``: 25 samples on the first iteration
and each instance answering its last fit's mean (``docs/benchmarks.md`` says why). An
explicit ``OptimizerConfig`` is taken as it is: its ``init_samples`` defaults to ``samples``.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.optimizer import DEFAULT_INIT_SAMPLES, OptimizerConfig
from pivot_vlm.errors import ConfigError

# the fields a preset sets; "optimizer" holds OptimizerConfig fields
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "paper": MappingProxyType(
            {
                "answer": "best",
                "aggregate": "fit",
                "zoom": None,
                "optimizer": MappingProxyType({"samples": 10, "init_samples": None, "spread": 1.0}),
            }
        ),
        "default": MappingProxyType(
            {"optimizer": MappingProxyType({"init_samples": DEFAULT_INIT_SAMPLES})}
        ),
    }
)


def preset_config(
    name: str | None, *, optimizer: Mapping[str, Any] | None = None, **fields: Any
) -> PivotConfig:
    """A :class:`PivotConfig` from the preset ``name`` (None: the library's defaults) with
    ``fields`` and ``optimizer`` (OptimizerConfig fields) on top of it."""
    if name is None:
        name = "default"
    if name not in PRESETS:
        raise ConfigError(f"preset must be one of {tuple(PRESETS)}, got {name!r}")
    chosen = dict(PRESETS[name])
    opt = {**chosen.pop("optimizer", {}), **(optimizer or {})}
    return PivotConfig(optimizer=OptimizerConfig(**opt), **{**chosen, **fields})
