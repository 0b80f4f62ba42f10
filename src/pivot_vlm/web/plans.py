"""From what the page holds to a run the server can start: the image, the VLMs the page
offers, the bundled examples, and the request built from the form (checked by
``server.requests.plan``, exactly as the API checks a request)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from PIL import Image

from pivot_vlm.datasets.gallery import EXAMPLES, get_example
from pivot_vlm.errors import ImageError
from pivot_vlm.prompting.images import load_image
from pivot_vlm.server.app import ServeSettings
from pivot_vlm.server.errors import APIError
from pivot_vlm.server.requests import (
    ConfigRequest,
    RunPlan,
    RunRequest,
    SpaceRequest,
    TruthRequest,
    allowed,
)
from pivot_vlm.vlm.simulated import PROFILES

LIMITS = {"iterations": (1, 10), "parallel": (1, 8), "samples": (3, 30)}
"""What the page's sliders offer (the API allows more; a page shows at most 8 galleries)."""

MAX_PARALLEL = LIMITS["parallel"][1]


@dataclass(frozen=True)
class Source:
    """The image a run will use, decoded once (an upload, or an example's)."""

    image: Image.Image
    name: str

    @classmethod
    def from_bytes(cls, data: bytes, name: str) -> Source:
        try:
            image = load_image(data)
        except ImageError as exc:
            raise APIError(422, "bad_image", str(exc).replace("<bytes>", name), "image") from None
        return cls(image, name)

    @classmethod
    def from_path(cls, path: str | Path) -> Source:
        p = Path(path)
        return cls.from_bytes(p.read_bytes(), p.name)

    @classmethod
    def from_image(cls, image: Image.Image, name: str) -> Source:
        return cls(image.convert("RGB"), name)


@dataclass(frozen=True)
class Picked:
    """A bundled example, as the form takes it in."""

    source: Source
    instruction: str
    space: str
    origin: str
    truth: dict[str, list[float]]
    credit: str


def example(name: str) -> Picked:
    """The bundled example ``name`` (a PivotError if its photo needs scikit-image)."""
    ex = get_example(name)
    return Picked(
        Source.from_image(ex.image(), f"{name}.png"),
        ex.instruction,
        ex.space,
        ex.origin,
        {"box": [float(v) for v in ex.box]},
        ex.source,
    )


EXAMPLE_NAMES = tuple(EXAMPLES)


def vlm_choices(settings: ServeSettings) -> tuple[list[str], bool]:
    """The VLM specs the page lists (the server's default first, then each allowed spec
    without wildcards, then the simulator's profiles if allowed) and whether the list is
    open: True when an allowed pattern has wildcards, so other specs may be typed."""
    patterns = settings.allowed
    found: list[str] = []
    for spec in (settings.vlm, *patterns):
        if spec and not any(c in spec for c in "*?[") and spec not in found:
            found.append(spec)
    for profile in sorted(PROFILES, key=lambda p: p != "default"):
        spec = f"sim:{profile}"
        if allowed(spec, patterns) and spec not in found:
            found.append(spec)
    if "sim" in found and "sim:default" in found:
        found.remove("sim")  # the same model twice
    open_ = any(any(c in p for c in "*?[") and not p.startswith("sim") for p in patterns)
    return found, open_


@dataclass(frozen=True)
class Form:
    """The form's values, as the page sends them (sliders give floats)."""

    instruction: str
    vlm: str | None
    space: str = "point"
    origin: str = "center"
    iterations: float = 3
    parallel: float = 3
    samples: float = 10
    seed: float = 0

    def request(self, truth: dict[str, list[float]] | None) -> RunRequest:
        """The API request this form makes (pydantic checks the values)."""
        samples = int(self.samples)
        return RunRequest(
            instruction=self.instruction,
            vlm=(self.vlm or "").strip() or None,
            space=SpaceRequest(
                type=self.space,  # type: ignore[arg-type]
                origin=self.origin if self.space == "arrow" else "center",  # type: ignore[arg-type]
            ),
            config=ConfigRequest(
                iterations=int(self.iterations),
                parallel=int(self.parallel),
                samples=samples,
                top_k=min(3, samples),
                seed=int(self.seed),
            ),
            truth=None if not truth else TruthRequest(**truth),
        )


def make_plan(
    form: Form,
    source: Source | None,
    truth: dict[str, list[float]] | None,
    settings: ServeSettings,
) -> RunPlan:
    """The run this form asks for, checked as the API checks it (APIError, or pydantic's
    ValidationError for a value out of its type)."""
    if source is None:
        raise APIError(422, "no_image", "Upload an image or pick an example first.", "image")
    for name, (low, high) in LIMITS.items():
        value = getattr(form, name)
        if not low <= value <= high:
            raise APIError(
                422, "bad_config", f"{name} must be from {low} to {high} here, got {value:g}", name
            )
    return settings.plan(form.request(truth), source.image)
