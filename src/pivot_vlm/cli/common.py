"""What every ``pivot-vlm`` command shares: the error console, one-line errors, the
options that reach a model, and how a VLM spec and provider settings are resolved."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from pivot_vlm.errors import ConfigError, ImageError, PivotError
from pivot_vlm.judges import BoxJudge, Judge, PointJudge
from pivot_vlm.parsing.points import POINT_FORMATS
from pivot_vlm.prompting.templates import TEMPLATES
from pivot_vlm.vlm.spec import SPEC_HELP, detect_vlm

err = Console(stderr=True, highlight=False, soft_wrap=True, emoji=False)


# Options shared by `run` and `example`.
SpaceOpt = Annotated[str, typer.Option("--space", help="Action space: point | arrow.")]
OriginOpt = Annotated[
    str, typer.Option(help="Arrow origin for --space arrow: center | bottom | X,Y (pixels).")
]
MaxLenOpt = Annotated[
    float | None, typer.Option("--max-length", help="Longest arrow, in pixels (arrow space).")
]
VlmOpt = Annotated[
    str | None,
    typer.Option("--vlm", help=f"VLM spec (or set PIVOT_VLM): {SPEC_HELP}.", show_default=False),
]
ItersOpt = Annotated[int, typer.Option("--iterations", "-n", help="Iterations N.")]
SamplesOpt = Annotated[
    int | None,
    typer.Option(
        "--samples", "-m", help="Candidates per iteration M (default 10).", show_default=False
    ),
]
InitOpt = Annotated[
    str | None,
    typer.Option(
        "--init-samples",
        help="Candidates in the first iteration (default 25; M when --samples or "
        "--preset paper is given), or area: as many as cover 2.5 % of the image with marks "
        "of the run's radius.",
        show_default=False,
    ),
]
PresetOpt = Annotated[
    str | None,
    typer.Option(
        "--preset",
        help="default | paper (the paper's algorithm exactly: 10 samples on every iteration, "
        "the top-ranked candidate, the mean of the instances); other flags apply on top.",
        show_default=False,
    ),
]
AnswerOpt = Annotated[
    str | None,
    typer.Option(
        "--answer",
        help="Each instance's answer: best (top-ranked candidate) | mean (the last fit) | votes "
        "(every call's selection, weighted by its sampling spread). Default mean; paper: best.",
        show_default=False,
    ),
]
SpreadOpt = Annotated[
    float | None,
    typer.Option("--spread", help="Scale each refit's spread (default 1).", show_default=False),
]
ParallelOpt = Annotated[int, typer.Option("--parallel", "-e", help="Parallel instances E.")]
AggOpt = Annotated[
    str | None,
    typer.Option(
        "--aggregate",
        help="Combine instances: fit (mean) | median | pool (every call of every instance) | "
        "vlm (one more call). Default: the preset's.",
        show_default=False,
    ),
]
TopKOpt = Annotated[int, typer.Option("--top-k", "-k", help="Labels asked for per query.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed.")]
OutOpt = Annotated[
    str | None,
    typer.Option(
        "--out", "-o", help="Folder for trace.json, images and report.html.", show_default=False
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
PromptOpt = Annotated[
    str,
    typer.Option("--prompt", help=f"Prompt template ({', '.join(TEMPLATES)}) or a JSON/TOML file."),
]
EarlyOpt = Annotated[
    float | None,
    typer.Option("--early-stop", help="Stop an instance once its spread is below this fraction."),
]
AgreeOpt = Annotated[
    float | None,
    typer.Option(
        "--agree-stop",
        help="Stop every instance once their answers lie within this fraction of the image "
        "of their mean (checked after each iteration).",
        show_default=False,
    ),
]
ZoomOpt = Annotated[
    bool,
    typer.Option(
        "--zoom",
        help="From the second iteration on, show each query the crop around its distribution "
        "(mean ± 3σ), upscaled, with smaller marks (point space; beyond the paper; off by "
        "default).",
    ),
]
ZoomMinOpt = Annotated[
    float | None,
    typer.Option(
        "--zoom-min",
        help="--zoom's smallest crop, a fraction of the image's sides (default 0.25; implies "
        "--zoom).",
        show_default=False,
    ),
]


def zoom_setting(zoom: bool, zoom_min: float | None) -> float | None:
    """``PivotConfig.zoom`` from ``--zoom``/``--zoom-min``: None (off) or the smallest crop."""
    from pivot_vlm.prompting.zoom import DEFAULT_MIN_FRAC

    if zoom_min is not None:
        if not 0.0 < zoom_min <= 1.0:  # NaN fails too
            raise ConfigError(f"--zoom-min must be a fraction in (0, 1], got {zoom_min}")
        return zoom_min
    return DEFAULT_MIN_FRAC if zoom else None


MaxCallsOpt = Annotated[int | None, typer.Option("--max-calls", help="Most VLM calls for the run.")]
FormatOpt = Annotated[
    str, typer.Option("--image-format", help="Image sent to the VLM: png | jpeg.")
]
MaxSideOpt = Annotated[
    int,
    typer.Option(
        "--max-side",
        help="Downscale a larger image once, before drawing, to this longest side "
        "(0: send it whole); answers stay in pixels of your image.",
    ),
]
RadiusOpt = Annotated[
    float | None, typer.Option("--radius", help="Mark radius in pixels (default: scaled).")
]


def _check_latency(value: float | None) -> float | None:
    if value is not None and not 0.0 <= value <= 3600.0:  # NaN fails too
        raise typer.BadParameter(f"must be from 0 to 3600 seconds, got {value:g}")
    return value


LatencyOpt = Annotated[
    float | None,
    typer.Option(
        "--sim-latency", help="Simulated VLM latency in seconds.", callback=_check_latency
    ),
]
SimTargetOpt = Annotated[
    str | None, typer.Option("--sim-target", help="Simulator ground truth: X,Y.")
]
SimBoxOpt = Annotated[
    str | None, typer.Option("--sim-box", help="Simulator ground truth: X0,Y0,X1,Y1.")
]
# Model options (how a provider is reached is declared in cli/providers.py).
TemperatureOpt = Annotated[float | None, typer.Option("--temperature")]
MaxTokensOpt = Annotated[int | None, typer.Option("--max-tokens", help="Most output tokens.")]
SystemOpt = Annotated[str | None, typer.Option("--system", help="A system prompt.")]
ConcurrencyOpt = Annotated[
    int, typer.Option("--concurrency", help="Most requests in flight to the provider.")
]
PointFormatOpt = Annotated[
    str,
    typer.Option("--point-format", help=f"Direct-pointing format: {', '.join(POINT_FORMATS)}."),
]


@contextmanager
def cli_errors() -> Iterator[None]:
    """Turn library errors into one line on stderr and a nonzero exit (2: bad input)."""
    try:
        yield
    except (ConfigError, ImageError) as exc:
        err.print(f"error: {exc}", markup=False)
        raise typer.Exit(2) from None
    except PivotError as exc:
        err.print(f"error: {exc}", markup=False)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        err.print("interrupted", markup=False)
        raise typer.Exit(130) from None
    except (typer.Exit, typer.Abort):
        raise
    except Exception as exc:  # a bug: still one line, with the traceback on request
        if os.environ.get("PIVOT_DEBUG"):
            raise
        err.print(
            f"internal error: {type(exc).__name__}: {exc} (set PIVOT_DEBUG=1 for the traceback)",
            markup=False,
        )
        raise typer.Exit(1) from None


def parse_floats(name: str, text: str, n: int) -> tuple[float, ...]:
    parts = text.replace(" ", "").split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != n or not all(v == v and abs(v) != float("inf") for v in values):
        raise ConfigError(f"{name} takes {n} comma-separated numbers, got {text!r}")
    return values


def output_folder(out: str | None) -> Path:
    """``--out`` checked, or a new time-stamped folder under ./pivot-out."""
    if out is not None:
        if not out.strip():
            raise ConfigError("--out is empty: give a folder for the trace")
        return Path(out)
    base = Path("pivot-out") / time.strftime("%Y%m%d-%H%M%S")
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def resolve_spec(vlm: str | None) -> str:
    """The VLM spec: given, from PIVOT_VLM, or the first provider configured here (said)."""
    spec = vlm or os.environ.get("PIVOT_VLM")
    if spec:
        return spec
    found = detect_vlm()
    if found is None:
        raise ConfigError(
            "no VLM given and none configured: pass --vlm SPEC, set PIVOT_VLM, set an "
            "API key (OPENAI_API_KEY, ANTHROPIC_API_KEY, GEMINI_API_KEY) or run a local "
            f"Ollama/vLLM server; SPEC is one of {SPEC_HELP}"
        )
    spec, why = found
    err.print(f"using {spec} ({why}; choose another with --vlm)", markup=False)
    return spec


def truth_from_flags(sim_target: str | None, sim_box: str | None) -> dict[str, Any] | None:
    """The simulator's ground truth as the trace records it."""
    if sim_target:
        return {"point": list(parse_floats("--sim-target", sim_target, 2))}
    if sim_box:
        return {"box": list(parse_floats("--sim-box", sim_box, 4))}
    return None


def judge_from_flags(target: str | None, box: str | None, size: tuple[int, int]) -> Judge | None:
    """The simulator's judge from ``--sim-target``/``--sim-box``, checked against the image."""
    w, h = size
    if target and box:
        raise ConfigError("give either --sim-target or --sim-box, not both")
    if target:
        x, y = parse_floats("--sim-target", target, 2)
        if not (0 <= x <= w and 0 <= y <= h):
            raise ConfigError(f"--sim-target {x:g},{y:g} is outside the {w}x{h} image")
        return PointJudge(x, y)
    if box:
        x0, y0, x1, y1 = parse_floats("--sim-box", box, 4)
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise ConfigError(
                f"--sim-box {box} must satisfy 0 <= x0 < x1 <= {w} and 0 <= y0 < y1 <= {h}"
            )
        return BoxJudge(x0, y0, x1, y1)
    return None
