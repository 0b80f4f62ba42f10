"""What each configuration does with one example: PIVOT and the paper's baselines.

Every method returns a :class:`Prediction` in pixels of the original image. PIVOT sends an
example's context images (earlier views from other places) before its image in every query;
the baselines see the image alone. A method never
raises for a model's failure: no answer, a refusal or a call that kept failing is a
prediction without a pixel and with ``error`` set, counted as a miss. Only bad settings
(ConfigError) propagate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pivot_vlm.baselines.direct import apoint
from pivot_vlm.baselines.regions import ask_region
from pivot_vlm.datasets.example import ActionTarget, Example, InvalidTarget, MaskTarget
from pivot_vlm.engine.result import PivotResult
from pivot_vlm.engine.runner import arun
from pivot_vlm.errors import ConfigError, NoAnswerError, VLMError, one_line
from pivot_vlm.evaluation.settings import EvalSettings
from pivot_vlm.spaces import ActionSpace, Arrow2D, ImagePoint
from pivot_vlm.trace.records import CallRecord
from pivot_vlm.validation import is_number
from pivot_vlm.vlm.base import VLM, Usage


@dataclass(frozen=True)
class Prediction:
    """One method's answer on one example; ``iteration_pixels`` is PIVOT's estimate after
    each iteration (for the error-per-iteration figure)."""

    pixel: tuple[float, float] | None
    calls: int = 0
    usage: Usage = field(default_factory=Usage)
    wall_s: float = 0.0
    error: str | None = None
    iteration_pixels: tuple[tuple[float, float] | None, ...] = ()
    response: str | None = None
    trace: str | None = None
    answered: int = 0  # calls the model answered (the rest raised)
    action: tuple[float, ...] | None = None  # in the example's space, where the method has one

    def to_dict(self) -> dict[str, Any]:
        return {
            "pixel": None if self.pixel is None else list(self.pixel),
            "calls": self.calls,
            "usage": self.usage.to_dict(),
            "wall_s": round(self.wall_s, 4),
            "error": self.error,
            "iteration_pixels": [None if p is None else list(p) for p in self.iteration_pixels],
            "response": self.response,
            "trace": self.trace,
            "answered": self.answered,
            "action": None if self.action is None else list(self.action),
        }


def example_space(example: Example, size: tuple[int, int]) -> ActionSpace:
    """The example's action space: an image point unless its ``meta`` asks for arrows
    (``space: arrow`` with ``origin``: center, bottom or [x, y])."""
    w, h = size
    kind = example.meta.get("space", "point")
    if kind == "point":
        return ImagePoint(w, h)
    if kind == "arrow":
        origin = example.meta.get("origin", "bottom")
        length = example.meta.get("max_length")
        if not isinstance(origin, str) and not (
            isinstance(origin, list | tuple) and _numbers(origin, 2)
        ):
            raise ConfigError(
                f"example {example.id}: origin must be center, bottom or [x, y], got {origin!r}"
            )
        if length is not None and not _numbers([length], 1):
            raise ConfigError(f"example {example.id}: max_length must be a number, got {length!r}")
        where = tuple(float(v) for v in origin) if isinstance(origin, list | tuple) else origin
        return Arrow2D.from_image(w, h, where, length)  # type: ignore[arg-type]
    raise ConfigError(f"example {example.id}: space must be point or arrow, got {kind!r}")


def _numbers(values: Any, n: int) -> bool:
    return len(values) == n and all(is_number(v) for v in values)


async def predict(
    example: Example,
    settings: EvalSettings,
    seed: int,
    vlm: VLM | None,
    *,
    image: Image.Image | None = None,
    space: ActionSpace | None = None,
    trace_dir: Path | None = None,
) -> Prediction:
    """Run ``settings`` on ``example`` once (``vlm`` may be None only for ``random``);
    ``image`` and ``space`` are the example's, if the caller has them already."""
    image = image if image is not None else example.load_image()
    if settings.method == "random":
        return _random(example, image.size, seed)
    if vlm is None:
        raise ConfigError(f"method {settings.method} needs a VLM")
    if settings.method == "pivot":
        space = space if space is not None else example_space(example, image.size)
        return await _pivot(example, image, space, settings, seed, vlm, trace_dir)
    if settings.method == "direct":
        return await _direct(example, image, settings, vlm)
    return await _text(example, image, vlm)


def _random(example: Example, size: tuple[int, int], seed: int) -> Prediction:
    """A uniform pixel: the floor any method must beat (seeded by example and seed)."""
    digest = np.frombuffer(example.id.encode(), np.uint8)
    rng = np.random.default_rng([seed, *digest.tolist()])
    w, h = size
    return Prediction((float(rng.uniform(0, w)), float(rng.uniform(0, h))))


async def _pivot(
    example: Example,
    image: Image.Image,
    space: ActionSpace,
    settings: EvalSettings,
    seed: int,
    vlm: VLM,
    trace_dir: Path | None,
) -> Prediction:
    records: list[CallRecord] = []
    truth = _ground_truth(example)
    start = time.perf_counter()
    try:
        result = await arun(
            image,
            example.instruction,
            vlm,
            space,
            settings.pivot_config(seed),
            out_dir=trace_dir,
            on_call=records.append,
            ground_truth=truth,
            context=example.load_context(),
        )
    except (NoAnswerError, VLMError) as exc:
        return Prediction(
            None,
            len(records),
            _usage(records),
            time.perf_counter() - start,
            error=one_line(exc),
            iteration_pixels=_iteration_pixels(records, space, settings),
            trace=None if trace_dir is None else str(trace_dir),
            answered=sum(1 for r in records if r.error is None),
        )
    return _from_result(result, space, settings, records)


def _from_result(
    result: PivotResult, space: ActionSpace, settings: EvalSettings, records: list[CallRecord]
) -> Prediction:
    return Prediction(
        (float(result.pixel[0]), float(result.pixel[1])),
        result.calls,
        result.usage,
        result.wall_s,
        iteration_pixels=_iteration_pixels(
            records, space, settings, (float(result.pixel[0]), float(result.pixel[1]))
        ),
        trace=None if result.trace_path is None else str(result.trace_path.parent),
        answered=sum(1 for r in records if r.error is None),
        action=tuple(float(v) for v in result.action),
    )


def _iteration_pixels(
    records: list[CallRecord],
    space: ActionSpace,
    settings: EvalSettings,
    final: tuple[float, float] | None = None,
) -> tuple[tuple[float, float] | None, ...]:
    """After each iteration, the answer the run would have given had it stopped there,
    computed as the final answer is: each instance's estimate so far (by the config's
    ``answer``: its top-ranked candidate, its fitted mean, …), combined by their mean. After
    the last iteration it is the run's own answer (``final``), so ``distance@N`` is the final
    distance whatever the combination."""
    latest: dict[int, np.ndarray] = {}
    by_iter: dict[int, list[CallRecord]] = {}
    for r in records:
        if r.stage == "iteration" and r.instance is not None:
            by_iter.setdefault(r.index, []).append(r)
    out: list[tuple[float, float] | None] = []
    for i in range(settings.iterations):
        for r in by_iter.get(i, []):
            estimate = r.answer if r.answer is not None else r.best
            if estimate is not None:
                latest[r.instance] = np.asarray(estimate, float)  # type: ignore[index]
        if not latest:
            out.append(None)
            continue
        mean = space.clip(np.mean(list(latest.values()), axis=0)[None, :])
        x, y = space.to_marks(mean, [0], 1.0)[0].center
        out.append((float(x), float(y)))
    if final is not None and out:
        out[-1] = final
    return tuple(out)


async def _direct(
    example: Example, image: Image.Image, settings: EvalSettings, vlm: VLM
) -> Prediction:
    ans = await apoint(image, example.instruction, vlm, fmt=settings.point_format)
    error = ans.error
    if error is None and ans.pixel is None:
        error = "no point in the reply"
    return Prediction(
        ans.pixel,
        1,
        ans.usage,
        ans.latency_s,
        error=error,
        response=ans.response,
        answered=int(ans.error is None),  # a reply without a point is a scored miss
    )


async def _text(example: Example, image: Image.Image, vlm: VLM) -> Prediction:
    """The text-only baseline (:func:`~pivot_vlm.baselines.regions.ask_region`)."""
    ans = await ask_region(image, example.instruction, vlm)
    if ans.response is None:  # the call failed: not answered, retried on resume
        return Prediction(None, 1, Usage(), ans.latency_s, error=ans.error)
    return Prediction(
        ans.pixel,
        1,
        ans.usage,
        ans.latency_s,
        error=ans.error,
        response=ans.response,
        answered=1,
    )


def _ground_truth(example: Example) -> dict[str, Any]:
    """The target as the trace records it: ``{"box": [...]}``, ``{"action": [...]}``, …"""
    t = example.target
    if isinstance(t, InvalidTarget):
        return {"invalid": t.reason}
    if isinstance(t, MaskTarget):
        return {"mask": str(t.source) if isinstance(t.source, str | Path) else "in memory"}
    if isinstance(t, ActionTarget):
        return {"action": list(t.action)}
    name = type(t).__name__.removesuffix("Target").lower()
    return {name: [float(v) for v in vars(t).values()]}


def _usage(records: list[CallRecord]) -> Usage:
    total = Usage()
    for r in records:
        total = total + r.usage
    return total
