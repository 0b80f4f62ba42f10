"""A simulated VLM for the arrow-sensitivity study: answers from ground truth through an error
model, so the study runs offline. It is a simulator, named ``sim-arrows:PROFILE`` and flagged
``simulated``; its numbers say how the evaluation behaves, never how a real model does.

What it reads: the prompt text (which object is asked about) and the image it is sent. It knows
the items it was built with by the SHA-256 of their pixels (an explicit registry), and finds the
item by decoding the image and hashing its pixels, so any lossless encoding (PNG) works; an
image it does not know (a JPEG, another dataset) gets a reply with no answer.

The error model, each a documented guess at how VLMs fail (not fitted to any model, and not
to the paper's GPT-4V numbers, which the tables print beside it for reference only):

- toy arrows: the arrow is read right with chance ``sigmoid(logit)``,
  ``logit = base + thickness·ln(width / 2 px) + contrast·ln(C) − long_head·(tip − 0.1) / 0.4``,
  where ``C`` is the WCAG contrast ratio of the arrow colour against the white canvas (1.07
  for yellow … 9.4 for purple) and ``tip`` the head's ``tipLength``: thin, low-contrast arrows
  are read worse, and so are long heads, whose barbs (up to half the shaft) make the drawing
  an ambiguous corner rather than an arrow. An arrow not read gets the model's favourite
  answer ("up-right", the direction of "increase") with chance ``favourite``, else the
  opposite direction (head and tail swapped) with a share ``flip × √(0.3 / tip)`` (small
  heads are missed), else a direction 90° off, or 45° off (a cardinal, outside the answer
  set) one time in ``cardinal``⁻¹;
- referential arrows: ``logit = ref_base + ref_size·ln(size / 50 px) − ref_similar·S
  − ref_clutter·ln(objects / 4) − ref_thin·[hanger or brush] + ref_contrast·ln(C_table)
  + ref_thickness·ln(width / 2 px) − ref_long_head·(tip − 0.1) / 0.4``, where ``S`` sums each
  other object's similarity to the target (``exp(−ΔRGB / 100)``, × 0.3 unless the same kind)
  and ``C_table`` is the arrow's contrast against the tabletop: small, thin, look-alike and
  cluttered targets are missed more, and so are arrows that blend into the table or whose
  long barbs crowd the scene. A wrong answer is another arrow, drawn in proportion to how much
  its object resembles the target (+0.1);
- ``format_failure``: the chance of a reply with no usable answer;
- answer styles vary (a word, a compass bearing, a sentence, JSON, reasoning then
  ``Answer:``) so the parsers are exercised as real replies would.

Each reply is a pure function of (seed, request): the random stream is seeded by the SHA-256
of the prompt text and image bytes, so concurrent runs are reproducible in any order.
"""

from __future__ import annotations

import asyncio
import hashlib
import io
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from pivot_vlm.errors import ConfigError
from pivot_vlm.evaluation.arrows.data import ARROW_COLORS, COMPASS, HEAD_SIZES, THICKNESSES
from pivot_vlm.evaluation.arrows.scenes import ArrowItem, ReferentialItem
from pivot_vlm.evaluation.arrows.single import BACKGROUND, SingleArrowItem
from pivot_vlm.evaluation.arrows.tabletop import TABLE_COLOR, THIN_KINDS
from pivot_vlm.marks import RGB
from pivot_vlm.validation import check_float
from pivot_vlm.vlm.base import Completion, ImagePart, Message, Usage

__all__ = [
    "ARROW_PROFILES",
    "ArrowSimProfile",
    "SimArrowVLM",
    "contrast_ratio",
    "get_arrow_profile",
    "image_key",
    "p_correct",
]


_TOY_TERMS = ("base", "thickness", "contrast", "long_head")
_REF_TERMS = (
    "ref_base",
    "ref_size",
    "ref_similar",
    "ref_clutter",
    "ref_thin",
    "ref_contrast",
    "ref_thickness",
    "ref_long_head",
)


@dataclass(frozen=True)
class ArrowSimProfile:
    """Coefficients of the simulator's error model (see the module docstring)."""

    name: str
    base: float = 1.9
    thickness: float = 0.3
    contrast: float = 0.45
    long_head: float = 0.9
    favourite: float = 0.35
    flip: float = 0.4
    cardinal: float = 0.1
    ref_base: float = 1.2
    ref_size: float = 1.0
    ref_similar: float = 1.0
    ref_clutter: float = 0.8
    ref_thin: float = 0.6
    ref_contrast: float = 0.5
    ref_thickness: float = 0.2
    ref_long_head: float = 1.0
    format_failure: float = 0.02
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("favourite", "flip", "cardinal", "format_failure"):
            check_float(name, getattr(self, name), 0.0, 1.0)
        check_float("latency_s", self.latency_s, 0.0, 3600.0)
        for name in (*_TOY_TERMS, *_REF_TERMS):
            check_float(name, getattr(self, name), -100.0, 100.0)


def _perfect() -> ArrowSimProfile:
    terms = dict.fromkeys((*_TOY_TERMS, *_REF_TERMS), 0.0)
    terms.update(base=50.0, ref_base=50.0)
    return ArrowSimProfile("perfect", **terms, format_failure=0.0)  # type: ignore[arg-type]


ARROW_PROFILES: Mapping[str, ArrowSimProfile] = MappingProxyType(
    {
        "perfect": _perfect(),
        "default": ArrowSimProfile("default"),
        "weak": ArrowSimProfile("weak", base=0.4, ref_base=-0.2, format_failure=0.08),
    }
)


def get_arrow_profile(name: str) -> ArrowSimProfile:
    """A named profile; ConfigError lists the names on a miss."""
    try:
        return ARROW_PROFILES[name]
    except KeyError:
        raise ConfigError(
            f"unknown sim-arrows profile {name!r}; choose one of {', '.join(ARROW_PROFILES)}"
        ) from None


def _luminance(rgb: RGB) -> float:
    def lin(c: int) -> float:
        v = c / 255.0
        return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4

    r, g, b = (lin(c) for c in rgb)
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def contrast_ratio(a: RGB, b: RGB) -> float:
    """The WCAG 2 contrast ratio of two colours: 1 (same) to 21 (black on white)."""
    la, lb = _luminance(a), _luminance(b)
    return (max(la, lb) + 0.05) / (min(la, lb) + 0.05)


def _similarity(item: ReferentialItem, other: int) -> float:
    t, o = item.target_object, item.objects[other]
    colour = math.exp(-math.dist(t.rgb, o.rgb) / 100.0)
    return colour * (1.0 if o.kind == t.kind else 0.3)


def p_correct(item: ArrowItem, profile: ArrowSimProfile) -> float:
    """The simulator's chance of reading ``item`` right (before format failures and lucky
    guesses)."""
    p = profile
    width = THICKNESSES[item.thickness]
    long_head = (HEAD_SIZES[item.head] - 0.1) / 0.4
    if isinstance(item, SingleArrowItem):
        logit = (
            p.base
            + p.thickness * math.log(width / 2.0)
            + p.contrast * math.log(contrast_ratio(ARROW_COLORS[item.color], BACKGROUND))
            - p.long_head * long_head
        )
    else:
        target = item.target_object
        similar = sum(_similarity(item, j) for j in range(len(item.objects)) if j != item.target)
        logit = (
            p.ref_base
            + p.ref_size * math.log(target.size / 50.0)
            - p.ref_similar * similar
            - p.ref_clutter * math.log(len(item.objects) / 4.0)
            - p.ref_thin * (target.kind in THIN_KINDS)
            + p.ref_contrast * math.log(contrast_ratio(ARROW_COLORS[item.color], TABLE_COLOR))
            + p.ref_thickness * math.log(width / 2.0)
            - p.ref_long_head * long_head
        )
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, logit))))


def image_key(image: Image.Image) -> str:
    """The registry key of an image: SHA-256 of its size and RGB pixels."""
    rgb = image if image.mode == "RGB" else image.convert("RGB")
    h = hashlib.sha256(f"{rgb.size[0]}x{rgb.size[1]}:".encode())
    h.update(rgb.tobytes())
    return h.hexdigest()


_WORDS = {
    "up": ("up", "upward", "north", "N", "straight up", "towards the top"),
    "up-right": ("up-right", "upper right", "north-east", "NE", "up and to the right"),
    "right": ("right", "to the right", "east", "E", "rightward"),
    "down-right": ("down-right", "lower right", "south-east", "SE", "down and to the right"),
    "down": ("down", "downward", "south", "S", "towards the bottom"),
    "down-left": ("down-left", "lower left", "south-west", "SW", "down and to the left"),
    "left": ("left", "to the left", "west", "W", "leftward"),
    "up-left": ("up-left", "top left", "north-west", "NW", "up and to the left"),
}
assert set(_WORDS) == set(COMPASS)
_STYLES = ("word", "sentence", "json", "cot")


class SimArrowVLM:
    """The simulated answerer of the arrow study, knowing ``items`` (see the module docstring).

    Implements the :class:`~pivot_vlm.vlm.base.VLM` protocol; ``calls`` counts requests.
    """

    simulated = True

    def __init__(
        self,
        items: Iterable[ArrowItem],
        profile: str | ArrowSimProfile = "default",
        *,
        seed: int = 0,
        latency_s: float | None = None,
    ) -> None:
        prof = get_arrow_profile(profile) if isinstance(profile, str) else profile
        if latency_s is not None:
            prof = replace(prof, latency_s=latency_s)
        self.profile = prof
        self.seed = int(seed)
        self.name = f"sim-arrows:{prof.name}"
        self.calls = 0
        self._items: dict[str, ArrowItem] = {image_key(it.image): it for it in items}

    def __len__(self) -> int:
        return len(self._items)

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        self.calls += 1
        start = time.perf_counter()
        prompt = "\n\n".join(m.text for m in messages)
        images = [img for m in messages for img in m.images]
        rng = _rng(self.seed, prompt.encode(), *(img.data for img in images))
        if self.profile.latency_s:
            await asyncio.sleep(self.profile.latency_s * (0.8 + 0.4 * rng.random()))
        item = self._lookup(images[-1]) if images else None
        if item is None:
            text = "I can't make out any arrow I could answer about in this image."
        elif rng.random() < self.profile.format_failure:
            text = "I'm sorry, I can't tell from this image."
        elif isinstance(item, SingleArrowItem):
            text = self._direction_reply(item, rng)
        else:
            text = self._label_reply(item, prompt, rng)
        pixels = sum(img.width * img.height for img in images)
        usage = Usage(len(prompt) // 4 + pixels // 750, len(text) // 4, 0.0)
        return Completion(text, usage, time.perf_counter() - start, self.name)

    def _lookup(self, part: ImagePart) -> ArrowItem | None:
        try:
            with Image.open(io.BytesIO(part.data)) as img:
                return self._items.get(image_key(img))
        except (UnidentifiedImageError, OSError, ValueError):
            return None

    def _direction_reply(self, item: SingleArrowItem, rng: np.random.Generator) -> str:
        prof = self.profile
        if rng.random() < p_correct(item, prof):
            seen = item.answer
        elif rng.random() < prof.favourite:
            seen = "up-right"
        else:
            i = COMPASS.index(item.answer)
            flip = min(1.0, prof.flip * math.sqrt(0.3 / HEAD_SIZES[item.head]))
            u = rng.random()
            if u < flip:
                offset = 4
            else:
                side = int(rng.choice([-1, 1]))
                offset = side if u < flip + (1 - flip) * prof.cardinal else 2 * side
            seen = COMPASS[(i + offset) % 8]
        words = _WORDS[seen]
        said = words[int(rng.integers(len(words)))]
        style = _STYLES[int(rng.integers(len(_STYLES)))]
        if style == "word":
            return said
        if style == "sentence":
            return f"The arrow points {said}."
        if style == "json":
            return f'{{"direction": "{said}"}}'
        other = COMPASS[(COMPASS.index(seen) + 4) % 8]
        return (
            f"The arrowhead is at one end of the shaft, so the arrow is not pointing {other}.\n"
            f"Answer: {said}"
        )

    def _label_reply(self, item: ReferentialItem, prompt: str, rng: np.random.Generator) -> str:
        asked = _asked_object(item, prompt)
        if asked is None:
            return "I can't tell which object the question is about."
        if asked != item.target:  # asked about another object: answer about that one
            item = replace(item, target=asked)
        right = next(a.label for a in item.arrows if a.target == item.target)
        label = right
        if rng.random() >= p_correct(item, self.profile):
            wrong = [a for a in item.arrows if a.label != right]
            if wrong:
                w = np.array([_similarity(item, a.target) + 0.1 for a in wrong])
                label = wrong[int(rng.choice(len(wrong), p=w / w.sum()))].label
        name = item.target_object.name
        style = _STYLES[int(rng.integers(len(_STYLES)))]
        if style == "word":
            return str(label)
        if style == "sentence":
            return f"Arrow {label} points at {name}."
        if style == "json":
            return f'{{"arrow": {label}}}'
        others = [a.label for a in item.arrows if a.label != label]
        first = f"Arrow {others[0]} points at a different object. " if others else ""
        return f"{first}Arrow {label} ends right next to {name}.\nFinal answer: {label}"


def _asked_object(item: ReferentialItem, prompt: str) -> int | None:
    """The object the prompt asks about: the one whose name it mentions last."""
    low = prompt.lower()
    best, where = None, -1
    for j, obj in enumerate(item.objects):
        pos = low.rfind(obj.name.lower())
        if pos > where:
            best, where = j, pos
    return best


def _rng(seed: int, *parts: bytes) -> np.random.Generator:
    digest = hashlib.sha256(b"\0".join(parts)).digest()
    words = np.frombuffer(digest, dtype=np.uint32)
    return np.random.default_rng(np.random.SeedSequence([seed, *words.tolist()]))
