"""``pivot-vlm eval``: a dataset × a grid of configurations × seeds, resumable, into a
folder of results, tables, plots and an HTML summary."""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pivot_vlm.cli.common import (
    JsonOpt,
    LatencyOpt,
    VlmOpt,
    cli_errors,
    err,
    resolve_spec,
)
from pivot_vlm.cli.providers import ProviderFlags, provider_flags
from pivot_vlm.datasets import KINDS, Example, default_prompt
from pivot_vlm.datasets.benchmark import bundled_examples
from pivot_vlm.datasets.registry import load_counted, sample_indices, select_indices
from pivot_vlm.errors import ConfigError
from pivot_vlm.evaluation.findings import BENCHMARK_GRID
from pivot_vlm.evaluation.outputs import STORE_NAME, write_outputs
from pivot_vlm.evaluation.run import Progress as EvalProgress
from pivot_vlm.evaluation.run import SpecSource, aevaluate, check_resume, check_simulatable
from pivot_vlm.evaluation.settings import AXES, DEFAULTS, EvalSettings, expand_grid, parse_axis
from pivot_vlm.evaluation.store import ResultStore
from pivot_vlm.trace.folder import hold_folder
from pivot_vlm.vlm.spec import is_simulated


@provider_flags
def eval_cmd(
    dataset: Annotated[
        str,
        typer.Argument(
            help=f"bundled[:SCENES] (the offline benchmark), a manifest .jsonl or a spec: "
            f"{', '.join(KINDS)}."
        ),
    ],
    axes: Annotated[
        list[str] | None,
        typer.Argument(help="More grid axes NAME=V1,V2 (after --grid).", show_default=False),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            "--grid", help=f"Grid axis NAME=V1,V2,… (repeatable); axes: {', '.join(AXES)}."
        ),
    ] = None,
    vlm: VlmOpt = None,
    out: Annotated[str, typer.Option("--out", "-o", help="Folder for the evaluation.")] = "",
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per configuration.")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="First seed.")] = 0,
    concurrency: Annotated[
        int, typer.Option("--concurrency", help="Examples in flight at once.")
    ] = 8,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the evaluation in --out.")
    ] = False,
    split: Annotated[str | None, typer.Option("--split", help="Dataset split.")] = None,
    limit: Annotated[int | None, typer.Option("--limit", help="First N examples only.")] = None,
    sample: Annotated[
        int | None,
        typer.Option(
            "--sample",
            help="A random N examples (seeded by --seed, the same every time), not the first N.",
            show_default=False,
        ),
    ] = None,
    traces: Annotated[
        int, typer.Option("--traces", help="Full traces kept per configuration.")
    ] = 5,
    executor: Annotated[
        str, typer.Option("--executor", help="local | ray (a Ray cluster or local instance).")
    ] = "local",
    as_json: JsonOpt = False,
    sim_latency: LatencyOpt = None,
    *,
    provider: ProviderFlags,
) -> None:
    """Evaluate PIVOT and baselines on a dataset over a grid of settings."""
    started = time.perf_counter()
    with cli_errors():
        if not out.strip():
            raise ConfigError("--out is required: a folder for the results (and --resume)")
        if seeds < 1:
            raise ConfigError(f"--seeds must be at least 1, got {seeds}")
        if concurrency < 1:
            raise ConfigError(f"--concurrency must be at least 1, got {concurrency}")
        if limit is not None and limit < 1:
            raise ConfigError(f"--limit must be at least 1, got {limit}")
        if sample is not None and sample < 1:
            raise ConfigError(f"--sample must be at least 1, got {sample}")
        if sample is not None and limit is not None:
            raise ConfigError("give --limit (the first N) or --sample (a random N), not both")
        if seed < 0:
            raise ConfigError(f"--seed must be 0 or more, got {seed}")
        if executor not in ("local", "ray"):
            raise ConfigError(f"--executor must be local or ray, got {executor!r}")
        if traces < 0:
            raise ConfigError(f"--traces must be 0 or more, got {traces}")
        given = [*(grid or []), *(axes or [])]
        prompt = _dataset_prompt(dataset, given)
        configs = expand_grid(given, replace(DEFAULTS, prompt=prompt or DEFAULTS.prompt))
        needs_vlm = any(c.method != "random" for c in configs)
        spec = resolve_spec(vlm) if needs_vlm else (vlm or "none")
        options = provider.options(concurrency)
        source = SpecSource(spec, options, sim_latency) if needs_vlm else None
        if source is not None and source.simulated:
            check_simulatable(configs)
            if len({c.layout for c in configs if c.method == "pivot"}) > 1:
                err.print(
                    "note: the simulated VLM ignores the prompt's layout (the order of "
                    "preamble, image and task): rows that differ only in layout differ by "
                    "chance, not by the layout",
                    markup=False,
                )
        examples, total = _dataset(dataset, split, limit, sample, seed)
        label = dataset if split is None else f"{dataset} ({split})"
        if sample is not None:
            label += f", random sample of {sample} (seed {seed})"
        summary = _run(
            label, examples, total, configs, spec, source, Path(out),
            seeds=list(range(seed, seed + seeds)), concurrency=concurrency, resume=resume,
            traces=traces, executor=executor,
        )  # fmt: skip
        _print_summary(Path(out), summary, as_json, started)


@provider_flags
def benchmark_cmd(
    vlm: Annotated[
        str, typer.Option("--vlm", help="VLM spec; sim answers from the ground truth.")
    ] = "sim:default",
    out: Annotated[
        str, typer.Option("--out", "-o", help="Folder for the benchmark.")
    ] = "pivot-out/benchmark",
    scenes: Annotated[int, typer.Option("--scenes", help="Rendered scenes.")] = 30,
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per configuration.")] = 2,
    concurrency: Annotated[
        int, typer.Option("--concurrency", help="Examples in flight at once.")
    ] = 8,
    resume: Annotated[bool, typer.Option("--resume", help="Continue in --out.")] = False,
    as_json: JsonOpt = False,
    sim_latency: LatencyOpt = None,
    *,
    provider: ProviderFlags,
) -> None:
    """The bundled offline benchmark: the paper's ablations and findings, offline.

    Rendered scenes and bundled photos; the paper's findings are checked beside its numbers.
    """
    started = time.perf_counter()
    with cli_errors():
        if seeds < 1:
            raise ConfigError(f"--seeds must be at least 1, got {seeds}")
        if scenes < 1:
            raise ConfigError(f"--scenes must be at least 1, got {scenes}")
        options = provider.options(concurrency)
        examples = bundled_examples(scenes)
        folder = Path(out)
        summary = _run(
            f"bundled:{scenes}", examples, len(examples), BENCHMARK_GRID, vlm,
            SpecSource(vlm, options, sim_latency), folder, seeds=list(range(seeds)),
            concurrency=concurrency, resume=resume, traces=2, executor="local",
            kind="benchmark",
        )  # fmt: skip
        _print_summary(folder, summary, as_json, started)
        if not as_json:
            print()
            print((folder / "findings.md").read_text(), end="")


def _run(
    label: str,
    examples: Iterable[Example],
    total: int,
    configs: Sequence[EvalSettings],
    spec: str,
    source: SpecSource | None,
    folder: Path,
    *,
    seeds: list[int],
    concurrency: int,
    resume: bool,
    traces: int,
    executor: str,
    kind: str = "eval",
) -> dict[str, Any]:
    """Evaluate into ``folder`` (its store, then every output); the summary object. The
    folder is this process's alone while it runs."""
    with hold_folder(folder, what="evaluation folder"):
        store = ResultStore(folder / STORE_NAME)
        try:
            check_resume(store, resume)
            _check_same_run(store, label, spec, resume)
            store.set_meta("dataset", label)
            store.set_meta("kind", kind)
            store.set_meta("vlm", {"spec": spec, "simulated": is_simulated(spec)})
            store.set_meta("seeds", sorted(set(store.get_meta("seeds") or []) | set(seeds)))
            run_executor = None
            if executor == "ray":
                from pivot_vlm.evaluation.ray_executor import RayExecutor, require_ray

                require_ray()  # before any output: a missing extra is the only line
                run_executor = (
                    RayExecutor(None)
                    if source is None
                    else RayExecutor(source.spec, source.provider, source.sim_latency)
                )
            if is_simulated(spec):
                err.print(f"evaluating with {spec} — SIMULATED, not a real model", markup=False)
            progress = asyncio.run(
                _with_progress(
                    examples,
                    configs,
                    source,
                    store,
                    seeds=seeds,
                    concurrency=concurrency,
                    resume=resume,
                    total=total,
                    traces_dir=folder / "traces",
                    traces=traces,
                    executor=run_executor,
                )
            )
        except KeyboardInterrupt:  # Ctrl-C or a terminating signal: table what finished
            store.close()
            write_outputs(folder)
            err.print(f"results so far: {folder / STORE_NAME} (--resume continues)", markup=False)
            raise
        finally:
            store.close()
        summary = write_outputs(folder)
        if summary.get("plots"):
            err.print(f"note: plots {summary['plots']}", markup=False)
        if progress.errors:
            _warn_not_scored(progress, summary)
        return summary


def _warn_not_scored(progress: EvalProgress, summary: dict[str, Any]) -> None:
    """How many results were not scored and why; the first bad examples by name."""
    bad = summary.get("bad_examples") or {}
    count, first = int(bad.get("count") or 0), bad.get("first") or []
    examples = f"{count} bad example{'s' if count != 1 else ''}"
    err.print(
        f"warning: {progress.errors} results not scored ({progress.bad} on {examples}, "
        f"{progress.errors - progress.bad} the model never answered); --resume retries them",
        markup=False,
    )
    for b in first[:3]:
        err.print(f"  bad example {b['example']}: {b['reason']}", markup=False)
    if count > 3:
        err.print(f"  ... {count - 3} more in summary.json and report.html", markup=False)


def _print_summary(folder: Path, summary: dict[str, Any], as_json: bool, started: float) -> None:
    err.print(f"done in {time.perf_counter() - started:.1f} s", markup=False)
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
        return
    print((folder / "table.md").read_text(), end="")
    if summary["simulated"]:
        print("(SIMULATED VLM: an error model, not a real model's results)")
    print(f"results: {folder / STORE_NAME}")
    print(f"report:  {folder / 'report.html'}")


async def _with_progress(
    examples: Iterable[Example], configs, source, store, *, total: int, traces: int, **kw
) -> EvalProgress:  # type: ignore[no-untyped-def]
    columns = (
        TextColumn("eval"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[spend]}"),
    )
    with Progress(*columns, console=err, transient=False) as bar:
        task = bar.add_task("eval", total=None, rate="", spend="")

        def show(p: EvalProgress) -> None:
            rate = p.finished / max(time.perf_counter() - p.started, 1e-9)
            cost = p.usage.cost_usd
            bar.update(
                task,
                total=p.total,
                completed=p.skipped + p.finished,
                rate=f"{rate:.1f}/s",
                spend="" if cost is None else f"${cost:.4f}",
            )

        try:
            done = await aevaluate(
                examples,
                configs,
                source,
                store,
                total_examples=total,
                traces_per_config=traces,
                on_progress=show,
                **kw,
            )
            show(done)  # also when nothing was left to do: "8/8", not "0/?"
            return done
        finally:
            if source is not None:
                await source.aclose()


def _dataset_prompt(dataset: str, axes: Sequence[str]) -> str | None:
    """The prompt the paper used for ``dataset`` (RefCOCO's for the RefCOCO family) unless
    the grid names prompts; said on stderr, as the table names it."""
    if any(parse_axis(a)[0] == "prompt" for a in axes):
        return None
    prompt = default_prompt(dataset)
    if prompt is not None:
        err.print(
            f"prompt: {prompt} (the paper's prompt for this dataset; --grid prompt=default "
            "for the generic one)",
            markup=False,
        )
    return prompt


def _dataset(
    spec: str, split: str | None, limit: int | None, sample: int | None = None, seed: int = 0
) -> tuple[Iterable[Example], int]:
    """The examples (lazily) and how many there are (one cheap pass, images unread); with
    ``sample``, a seeded random ``sample`` of them, in the dataset's order."""
    if spec == "bundled" or spec.startswith("bundled:"):
        arg = spec.partition(":")[2]
        try:
            scenes = int(arg) if arg else 40
        except ValueError:
            raise ConfigError(f"bundled takes a number of scenes, got {arg!r}") from None
        if scenes < 0:
            raise ConfigError(f"bundled takes a number of scenes >= 0, got {scenes}")
        items = bundled_examples(scenes)
        if sample is not None:
            items = list(select_indices(items, sample_indices(len(items), sample, seed)))
        items = items[:limit]
        return items, len(items)
    examples, total = load_counted(spec, split=split, limit=limit, sample=sample, seed=seed)
    if total == 0:
        raise ConfigError(f"dataset {spec} has no examples")
    return examples, total


def _check_same_run(store: ResultStore, dataset: str, spec: str, resume: bool) -> None:
    if not resume:
        return
    before = store.get_meta("vlm")
    if before is not None and before.get("spec") != spec:
        raise ConfigError(
            f"--resume with --vlm {spec}, but this evaluation used {before.get('spec')}; "
            "give the same VLM or another --out"
        )
    old = store.get_meta("dataset")
    if old is not None and old != dataset:
        raise ConfigError(f"--resume on {dataset}, but this evaluation is of {old}")
