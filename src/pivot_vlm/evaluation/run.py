"""Run configurations × seeds over a dataset with bounded concurrency, into the store.

Examples are read lazily and at most ``concurrency`` are in flight, so memory stays flat
however long the dataset; each result is committed as it completes. With ``resume`` the
finished (example, configuration, seed) triples are skipped.
"""

from __future__ import annotations

import asyncio
import hashlib
import re
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from pivot_vlm.datasets.example import ActionTarget, BoxTarget, Example, MaskTarget
from pivot_vlm.errors import ConfigError, ImageError, PivotError, one_line
from pivot_vlm.evaluation.methods import Prediction, example_space, predict
from pivot_vlm.evaluation.metrics import cosine_similarity, iteration_distances, score_point
from pivot_vlm.evaluation.settings import EvalSettings
from pivot_vlm.evaluation.store import ResultStore
from pivot_vlm.evaluation.summary import check_store
from pivot_vlm.judges import Judge
from pivot_vlm.spaces import ActionSpace, PixelSpace
from pivot_vlm.vlm.base import VLM, Usage, aclose
from pivot_vlm.vlm.simulated import check_point_format
from pivot_vlm.vlm.spec import ProviderOptions, is_simulated, make_vlm

# Stop when this many results in a row had no answer from the model at all, before any
# did: a bad key, an unknown model or an unreachable server would fail every example.
FAIL_FAST = 20


class VLMSource(Protocol):
    """Gives the VLM for one example: a simulator answers from that example's ground truth;
    a real model is one shared client (one rate limit and cache for the whole run)."""

    @property
    def simulated(self) -> bool: ...

    def for_example(self, example: Example, seed: int, judge: Judge) -> VLM:
        """The VLM for ``example`` (``judge`` is its ground truth, for a simulator)."""
        ...


@dataclass
class SpecSource:
    """A :class:`VLMSource` from a spec string (``sim:default``, ``openai:gpt-4o``, …)."""

    spec: str
    provider: ProviderOptions | None = None
    sim_latency: float | None = None
    _shared: VLM | None = field(default=None, init=False, repr=False)

    @property
    def simulated(self) -> bool:
        return is_simulated(self.spec)

    def for_example(self, example: Example, seed: int, judge: Judge) -> VLM:
        if self.simulated:
            return make_vlm(self.spec, judge=judge, seed=seed, latency_s=self.sim_latency)
        if self._shared is None:
            self._shared = make_vlm(self.spec, provider=self.provider)
        return self._shared

    async def aclose(self) -> None:
        """Close the shared model's connections (simulators hold none)."""
        if self._shared is not None:
            await aclose(self._shared)


@dataclass(frozen=True)
class Job:
    """One unit of work: an example under a configuration and a seed."""

    example: Example
    settings: EvalSettings
    seed: int


@dataclass(frozen=True)
class Outcome:
    """What a job leaves in the store (also what a remote worker sends back): ``ok`` (scored),
    ``bad`` (the example cannot be used: its reason in ``prediction["error"]``) or ``error``
    (the model never answered)."""

    status: str
    metrics: dict[str, float | None]
    prediction: dict[str, Any]


@dataclass
class Progress:
    """Counts for a progress display: finished now, skipped as already done, the total, and
    when the work started (for a rate)."""

    total: int
    skipped: int = 0
    finished: int = 0
    errors: int = 0  # results not scored: bad examples and a model that never answered
    bad: int = 0  # of those, bad examples
    usage: Usage = field(default_factory=Usage)
    started: float = field(default_factory=time.perf_counter)


async def run_job(job: Job, vlms: VLMSource | None, trace_dir: Path | None = None) -> Outcome:
    """Predict and score one job. An example that cannot be used (unreadable image, ground
    truth outside the image or degenerate, a mask of the wrong size, an image too small for
    marks) is a ``bad`` outcome and a model that never answered an ``error`` one, neither
    scored; a model's unusable answer is a scored miss. Settings are checked before any job,
    so every ConfigError here is about the example. The image is decoded once: the ground
    truth is checked against its size."""
    ex = job.example
    try:
        image = ex.load_image()
        space = example_space(ex, image.size)
        tolerance = ex.meta.get("tolerance", 0.0)
        judge = ex.judge(tolerance=tolerance, space=space, size=image.size)
        vlm = None
        if job.settings.method != "random" and vlms is not None:
            vlm = vlms.for_example(ex, job.seed, judge)
        pred = await predict(
            ex, job.settings, job.seed, vlm, image=image, space=space, trace_dir=trace_dir
        )
    except (ImageError, ConfigError) as exc:
        reason = one_line(exc).removeprefix(f"example {ex.id}: ")
        msg = f"bad example {ex.id}: {reason}"
        return Outcome("bad", {}, Prediction(None, error=msg).to_dict())
    has_region = isinstance(ex.target, BoxTarget | MaskTarget) or "tolerance" in ex.meta
    metrics = score_point(pred.pixel, judge, image.size, has_region=has_region)
    if pred.iteration_pixels:
        metrics.update(iteration_distances(pred.iteration_pixels, judge, image.size))
    if isinstance(ex.target, ActionTarget):
        action = _action_of(pred, space)
        metrics["cosine"] = None if action is None else cosine_similarity(action, ex.target.action)
    if pred.pixel is None and pred.calls > 0 and pred.answered == 0:
        return Outcome("error", {}, pred.to_dict())  # every call failed: try again on resume
    return Outcome("ok", metrics, pred.to_dict())


def _action_of(pred: Prediction, space: ActionSpace) -> Sequence[float] | None:
    """The prediction as an action of the example's space (PIVOT's own, or its pixel's)."""
    if pred.action is not None:
        return pred.action
    if pred.pixel is None or not isinstance(space, PixelSpace):
        return None
    return [float(v) for v in space.from_pixel(pred.pixel)]


def jobs(
    examples: Iterable[Example],
    configs: Sequence[EvalSettings],
    seeds: Sequence[int],
    skip: set[tuple[str, str, int]] | None = None,
    on_skip: Callable[[], None] | None = None,
) -> Iterator[Job]:
    """Every (example, configuration, seed) not in ``skip``, example by example."""
    seen: set[str] = set()
    for ex in examples:
        if ex.id in seen:
            raise ConfigError(f"example id {ex.id!r} appears twice in the dataset")
        seen.add(ex.id)
        for settings in configs:
            for seed in seeds:
                if skip and (ex.id, settings.key, seed) in skip:
                    if on_skip:
                        on_skip()
                    continue
                yield Job(ex, settings, seed)


async def aevaluate(
    examples: Iterable[Example],
    configs: Sequence[EvalSettings],
    vlms: VLMSource | None,
    store: ResultStore,
    *,
    seeds: Sequence[int] = (0,),
    concurrency: int = 8,
    resume: bool = False,
    total_examples: int | None = None,
    traces_dir: Path | None = None,
    traces_per_config: int = 0,
    on_progress: Callable[[Progress], None] | None = None,
    executor: Executor | None = None,
) -> Progress:
    """Evaluate ``configs`` × ``seeds`` on ``examples``, writing each result to ``store``.

    ``traces_per_config`` full traces (images and report) are kept per configuration, for
    the first examples, under ``traces_dir``. Raises PivotError if the first
    :data:`FAIL_FAST` results in a row never got an answer from the model.
    """
    if concurrency < 1:
        raise ConfigError(f"concurrency must be at least 1, got {concurrency}")
    if not configs:
        raise ConfigError("no configurations to evaluate")
    if not seeds:
        raise ConfigError("no seeds to evaluate")
    check_resume(store, resume)
    store.add_configs(configs)
    done = store.done() if resume else set()
    n = total_examples if total_examples is not None else _count(examples)
    progress = Progress(total=n * len(configs) * len(seeds))

    def skipped() -> None:
        progress.skipped += 1

    kept: dict[str, int] = {}
    first_error: list[str] = []
    streak = 0
    answered_any = False

    def trace_for(job: Job) -> Path | None:
        if traces_dir is None or kept.get(job.settings.key, 0) >= traces_per_config:
            return None
        if job.settings.method != "pivot":
            return None
        kept[job.settings.key] = kept.get(job.settings.key, 0) + 1
        return traces_dir / job.settings.key / trace_folder_name(job.example.id, job.seed)

    def record(job: Job, out: Outcome) -> None:
        nonlocal streak, answered_any
        store.put(
            job.example.id,
            job.settings.key,
            job.seed,
            status=out.status,
            category=job.example.category,
            metrics=out.metrics,
            prediction=out.prediction,
        )
        u = out.prediction.get("usage") or {}
        progress.usage = progress.usage + Usage(
            int(u.get("input_tokens") or 0), int(u.get("output_tokens") or 0), u.get("cost_usd")
        )
        progress.finished += 1
        if out.status == "bad":  # the example's fault, not the model's: no streak either way
            progress.errors += 1
            progress.bad += 1
        elif out.status == "error":
            progress.errors += 1
            streak += 1
            first_error[:] = first_error or [str(out.prediction.get("error"))]
        else:
            answered_any = True
            streak = 0
        if on_progress:
            on_progress(progress)
        if not answered_any and streak >= FAIL_FAST:
            raise PivotError(
                f"the first {streak} results all failed, stopping (fix it and --resume): "
                f"{first_error[0]}"
            )

    work = jobs(examples, configs, seeds, done, skipped)
    runner = executor or LocalExecutor()
    await runner.run(work, vlms, concurrency, trace_for, record)
    return progress


def check_simulatable(configs: Sequence[EvalSettings]) -> None:
    """The simulator answers direct-pointing questions in Gemini's format only."""
    for c in configs:
        if c.method == "direct":
            check_point_format(c.point_format, f"point_format={c.point_format}")


def check_resume(store: ResultStore, resume: bool) -> None:
    """A store with results is continued only when asked (``resume``), never overwritten;
    one continued is read whole first, so a file edited by hand fails before anything is
    spent."""
    if resume:
        check_store(store)
    if store.count() and not resume:
        raise ConfigError(
            f"{store.path} already holds {store.count()} results: pass --resume to continue "
            "that evaluation, or give another --out"
        )


class Executor(Protocol):
    """Runs jobs with at most ``concurrency`` in flight, handing each outcome to ``record``
    (in the calling process) as it completes."""

    async def run(
        self,
        work: Iterator[Job],
        vlms: VLMSource | None,
        concurrency: int,
        trace_for: Callable[[Job], Path | None],
        record: Callable[[Job, Outcome], None],
    ) -> None: ...


async def bounded(
    work: Iterator[Job],
    concurrency: int,
    start: Callable[[Job], asyncio.Future[Outcome]],
    record: Callable[[Job, Outcome], None],
    cancel: Callable[[asyncio.Future[Outcome]], None] = lambda f: f.cancel(),
) -> None:
    """Keep at most ``concurrency`` started jobs in flight, recording each as it completes;
    on leaving early (an error, Ctrl-C) the unfinished ones are cancelled."""
    pending: dict[asyncio.Future[Outcome], Job] = {}

    async def drain(until: int) -> None:
        while len(pending) > until:
            finished, _ = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for fut in finished:
                record(pending.pop(fut), fut.result())

    try:
        for job in work:
            await drain(concurrency - 1)
            pending[start(job)] = job
        await drain(0)
    finally:
        for fut in pending:
            cancel(fut)
        if pending:
            await asyncio.gather(*pending, return_exceptions=True)


class LocalExecutor:
    """Jobs as asyncio tasks in this process (the default)."""

    async def run(
        self,
        work: Iterator[Job],
        vlms: VLMSource | None,
        concurrency: int,
        trace_for: Callable[[Job], Path | None],
        record: Callable[[Job, Outcome], None],
    ) -> None:
        def start(job: Job) -> asyncio.Future[Outcome]:
            return asyncio.ensure_future(run_job(job, vlms, trace_for(job)))

        await bounded(work, concurrency, start, record)


def evaluate(*args: Any, **kwargs: Any) -> Progress:
    """Synchronous :func:`aevaluate`."""
    return asyncio.run(aevaluate(*args, **kwargs))


def _count(examples: Iterable[Example]) -> int:
    if hasattr(examples, "__len__"):
        return len(examples)  # type: ignore[arg-type]
    raise ConfigError("give total_examples for a dataset without a length")


_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
NAME_PREFIX = 60  # characters of the sanitised id kept in a trace folder's name


def trace_folder_name(example_id: str, seed: int) -> str:
    """A kept trace's folder: the id made safe for any file system (ASCII letters, digits,
    ``.``, ``_``, ``-``; at most :data:`NAME_PREFIX` of them, no leading dot), then a short
    hash of the whole id and the seed, e.g. ``a_b-1f3c9e2a41d0-s0``. Stable across runs and
    processes; ids that read alike once sanitised or cut (``a/b``, ``a_b``) never share one."""
    safe = _UNSAFE.sub("_", example_id)[:NAME_PREFIX]
    if safe.startswith("."):
        safe = "_" + safe[1:]
    digest = hashlib.sha256(example_id.encode("utf-8", "surrogatepass")).hexdigest()[:12]
    return f"{safe}-{digest}-s{int(seed)}"
