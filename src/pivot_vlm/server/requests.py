"""What a client may ask for, checked once: the request schema (pydantic) and its conversion
into a run the library can start — the image decoded, the space, the configuration, the
ground truth and the VLM spec all validated with the CLI's checks and wording.

A request can name only built-in things: a prompt template by name, a VLM spec among the
server's allowed patterns. No base URL, file path or prompt file can be given (unknown fields
are refused with 400, naming the field).
"""

from __future__ import annotations

import base64
import binascii
import fnmatch
import math
from dataclasses import dataclass
from typing import Any, Literal

from PIL import Image
from pydantic import BaseModel, ConfigDict, Field

from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.optimizer import OptimizerConfig
from pivot_vlm.errors import ConfigError, ImageError
from pivot_vlm.judges import BoxJudge, Judge, PointJudge
from pivot_vlm.prompting.images import LoadedImage, load_source
from pivot_vlm.prompting.templates import TEMPLATES
from pivot_vlm.server.errors import APIError
from pivot_vlm.spaces import ActionSpace, Arrow2D, ImagePoint
from pivot_vlm.vlm.simulated import PROFILES

# Fields a request might try that only the server's operator may set: refused by name.
SERVER_ONLY = {
    "base_url": "the provider's address is the server's --base-url",
    "api_key": "API keys come from the server's environment",
    "key": "API keys come from the server's environment",
    "prompt_file": "a prompt is a built-in template's name (config.prompt)",
    "template": "a prompt is a built-in template's name (config.prompt)",
    "path": "a request cannot name a file on the server",
    "file": "a request cannot name a file on the server",
    "out": "the server keeps each run's folder itself",
    "out_dir": "the server keeps each run's folder itself",
    "cache": "the completion cache is the server's --cache",
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SpaceRequest(_Strict):
    """``point`` (image pixels) or ``arrow`` (arrows from ``origin``: center, bottom or
    ``[x, y]``, at most ``max_length`` pixels long)."""

    type: Literal["point", "arrow"] = "point"
    origin: Literal["center", "bottom"] | tuple[float, float] = "center"
    max_length: float | None = None


class ConfigRequest(_Strict):
    """The run's settings (the paper's defaults); ``prompt`` is a built-in template's name."""

    iterations: int = 3
    samples: int = 10
    init_samples: int | None = None
    parallel: int = 3
    aggregate: Literal["fit", "vlm"] = "fit"
    top_k: int = 3
    seed: int = 0
    prompt: str = "default"
    early_stop: float | None = None
    max_calls: int | None = None


class TruthRequest(_Strict):
    """A known ground truth in pixels: a box ``[x0, y0, x1, y1]`` or a point ``[x, y]``."""

    box: tuple[float, float, float, float] | None = None
    point: tuple[float, float] | None = None


class RunRequest(_Strict):
    """``POST /v1/runs``: an image (base64 or a data URL; or a multipart file) and what to do."""

    instruction: str
    image: str | None = Field(default=None, description="base64 or a data: URL")
    space: SpaceRequest = SpaceRequest()
    vlm: str | None = None
    config: ConfigRequest = ConfigRequest()
    truth: TruthRequest | None = None


@dataclass(frozen=True)
class RunPlan:
    """A request made ready to run: everything checked, nothing called yet. ``png`` is the
    upload itself when it is a plain PNG of ``image`` (see :class:`LoadedImage`): the run's
    trace keeps it as its input image."""

    instruction: str
    image: Image.Image
    space: ActionSpace
    config: PivotConfig
    vlm: str
    truth: dict[str, list[float]] | None
    judge: Judge | None
    request: dict[str, Any]
    png: bytes | None = None

    @property
    def source(self) -> LoadedImage:
        """The image as a run loads it, with its PNG."""
        return LoadedImage(self.image, self.png)


def decode_image_field(text: str) -> bytes:
    """The bytes of a base64 image or a ``data:image/...;base64,`` URL."""
    if text.startswith("data:"):
        head, sep, text = text.partition(",")
        if not sep or ";base64" not in head:
            raise APIError(422, "bad_image", "image: a data URL must be base64", "image")
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise APIError(422, "bad_image", "image: not valid base64", "image") from None


def allowed(spec: str, patterns: tuple[str, ...]) -> bool:
    """Whether the VLM ``spec`` matches one of the server's ``--allow-vlm`` patterns."""
    return any(fnmatch.fnmatchcase(spec, p) for p in patterns)


def plan(
    req: RunRequest,
    image: bytes | Image.Image,
    *,
    default_vlm: str | None,
    allow: tuple[str, ...],
    max_cost: float | None,
) -> RunPlan:
    """``req`` checked and converted, or an APIError naming the field (nothing is called);
    ``image`` is the upload's bytes, or an image already loaded (the demo's)."""
    instruction = req.instruction.strip()
    if not instruction:
        raise APIError(
            422, "empty_instruction",
            "instruction is empty: say what the VLM should find or do", "instruction",
        )  # fmt: skip
    vlm = (req.vlm or default_vlm or "").strip()
    if not vlm:
        raise APIError(400, "no_vlm", "name a VLM: this server has no default", "vlm")
    if not allowed(vlm, allow):
        raise APIError(
            400, "vlm_not_allowed",
            f"vlm {vlm!r} is not allowed here; allowed: {', '.join(allow)}", "vlm",
        )  # fmt: skip
    kind, _, arg = vlm.partition(":")
    if kind == "replay" or (kind == "hf" and vlm not in allow):  # they name files here
        raise APIError(
            400, "vlm_not_allowed", f"vlm {vlm!r} would read a file on the server", "vlm"
        )
    if kind == "sim" and arg and arg not in PROFILES:
        raise APIError(
            400, "bad_vlm",
            f"unknown simulator profile {arg!r}; choose one of {', '.join(PROFILES)}", "vlm",
        )  # fmt: skip
    cfg = req.config
    if cfg.prompt not in TEMPLATES:
        raise APIError(
            400, "bad_prompt",
            f"prompt must be a built-in template: {', '.join(TEMPLATES)}", "config.prompt",
        )  # fmt: skip
    png = None
    if isinstance(image, bytes):
        try:
            loaded = load_source(image)
            image, png = loaded.image, loaded.png
        except ImageError as exc:
            msg = str(exc).replace("<bytes>", "upload")
            raise APIError(422, "bad_image", msg, "image") from None
    config = _config(cfg, max_cost)
    _fits(config, instruction, image.size)
    space = _space(req.space, image.size)
    truth, judge = _truth(req.truth, image.size)
    if kind == "sim" and judge is None:
        raise APIError(
            422, "no_truth",
            "the simulated VLM answers from a ground truth: give truth.box or truth.point",
            "truth",
        )  # fmt: skip
    return RunPlan(
        instruction, image, space, config, vlm, truth, judge,
        req.model_dump(mode="json", exclude={"image"}) | {"vlm": vlm}, png,
    )  # fmt: skip


def _fits(config: PivotConfig, instruction: str, size: tuple[int, int]) -> None:
    """The run's own checks before its first call (the same wording): the prompt holds the
    instruction, and the image is large enough for the marks."""
    try:
        config.check_instruction(instruction)
    except ConfigError as exc:
        raise APIError(422, "bad_instruction", str(exc), "instruction") from None
    try:
        config.marks_radius(size, fix="give a larger image")
    except ConfigError as exc:
        raise APIError(422, "image_too_small", str(exc), "image") from None


def _config(cfg: ConfigRequest, max_cost: float | None) -> PivotConfig:
    fields = cfg.model_dump(exclude={"samples", "init_samples"})
    try:
        optimizer = OptimizerConfig(samples=cfg.samples, init_samples=cfg.init_samples)
        return PivotConfig(optimizer=optimizer, max_cost=max_cost, **fields)
    except ConfigError as exc:
        name = str(exc).partition(" ")[0]
        field = f"config.{name}" if name in ConfigRequest.model_fields else "config"
        raise APIError(422, "bad_config", str(exc), field) from None


def _space(space: SpaceRequest, size: tuple[int, int]) -> ActionSpace:
    w, h = size
    if space.type == "point":
        return ImagePoint(w, h)
    origin = space.origin
    if not isinstance(origin, str) and not all(math.isfinite(v) for v in origin):
        raise APIError(422, "bad_space", "space.origin must be finite", "space.origin")
    try:
        return Arrow2D.from_image(w, h, origin, space.max_length)  # type: ignore[arg-type]
    except ConfigError as exc:
        field = "space.max_length" if "max_length" in str(exc) else "space.origin"
        raise APIError(422, "bad_space", str(exc), field) from None


def _truth(
    truth: TruthRequest | None, size: tuple[int, int]
) -> tuple[dict[str, list[float]] | None, Judge | None]:
    if truth is None or (truth.box is None and truth.point is None):
        return None, None
    w, h = size
    if truth.box is not None and truth.point is not None:
        raise APIError(422, "bad_truth", "give truth.box or truth.point, not both", "truth")
    if truth.box is not None:
        x0, y0, x1, y1 = truth.box
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise APIError(
                422, "bad_truth",
                f"truth.box must satisfy 0 <= x0 < x1 <= {w} and 0 <= y0 < y1 <= {h}",
                "truth.box",
            )  # fmt: skip
        return {"box": list(truth.box)}, BoxJudge(x0, y0, x1, y1)
    x, y = truth.point  # type: ignore[misc]
    if not (0 <= x <= w and 0 <= y <= h):
        raise APIError(
            422, "bad_truth", f"truth.point {x:g},{y:g} is outside the {w}x{h} image", "truth.point"
        )
    return {"point": [x, y]}, PointJudge(x, y)
