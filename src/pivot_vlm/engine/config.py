"""A PIVOT run's settings, validated once: the loop's own, and the optimizer's it holds."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from pivot_vlm.engine.answers import ANSWERS, Answer
from pivot_vlm.engine.optimizer import DEFAULT_INIT_SAMPLES, OptimizerConfig
from pivot_vlm.errors import ConfigError
from pivot_vlm.parsing.points import get_format
from pivot_vlm.prompting.images import DEFAULT_MAX_SIDE
from pivot_vlm.prompting.render import MarkStyle, mark_radius
from pivot_vlm.prompting.templates import (
    DEFAULT_LAYOUT,
    PromptTemplate,
    Section,
    check_layout,
    get_template,
)
from pivot_vlm.validation import check_float, check_int

Aggregate = Literal["fit", "median", "pool", "vlm"]
AGGREGATES: tuple[Aggregate, ...] = ("fit", "median", "pool", "vlm")
# where a trace's config records the optimizer's settings: after the field named (as ever)
_TRACED_OPTIMIZER_FIELDS = {
    "iterations": ("samples", "init_samples"),
    "max_side": ("covariance", "min_std", "shrink", "spread"),
}


def _default_optimizer() -> OptimizerConfig:
    return OptimizerConfig(init_samples=DEFAULT_INIT_SAMPLES)


@dataclass(frozen=True)
class PivotConfig:
    """Settings of one PIVOT run: 3 iterations × 3 parallel instances of 10 samples, as the
    paper; unlike it, 25 on the first iteration and each instance answering its last fit's
    mean (measured in docs/benchmarks.md; ``engine.presets`` "paper" gives the paper's).

    ``optimizer`` says how each instance samples and refits (samples per iteration, the first
    iteration's count, covariance, spread floor); ``answer`` is each instance's estimate and
    ``aggregate`` how the instances' estimates combine (``engine.answers``); ``top_k`` labels
    are asked for per query; ``early_stop`` ends an instance once its spread falls below that
    fraction of the space; ``agree_stop`` ends every instance once, after an iteration, all
    instances' answers lie within that fraction of the space of their common mean
    (``engine.agreement``; the instances then go in step; no effect with one instance);
    ``max_calls`` caps the VLM calls of the whole run and ``max_cost``
    its spend in USD (no call starts once it is reached; calls already in flight finish, so
    parallel instances can pass it by a few calls); ``prompt`` names a built-in template or is
    one; ``layout`` orders preamble, image and task; ``init="direct"`` starts every instance
    from the VLM's own direct answer in ``point_format`` (a Gaussian of ``init_std`` × the
    space's extent around it; uniform if it gives none) instead of the whole space.
    ``zoom`` (beyond the paper; None: off) makes every query of an instance with a fitted
    distribution show the crop around it (mean ± 3σ, the image's aspect ratio, sides at
    least ``zoom`` × the image's), upscaled to the working size with marks at the working
    radius (``prompting.zoom``); it needs a space whose actions are image pixels.
    ``image_format``/``max_side`` say how the annotated image is sent: a larger image is
    downscaled once, before drawing, to ``max_side`` pixels on its longer side (None: never),
    which every hosted VLM would do anyway; answers stay in pixels of the image as given.
    """

    iterations: int = 3
    parallel: int = 3
    optimizer: OptimizerConfig = field(default_factory=_default_optimizer)
    aggregate: Aggregate = "fit"
    answer: Answer = "mean"
    top_k: int = 3
    seed: int = 0
    early_stop: float | None = None
    agree_stop: float | None = None
    zoom: float | None = None
    max_calls: int | None = None
    max_cost: float | None = None
    prompt: str | PromptTemplate = "default"
    layout: tuple[Section, ...] = DEFAULT_LAYOUT
    system_prompt: str | None = None
    style: MarkStyle = field(default_factory=MarkStyle)
    image_format: Literal["png", "jpeg"] = "jpeg"
    max_side: int | None = DEFAULT_MAX_SIDE
    vlm_options: tuple[tuple[str, Any], ...] = ()
    init: Literal["uniform", "direct"] = "uniform"
    point_format: str = "gemini"
    init_std: float = 0.1

    def __post_init__(self) -> None:
        check_int("iterations", self.iterations, 1, 100)
        check_int("parallel", self.parallel, 1, 64)
        check_int("top_k", self.top_k, 1, 99)
        check_int("seed", self.seed, 0, 2**63 - 1)
        if not isinstance(self.optimizer, OptimizerConfig):
            raise ConfigError(
                f"optimizer must be an OptimizerConfig, got {type(self.optimizer).__name__}"
            )
        if self.aggregate not in AGGREGATES:
            raise ConfigError(f"aggregate must be one of {AGGREGATES}, got {self.aggregate!r}")
        if self.answer not in ANSWERS:
            raise ConfigError(f"answer must be one of {ANSWERS}, got {self.answer!r}")
        if self.early_stop is not None:
            check_float("early_stop", self.early_stop, 0.0, 1.0, low_open=True)
        if self.agree_stop is not None:
            check_float("agree_stop", self.agree_stop, 0.0, 1.0, low_open=True)
        if self.zoom is not None:
            check_float("zoom", self.zoom, 0.0, 1.0, low_open=True)
        if self.max_calls is not None:
            check_int("max_calls", self.max_calls, 1, 10**6)
        if self.max_cost is not None:
            check_float("max_cost", self.max_cost, 0.0, 1e9, low_open=True)
        if self.image_format not in ("png", "jpeg"):
            raise ConfigError(f"image_format must be 'png' or 'jpeg', got {self.image_format!r}")
        if self.max_side is not None:
            check_int("max_side", self.max_side, 32, 100_000)
        if self.init not in ("uniform", "direct"):
            raise ConfigError(f"init must be 'uniform' or 'direct', got {self.init!r}")
        get_format(self.point_format)
        check_float("init_std", self.init_std, 0.0, 1.0, low_open=True)
        opt = self.optimizer
        smallest = opt.fewest
        if self.top_k > smallest:
            raise ConfigError(
                f"top_k must be at most the number of samples ({smallest}), got {self.top_k}"
            )
        smallest = min(smallest, 99)
        self.template().render("x", k=self.top_k, labels=range(1, smallest + 1))  # fails now
        check_layout(self.layout)

    def check_instruction(self, instruction: str) -> None:
        """ConfigError unless this run's prompt holds ``instruction`` (within its size limit)."""
        most = self.optimizer.most
        self.template().render(instruction, k=self.top_k, labels=range(1, most + 1))

    def marks_radius(
        self, size: tuple[int, int], fix: str = "give a smaller radius or a larger image"
    ) -> float:
        """The marks' radius on an image of ``size``; ConfigError (ending with ``fix``) when a
        mark cannot fit on it."""
        w, h = size
        radius = mark_radius(w, h, self.style)
        if 2 * radius > min(w, h):
            raise ConfigError(
                f"the {w}x{h} image is too small for marks of radius {radius:.1f} px; {fix}"
            )
        return radius

    def template(self) -> PromptTemplate:
        return self.prompt if isinstance(self.prompt, PromptTemplate) else get_template(self.prompt)

    def to_dict(self) -> dict[str, Any]:
        """The trace's record of the settings (the optimizer's flattened in, as ever)."""
        d: dict[str, Any] = {}
        for f in fields(self):  # asdict would deep-copy
            if f.name != "optimizer":
                d[f.name] = getattr(self, f.name)
            for k in _TRACED_OPTIMIZER_FIELDS.get(f.name, ()):
                d[k] = getattr(self.optimizer, k)
        d["prompt"] = self.template().name
        d["layout"] = list(self.layout)
        d["style"] = asdict(self.style)
        d["vlm_options"] = dict(self.vlm_options)
        return d
