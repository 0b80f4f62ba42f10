"""The PIVOT loop: N iterations × E concurrent instances, aggregation, call budget and trace.

Each instance is a :class:`~pivot_vlm.engine.optimizer.PivotOptimizer` driven by the VLM: ask for
candidates, draw them, prompt, parse the selection, tell. Instances run concurrently on one
event loop and share one budget of calls. Their answers are combined by fitting (the mean of
the answers) or by one more VLM query that picks among them.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pivot_vlm.engine.agreement import Agreement
from pivot_vlm.engine.answers import combine, instance_answer
from pivot_vlm.engine.budget import Budget
from pivot_vlm.engine.calls import RunContext, direct_start, error_line, query, record_call
from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.distributions import Gaussian
from pivot_vlm.engine.optimizer import PivotOptimizer
from pivot_vlm.engine.result import InstanceResult, PivotResult, run_meta
from pivot_vlm.errors import ConfigError, NoAnswerError, PivotError
from pivot_vlm.judges import outcome, truth_judge
from pivot_vlm.prompting.images import ImageSource, downscale, load_source
from pivot_vlm.prompting.messages import context_parts
from pivot_vlm.prompting.render import draw_truth, render_marks
from pivot_vlm.prompting.zoom import View, zoom_view
from pivot_vlm.spaces import ActionSpace, ImagePoint, PixelSpace, extent
from pivot_vlm.trace.folder import check_writable, write_run
from pivot_vlm.trace.records import CallRecord, Trace
from pivot_vlm.vlm.base import VLM, closing, sent_side


async def arun(
    image: ImageSource,
    instruction: str,
    vlm: VLM,
    space: ActionSpace | Callable[[int, int], ActionSpace] | None = None,
    config: PivotConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    on_call: Callable[[CallRecord], None] | None = None,
    ground_truth: Mapping[str, Any] | None = None,
    live_trace: bool = False,
    context: Sequence[ImageSource] = (),
    report: bool = True,
) -> PivotResult:
    """Run PIVOT on ``image`` for ``instruction``.

    ``space`` is an action space, or a factory called with the image's width and height
    (default: :class:`ImagePoint` over the whole image). With ``out_dir`` the trace, images
    and report are written there — also when the run fails, so nothing paid for is lost.
    ``on_call`` sees each call's record as it completes (for progress display);
    ``ground_truth`` (e.g. ``{"box": [x0, y0, x1, y1]}``) is only recorded in the trace;
    ``live_trace`` rewrites ``out_dir/trace.json`` after every call (a server's runs).
    ``context`` images (earlier views from other places, for a target the current view does
    not show) are sent in order before the annotated ``image`` in every query, downscaled
    like it; the trace keeps them (``images/context0.jpg``, …). A direct-pointing start
    (``init="direct"``) is asked about ``image`` alone. ``report=False`` leaves a finished
    run's ``report.html`` unwritten (a server renders it when first asked for; a failed or
    interrupted run's folder still gets its report).
    """
    config = config or PivotConfig()
    if not isinstance(instruction, str) or not instruction.strip():
        raise ConfigError("instruction is empty: say what the VLM should find or do")
    instruction = instruction.strip()
    config.check_instruction(instruction)
    loaded = load_source(image)
    img = loaded.image
    w, h = img.size
    radius = config.marks_radius(img.size)
    if out_dir is not None:
        check_writable(Path(out_dir))
    side = sent_side(config.max_side, vlm)
    work, scale = downscale(img, side)
    shown = context_parts(context, max_side=side, image_format=config.image_format)
    if space is None:
        space = ImagePoint(w, h)
    elif isinstance(space, type) or (callable(space) and not isinstance(space, ActionSpace)):
        space = space(w, h)  # a factory: a space class, or a function of the image size
    if config.zoom is not None and not isinstance(space, ImagePoint):
        raise ConfigError(
            f"zoom needs a space whose actions are image pixels (point); {type(space).__name__}"
            " draws marks that a crop of the image may not show whole"
        )
    if config.init == "direct" and not isinstance(space, PixelSpace):
        raise ConfigError(
            f"init='direct' needs a space with from_pixel(pixel); {type(space).__name__} has none"
        )
    ctx = RunContext(
        image=img,
        work=work,
        scale=scale,
        instruction=instruction,
        space=space,
        vlm=vlm,
        config=config,
        template=config.template(),
        radius=radius,
        budget=Budget(
            config.max_calls,
            config.max_cost,
            1 if config.aggregate == "vlm" and config.parallel > 1 else 0,
        ),
        trace=Trace(
            meta=run_meta(img, instruction, space, vlm, config, ground_truth),
            source=work,
            source_png=loaded.png if work is img else None,  # as given: no need to encode it
            image_scale=scale,
            context=tuple(part.data for part in shown),
        ),
        on_call=on_call,
        context=shown,
        agree=None
        if config.agree_stop is None or config.parallel == 1
        else Agreement(config.parallel, config.agree_stop, extent(space)),
    )
    if out_dir is not None:
        ctx.trace.open(out_dir, live=live_trace)  # images go to disk as calls come back
    start = time.perf_counter()
    try:
        initial = await direct_start(ctx) if config.init == "direct" else None
        instances = await _run_instances(ctx, initial)
        action = await _aggregate(ctx, instances)
        answer = space.to_marks(action[None, :], [0], ctx.radius)[0]
    except BaseException as exc:  # also Ctrl-C: what was paid for is written before leaving
        ctx.trace.error = error_line(exc)
        ctx.trace.wall_s = time.perf_counter() - start
        if out_dir is not None:
            with contextlib.suppress(PivotError):  # the run's own error is the one to report
                write_run(ctx.trace, out_dir)
        raise
    pixel = answer.center
    ctx.trace.wall_s = time.perf_counter() - start
    judge = truth_judge(ground_truth)
    truth = None if judge is None else outcome(judge, pixel, img.size)
    ctx.trace.answer = {
        "action": [float(v) for v in action],
        "pixel": [float(pixel[0]), float(pixel[1])],
        "truth": truth,
        "instances": [
            {
                "instance": r.instance,
                "action": None if r.action is None else [float(v) for v in r.action],
                "iterations": r.iterations,
                "stop": r.stop,
            }
            for r in instances
        ],
    }
    ctx.trace.answer_image = draw_truth(
        render_marks(work, [answer.scaled(scale)], replace(config.style, fill=(0, 200, 0))),
        ground_truth,
        scale,
    )
    trace_path = report_path = None
    if out_dir is not None:
        if report:
            trace_path, report_path = write_run(ctx.trace, out_dir)
        else:
            trace_path = ctx.trace.write(out_dir)
    return PivotResult(
        action=action,
        pixel=pixel,
        calls=ctx.trace.calls,
        usage=ctx.trace.usage,
        wall_s=ctx.trace.wall_s,
        instances=instances,
        trace=ctx.trace,
        trace_path=trace_path,
        report_path=report_path,
        truth=truth,
    )


def run(
    image: ImageSource,
    instruction: str,
    vlm: VLM,
    space: ActionSpace | Callable[[int, int], ActionSpace] | None = None,
    config: PivotConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    on_call: Callable[[CallRecord], None] | None = None,
    ground_truth: Mapping[str, Any] | None = None,
    context: Sequence[ImageSource] = (),
) -> PivotResult:
    """Synchronous :func:`arun`; it starts its own event loop, so inside one use ``arun``.

    The loop ends with the run, so the VLM's connections opened in it are closed then
    (:func:`~pivot_vlm.vlm.base.closing`); the VLM stays usable for later runs.
    """
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        pass
    else:
        raise PivotError("run() was called inside a running event loop: use `await arun(...)`")

    work = arun(
        image,
        instruction,
        vlm,
        space,
        config,
        out_dir=out_dir,
        on_call=on_call,
        ground_truth=ground_truth,
        context=context,
    )
    return asyncio.run(closing(work, vlm))


async def _run_instances(ctx: RunContext, initial: Gaussian | None) -> tuple[InstanceResult, ...]:
    """All instances concurrently; an instance's failure cancels the others and is raised."""
    seeds = np.random.SeedSequence(ctx.config.seed).spawn(ctx.config.parallel)
    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(_run_instance(ctx, i, np.random.default_rng(s), initial))
                for i, s in enumerate(seeds)
            ]
    except BaseExceptionGroup as group:
        raise group.exceptions[0] from None
    return tuple(t.result() for t in tasks)


async def _run_instance(
    ctx: RunContext, index: int, rng: np.random.Generator, initial: Gaussian | None
) -> InstanceResult:
    cfg = ctx.config
    opt = PivotOptimizer(
        ctx.space,
        image_size=ctx.image.size,
        radius=ctx.radius,
        config=cfg.optimizer,
        rng=rng,
        initial=initial,
    )
    try:
        done, stop = await _iterate(ctx, index, opt)
    finally:  # also on failure: no instance waits for this one to agree
        answer = instance_answer(opt, cfg.answer)
        if ctx.agree is not None:
            ctx.agree.leave(index, answer)
    return InstanceResult(index, answer, done, stop, tuple(opt.votes))


async def _iterate(ctx: RunContext, index: int, opt: PivotOptimizer) -> tuple[int, str]:
    """One instance's iterations: how many were done and why they stopped."""
    cfg, stop, done = ctx.config, "iterations", 0
    for it in range(cfg.iterations):
        if (exhausted := ctx.budget.take()) is not None:
            stop = exhausted
            break
        view = _zoomed(ctx, opt)
        if view is None:
            cand = opt.ask()
        else:  # marks drawn at the working radius on the crop: smaller in the image as given
            cand = opt.ask(view.box, ctx.radius * ctx.scale / view.scale)
        record, ranked = await query(
            ctx, index, it, cand.marks, cand.actions, cfg.top_k, cand.shortfall, view
        )
        step = opt.tell(ranked)
        answer = instance_answer(opt, cfg.answer)
        record = replace(
            record,
            selected=step.selected,
            kept=step.kept,
            distribution=None if step.distribution is None else step.distribution.to_dict(),
            best=_as_tuple(opt.best),
            answer=_as_tuple(answer),
        )
        record_call(ctx, record, ctx.trace.iterations)
        if ctx.fatal is not None:
            raise ctx.fatal
        done += 1
        if cfg.early_stop is not None and not step.kept and opt.spread < cfg.early_stop:
            stop = "converged"
            break
        if ctx.agree is not None and it < cfg.iterations - 1:
            if await ctx.agree.report(index, it, answer):
                stop = "agreed"
                break
    return done, stop


def _zoomed(ctx: RunContext, opt: PivotOptimizer) -> View | None:
    """The crop this instance's next query shows (``config.zoom``), or None: the whole image
    (zoom off, or no fitted distribution yet, or a crop as large as the image)."""
    d = opt.distribution
    if ctx.config.zoom is None or d is None:
        return None
    return zoom_view(d.mean, d.std, ctx.image.size, ctx.work.size, ctx.config.zoom)


async def _aggregate(ctx: RunContext, instances: Sequence[InstanceResult]) -> np.ndarray:
    answers = [r.action for r in instances if r.action is not None]
    if not answers:
        errors = {r.error for r in ctx.trace.iterations if r.error}
        why = f"; last error: {sorted(errors)[-1]}" if errors else ""
        calls = ctx.trace.calls
        raise NoAnswerError(
            f"the VLM gave no usable selection in {calls} call{'s' if calls != 1 else ''}{why}",
            calls=calls,
            traces={"": ctx.trace},
        )
    stacked = np.stack(answers)
    if len(answers) == 1:
        return stacked[0]
    if ctx.config.aggregate == "vlm" and ctx.budget.take(for_aggregation=True) is None:
        labels = list(range(1, len(answers) + 1))
        marks = ctx.space.to_marks(stacked, labels, ctx.radius)
        record, ranked = await query(ctx, None, 0, marks, stacked, 1)
        record_call(ctx, replace(record, stage="aggregate"), ctx.trace.aggregation_calls)
        if ctx.fatal is not None:
            raise ctx.fatal
        if ranked:
            return stacked[ranked[0] - 1]
    votes = [v for r in instances for v in r.votes]
    return combine(ctx.config.aggregate, stacked, votes, ctx.space)


def _as_tuple(action: np.ndarray | None) -> tuple[float, ...] | None:
    return None if action is None else tuple(float(v) for v in action)
