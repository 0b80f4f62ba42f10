"""``pivot-vlm run``, ``example`` and ``report``: one PIVOT run on an image (yours or a bundled
example) into a trace folder, and a report written again from one."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from pivot_vlm.cli.common import (
    AggOpt,
    AgreeOpt,
    AnswerOpt,
    ConcurrencyOpt,
    EarlyOpt,
    FormatOpt,
    InitOpt,
    ItersOpt,
    JsonOpt,
    LatencyOpt,
    MaxCallsOpt,
    MaxLenOpt,
    MaxSideOpt,
    MaxTokensOpt,
    OriginOpt,
    OutOpt,
    ParallelOpt,
    PointFormatOpt,
    PresetOpt,
    PromptOpt,
    RadiusOpt,
    SamplesOpt,
    SeedOpt,
    SimBoxOpt,
    SimTargetOpt,
    SpaceOpt,
    SpreadOpt,
    SystemOpt,
    TemperatureOpt,
    TopKOpt,
    VlmOpt,
    ZoomMinOpt,
    ZoomOpt,
    cli_errors,
    err,
    judge_from_flags,
    output_folder,
    parse_floats,
    resolve_spec,
    truth_from_flags,
    zoom_setting,
)
from pivot_vlm.cli.providers import ProviderFlags, provider_flags
from pivot_vlm.datasets.gallery import EXAMPLES, get_example
from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.presets import preset_config
from pivot_vlm.engine.result import PivotResult
from pivot_vlm.engine.runner import run
from pivot_vlm.errors import ConfigError, PivotError
from pivot_vlm.prompting.images import DEFAULT_MAX_SIDE, load_image, load_source
from pivot_vlm.prompting.render import MarkStyle
from pivot_vlm.prompting.templates import (
    DEFAULT_LAYOUT,
    TEMPLATES,
    get_template,
    load_template,
    parse_layout,
)
from pivot_vlm.spaces import ActionSpace, Arrow2D, ImagePoint
from pivot_vlm.trace.folder import hold_folder
from pivot_vlm.trace.records import CallRecord
from pivot_vlm.trace.report import write_report
from pivot_vlm.vlm.base import VLM
from pivot_vlm.vlm.spec import (
    make_vlm,
)


def _space_factory(
    space: str, origin: str, max_length: float | None
) -> Callable[[int, int], ActionSpace]:
    if space == "point":
        return ImagePoint
    if space == "arrow":
        where: str | tuple[float, float] = origin
        if origin not in ("center", "bottom"):
            try:
                where = parse_floats("--origin", origin, 2)  # type: ignore[assignment]
            except ConfigError:
                raise ConfigError(
                    f"--origin must be center, bottom or a pixel X,Y, got {origin!r}"
                ) from None
        return lambda w, h: Arrow2D.from_image(w, h, where, max_length)  # type: ignore[arg-type]
    raise ConfigError(f"--space must be point or arrow, got {space!r}")


def _config(
    *,
    prompt: str = "default",
    layout: str = ",".join(DEFAULT_LAYOUT),
    radius: float | None = None,
    preset: str | None = None,
    samples: int | None = None,
    init_samples: int | str | None = None,
    spread: float | None = None,
    **fields: Any,
) -> PivotConfig:
    """A validated config from CLI values; ``prompt`` is a template name or a JSON/TOML file.
    ``preset`` (None: the library's defaults) gives what the flags left as None."""
    template = (
        get_template(prompt)
        if prompt in TEMPLATES or not Path(prompt).suffix
        else load_template(prompt)
    )
    try:
        style = MarkStyle(radius=radius)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("MarkStyle.radius", "--radius")) from None
    if isinstance(init_samples, str) and init_samples.strip().isdigit():
        init_samples = int(init_samples)
    given = {"samples": samples, "init_samples": init_samples, "spread": spread}
    optimizer = {k: v for k, v in given.items() if v is not None}
    if samples is not None and init_samples is None:  # M given: the first iteration too, as
        optimizer["init_samples"] = None  # an OptimizerConfig(samples=M) and the server do
    fields = {k: v for k, v in fields.items() if v is not None or k not in _PRESET_FLAGS}
    try:
        return preset_config(
            preset,
            optimizer=optimizer,
            prompt=template,
            layout=parse_layout(layout),
            style=style,
            **fields,
        )
    except ConfigError as exc:  # name the flag, not the Python field
        field, _, rest = str(exc).partition(" ")
        if field in fields or field in ("layout", "preset", *given):
            raise ConfigError(f"--{field.replace('_', '-')} {rest}") from None
        raise


_PRESET_FLAGS = ("answer", "aggregate")  # None: the preset's value


def _progress(vlm: VLM, config: PivotConfig) -> Callable[[CallRecord], None]:
    """Prints a line per call on stderr, after a header once the first call is back (input
    errors, found before any call, stay the only line)."""
    started = False

    def show(r: CallRecord) -> None:
        nonlocal started
        if not started:
            started = True
            sim_note = " — SIMULATED, not a real model" if vlm.simulated else ""
            err.print(
                f"PIVOT with {vlm.name}{sim_note}: "
                f"{config.iterations} iterations × {config.parallel} parallel",
                markup=False,
            )
        stages = {"init": "direct guess", "aggregate": "aggregate"}
        who = (
            stages.get(r.stage, r.stage)
            if r.instance is None
            else (f"instance {r.instance} iteration {r.index + 1}")
        )
        what = f"error: {r.error}" if r.error else f"selected {list(r.selected) or 'nothing'}"
        if r.stage == "init" and not r.error:
            mean = None if r.distribution is None else r.distribution["mean"]
            what = (
                "no point; starting uniform"
                if mean is None
                else ("start at [" + ", ".join(f"{v:.1f}" for v in mean) + "]")
            )
        fit = f", {len(r.marks)} of {len(r.marks) + r.shortfall} marks fit" if r.shortfall else ""
        if r.stage == "iteration" and r.distribution is not None and not r.kept:
            mean = ", ".join(f"{v:.0f}" for v in r.distribution["mean"])
            what += f" → mean [{mean}] ± {max(r.distribution['std']):.0f}"
        err.print(f"  {who}: {what} ({r.latency_s:.2f} s{fit})", markup=False)

    return show


def _execute(
    image: Any,
    instruction: str,
    vlm: VLM,
    space: Callable[[int, int], ActionSpace],
    config: PivotConfig,
    out: Path,
    as_json: bool,
    ground_truth: dict[str, Any] | None,
    context: list[Any] | None = None,
) -> PivotResult:
    result = run(
        image,
        instruction,
        vlm,
        space,
        config,
        out_dir=out,
        on_call=_progress(vlm, config),
        ground_truth=ground_truth,
        context=context or (),
    )
    failed = sum(1 for r in result.trace.records if r.error)
    if failed:
        err.print(
            f"warning: {failed} of {result.calls} VLM calls failed; the answer comes from the "
            f"others (errors in {result.trace_path})",
            markup=False,
        )
    _print_result(result, as_json)
    return result


def _print_result(result: PivotResult, as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(result.to_dict()) + "\n")
        return
    x, y = result.pixel
    action = ", ".join(f"{v:.1f}" for v in result.action)
    vlm = result.trace.meta["vlm"]
    print(f"answer: pixel ({x:.1f}, {y:.1f}), action [{action}]")
    truth = result.trace.meta.get("ground_truth")
    if result.truth is not None and truth:
        print(truth_line(truth, result.truth))
    usage = result.usage
    cost = "" if usage.cost_usd is None else f", ${usage.cost_usd:.4f}"
    print(
        f"{result.calls} VLM calls to {vlm['name']}{' (simulated)' if vlm['simulated'] else ''} "
        f"in {result.wall_s:.2f} s ({usage.input_tokens} tokens in, "
        f"{usage.output_tokens} out{cost})"
    )
    print(f"trace:  {result.trace_path}")
    print(f"report: {result.report_path}")


def truth_line(truth: dict[str, Any], result: dict[str, Any]) -> str:
    """Hit or miss, said plainly: ``ground truth box: (…); the answer is inside, 12.3 px
    (0.019 of the image width) from its centre``."""
    kind = "box" if "box" in truth else "point"
    where = ", ".join(f"{float(v):g}" for v in truth[kind])
    far = f"{result['error_px']:.1f} px ({result['error_w']:.3f} of the image width)"
    if result["hit"] is None:
        return f"ground truth point: ({where}); the answer is {far} from it"
    said = "inside" if result["hit"] else "outside"
    return f"ground truth {kind}: ({where}); the answer is {said}, {far} from its centre"


@provider_flags
def run_cmd(
    image: Annotated[str, typer.Argument(help="Image file (PNG, JPEG, …).")],
    instruction: Annotated[str, typer.Argument(help="What to point at or do.")],
    space: SpaceOpt = "point",
    origin: OriginOpt = "center",
    max_length: MaxLenOpt = None,
    vlm: VlmOpt = None,
    iterations: ItersOpt = 3,
    samples: SamplesOpt = None,
    init_samples: InitOpt = None,
    parallel: ParallelOpt = 3,
    aggregate: AggOpt = None,
    answer: AnswerOpt = None,
    preset: PresetOpt = None,
    spread: SpreadOpt = None,
    top_k: TopKOpt = 3,
    seed: SeedOpt = 0,
    out: OutOpt = None,
    as_json: JsonOpt = False,
    prompt: PromptOpt = "default",
    layout: Annotated[
        str,
        typer.Option("--layout", help="Order of the prompt's parts: preamble,image,task or P-I-T."),
    ] = ",".join(DEFAULT_LAYOUT),
    early_stop: EarlyOpt = None,
    agree_stop: AgreeOpt = None,
    zoom: ZoomOpt = False,
    zoom_min: ZoomMinOpt = None,
    max_calls: MaxCallsOpt = None,
    image_format: FormatOpt = "jpeg",
    max_side: MaxSideOpt = DEFAULT_MAX_SIDE,
    radius: RadiusOpt = None,
    sim_target: SimTargetOpt = None,
    sim_box: SimBoxOpt = None,
    sim_latency: LatencyOpt = None,
    max_cost: Annotated[
        float | None, typer.Option("--max-cost", help="Stop starting calls past this spend (USD).")
    ] = None,
    temperature: TemperatureOpt = None,
    max_tokens: MaxTokensOpt = None,
    system: SystemOpt = None,
    concurrency: ConcurrencyOpt = 8,
    init: Annotated[
        str, typer.Option("--init", help="First distribution: uniform | direct (the VLM's guess).")
    ] = "uniform",
    point_format: PointFormatOpt = "gemini",
    context: Annotated[
        list[str] | None,
        typer.Option(
            "--context",
            help="An earlier view from another place, sent before IMAGE (the current view) in "
            "every query; repeatable, in order.",
            show_default=False,
        ),
    ] = None,
    *,
    provider: ProviderFlags,
) -> None:
    """Run PIVOT on IMAGE for INSTRUCTION; write the trace and report."""
    with cli_errors():
        if not instruction.strip():
            raise ConfigError("instruction is empty: say what the VLM should find or do")
        spec = resolve_spec(vlm)
        options = {"temperature": temperature, "max_tokens": max_tokens}
        config = _config(
            iterations=iterations,
            samples=samples,
            init_samples=init_samples,
            parallel=parallel,
            aggregate=aggregate,
            answer=answer,
            preset=preset,
            spread=spread,
            top_k=top_k,
            seed=seed,
            prompt=prompt,
            layout=layout,
            early_stop=early_stop,
            agree_stop=agree_stop,
            zoom=zoom_setting(zoom, zoom_min),
            max_calls=max_calls,
            image_format=image_format,
            max_side=max_side or None,
            radius=radius,
            max_cost=max_cost,
            init=init,
            point_format=point_format,
            system_prompt=system,
            vlm_options=tuple((k, v) for k, v in options.items() if v is not None),
        )
        loaded = load_source(image)  # with the PNG itself, for the trace's input.png
        img = loaded.image
        views = [load_image(path) for path in context or ()]  # a bad one fails before any call
        factory = _space_factory(space, origin, max_length)
        try:
            factory(*img.size)  # a bad origin or length fails before any call
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("max_length", "--max-length")) from None
        judge = judge_from_flags(sim_target, sim_box, img.size)
        model = make_vlm(
            spec,
            judge=judge,
            seed=seed,
            latency_s=sim_latency,
            provider=provider.options(concurrency),
        )
        folder = output_folder(out)
        if spec.startswith("replay:") and _same_folder(spec.partition(":")[2], folder):
            raise ConfigError("--out is the trace being replayed: give another folder")
        truth = truth_from_flags(sim_target, sim_box)
        with hold_folder(folder):
            _execute(loaded, instruction, model, factory, config, folder, as_json, truth, views)


def example_cmd(
    name: Annotated[str, typer.Argument(help=f"Example: {', '.join(EXAMPLES)}.")] = "coffee",
    list_: Annotated[bool, typer.Option("--list", help="List the examples and exit.")] = False,
    vlm: Annotated[
        str, typer.Option("--vlm", help="VLM spec; sim answers from the example's ground truth.")
    ] = "sim:tabletop",
    iterations: ItersOpt = 3,
    samples: SamplesOpt = None,
    parallel: ParallelOpt = 3,
    aggregate: AggOpt = None,
    answer: AnswerOpt = None,
    preset: PresetOpt = None,
    top_k: TopKOpt = 3,
    seed: SeedOpt = 0,
    zoom: ZoomOpt = False,
    zoom_min: ZoomMinOpt = None,
    out: OutOpt = None,
    as_json: JsonOpt = False,
    sim_latency: LatencyOpt = None,
) -> None:
    """Run PIVOT on a bundled example (offline with the simulated VLM)."""
    with cli_errors():
        if list_:
            for e in EXAMPLES.values():
                print(f"{e.name:10s} {e.space:5s}  {e.instruction}  [{e.source}]")
            return
        ex = get_example(name)
        config = _config(
            iterations=iterations,
            samples=samples,
            parallel=parallel,
            aggregate=aggregate,
            answer=answer,
            preset=preset,
            top_k=top_k,
            seed=seed,
            zoom=zoom_setting(zoom, zoom_min),
        )
        img = ex.image()
        model = make_vlm(vlm, judge=ex.judge(), seed=seed, latency_s=sim_latency)
        factory = _space_factory(ex.space, ex.origin, None)
        truth = {"box": list(ex.box)}
        folder = output_folder(out)
        with hold_folder(folder):
            _execute(img, ex.instruction, model, factory, config, folder, as_json, truth)
        if not as_json and model.name in _PROFILE_NOTES:
            print(_PROFILE_NOTES[model.name])


_PROFILE_NOTES = {
    "sim:tabletop": "(sim:tabletop: a simulated VLM with a small persistent bias, 0.02 of the "
    "image width, and per-call noise; --vlm sim:default is noisier, calibrated to GPT-4V's "
    "error in the paper)",
    "sim:default": "(sim:default has a persistent per-example bias of about 0.12 image widths, "
    "calibrated to GPT-4V's error in the paper: iterating cannot remove it; --vlm sim:tabletop "
    "has less, sim:perfect none)",
}


def report_cmd(
    folder: Annotated[
        Path, typer.Argument(help="A trace folder (trace.json) or an evaluation folder.")
    ],
) -> None:
    """Write report.html again for a trace folder, or every output of an evaluation folder."""
    with cli_errors(), contextlib.ExitStack() as stack:
        evaluation = (folder / "results.sqlite").is_file()
        if not evaluation and not (folder / "trace.json").is_file():
            raise ConfigError(
                f"{folder} holds neither trace.json (a run's folder) nor results.sqlite "
                "(an evaluation's); sim and arrows folders have their summary.md/tables.md"
            )
        stack.enter_context(hold_folder(folder, "folder"))  # not while a run writes it
        if evaluation:
            from pivot_vlm.evaluation.outputs import write_outputs

            write_outputs(folder)
            print(folder / "report.html")
            return
        try:
            print(write_report(folder))
        except PivotError as exc:  # the folder is this command's only input
            raise ConfigError(str(exc)) from None


def _same_folder(a: str | Path, b: str | Path) -> bool:
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()
