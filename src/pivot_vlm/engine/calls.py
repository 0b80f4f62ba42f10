"""One VLM call of a run: what every call shares, drawing and asking, recording.

:class:`RunContext` is a run's shared state; :func:`query` draws the candidates (on the
whole working image, or on a zoomed crop: ``prompting.zoom``), asks the VLM and parses its
selection; :func:`direct_start` is ``init="direct"``'s one direct-pointing question.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image

from pivot_vlm.baselines.direct import ask_point
from pivot_vlm.engine.agreement import Agreement
from pivot_vlm.engine.budget import Budget
from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.distributions import Gaussian
from pivot_vlm.errors import PivotError, VLMError, one_line
from pivot_vlm.marks import Mark
from pivot_vlm.parsing.selection import parse_selection
from pivot_vlm.prompting.render import encode_image, render_marks
from pivot_vlm.prompting.templates import PromptTemplate, build_messages, to_best_first
from pivot_vlm.prompting.zoom import View
from pivot_vlm.spaces import ActionSpace, PixelSpace, extent
from pivot_vlm.trace.records import CallRecord, Trace
from pivot_vlm.usage import Usage
from pivot_vlm.vlm.base import VLM, ImagePart, request_fingerprint


@dataclass
class RunContext:
    """What every call of one run shares."""

    image: Image.Image
    work: Image.Image
    scale: float
    instruction: str
    space: ActionSpace
    vlm: VLM
    config: PivotConfig
    template: PromptTemplate
    radius: float
    budget: Budget
    trace: Trace
    on_call: Callable[[CallRecord], None] | None
    fatal: VLMError | None = None  # a failure no later call can escape: the run stops
    context: tuple[ImagePart, ...] = ()  # sent before the current view in every query
    agree: Agreement | None = None  # agree_stop's shared check of the instances


async def direct_start(ctx: RunContext) -> Gaussian | None:
    """Ask for a direct point once; the Gaussian around it, or None (start uniform)."""
    if ctx.budget.take() is not None:
        return None
    cfg = ctx.config
    ans = await ask_point(
        ctx.vlm,
        ctx.work,
        ctx.instruction,
        fmt=cfg.point_format,
        scale=ctx.scale,
        image_format=cfg.image_format,
        options=dict(cfg.vlm_options),
    )
    ctx.budget.pay(ans.usage)
    initial = None
    if ans.pixel is not None:
        assert isinstance(ctx.space, PixelSpace)  # checked before the run
        mean = ctx.space.clip(ctx.space.from_pixel(ans.pixel)[None, :])[0]
        std = cfg.init_std * extent(ctx.space)
        if cfg.optimizer.covariance == "isotropic":
            std = np.full_like(std, std.max())
        initial = Gaussian(mean, np.diag(std**2), cfg.optimizer.covariance)
    ctx.trace.meta["init"] = {
        "method": "direct",
        "format": cfg.point_format,
        "pixel": None if ans.pixel is None else list(ans.pixel),
    }
    record = CallRecord(
        instance=None,
        index=0,
        image=ans.image,
        marks=(),
        actions=np.empty((0, len(ctx.space.low))),
        prompt=ans.prompt,
        response=ans.response,
        error=ans.error,
        parsed=(),
        selected=(),
        kept=initial is None,
        distribution=None if initial is None else initial.to_dict(),
        latency_s=ans.latency_s,
        usage=ans.usage,
        request_sha256=request_fingerprint(ans.messages),
        stage="init",
    )
    record_call(ctx, record, ctx.trace.init_calls)
    return initial


async def query(
    ctx: RunContext,
    instance: int | None,
    index: int,
    marks: Sequence[Mark],
    actions: np.ndarray,
    k: int,
    shortfall: int = 0,
    view: View | None = None,
) -> tuple[CallRecord, list[int]]:
    """Draw ``marks`` (on ``view``'s crop, when zoomed), ask the VLM for its ``k`` best,
    parse; a failed call selects nothing."""
    if view is None:
        base, scale, drawn = ctx.work, ctx.scale, [m.scaled(ctx.scale) for m in marks]
        box, source = None, None
    else:
        base, scale, drawn = view.crop(ctx.image), view.scale, view.place(marks)
        box, source = view.box, ctx.image.size
    annotated = render_marks(base, drawn, ctx.config.style)
    enc = encode_image(annotated, format=ctx.config.image_format)
    part = ImagePart(
        enc.data, enc.mime, enc.width, enc.height, scale, tuple(marks), view=box, source_size=source
    )
    labels = [m.label for m in marks]
    k = min(k, len(labels))  # fewer marks fit than were asked for
    messages = build_messages(
        ctx.template,
        ctx.instruction,
        part,
        k=k,
        labels=labels,
        layout=ctx.config.layout,
        system=ctx.config.system_prompt,
        context=ctx.context,
    )
    prompt = "\n\n".join(m.text for m in messages)
    response = error = finish_reason = None
    cached = False
    usage = Usage()
    start = time.perf_counter()
    try:
        completion = await ctx.vlm.complete(messages, **dict(ctx.config.vlm_options))
        response, usage = completion.text, completion.usage
        finish_reason, cached = completion.finish_reason, completion.cached
    except Exception as exc:  # recorded; the instance keeps its distribution and goes on
        error = error_line(exc)
        if isinstance(exc, VLMError) and exc.fatal:
            ctx.fatal = exc
    latency = time.perf_counter() - start
    ctx.budget.pay(usage)
    parsed = parse_selection(response or "", labels)
    ranked = to_best_first(parsed, ctx.template.ranking)[:k]
    record = CallRecord(
        instance=instance,
        index=index,
        image=enc.data,
        marks=tuple(marks),
        actions=np.asarray(actions, float),
        prompt=prompt,
        response=response,
        error=error,
        parsed=tuple(parsed),
        selected=tuple(ranked),
        kept=not ranked,
        distribution=None,
        latency_s=latency,
        usage=usage,
        request_sha256=request_fingerprint(messages),
        shortfall=shortfall,
        finish_reason=finish_reason,
        cached=cached,
        view=box,
    )
    return record, ranked


def record_call(ctx: RunContext, record: CallRecord, into: list[CallRecord]) -> None:
    record = ctx.trace.add(record, into)
    if ctx.on_call is not None:
        ctx.on_call(record)


def error_line(exc: BaseException) -> str:
    """A run's error for the trace: our own messages as they are, anything else with its type;
    Ctrl-C, a terminating signal or a cancelled task is ``interrupted``."""
    if isinstance(exc, KeyboardInterrupt | asyncio.CancelledError):
        return "interrupted"
    text = one_line(exc)
    return text if isinstance(exc, PivotError) else f"{type(exc).__name__}: {text}"
