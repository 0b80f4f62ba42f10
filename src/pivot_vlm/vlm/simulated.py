"""The simulated VLM: answers PIVOT prompts from a task's ground truth through a seeded error model.

It exists so everything can be run, tested and benchmarked with no model at hand, and it is
always named as a simulator. It reads what a real VLM reads — the prompt text (how many
labels to give, in which order and format) and the annotated image, through the marks it
carries (where each label was drawn) — plus the judge, which stands in for understanding the
instruction. It never sees the candidates' actions.

The error model, all fractions of the image width unless noted:

- ``bias``: a persistent offset per example (seeded by the judge), the model's systematic
  misreading of where the target is; iterating cannot remove it, so it sets the error floor.
  It is a fraction of the width of the image as given and lives in its pixels: zooming in
  does not shrink it;
- ``noise``: fresh perception noise on every call, which parallel calls average out. It is a
  fraction of the width of the image *shown*, so it lives in displayed pixels: a zoomed query
  (``ImagePart.view``: a crop upscaled to the working size) that shows a quarter of the
  width is perceived with a quarter of the noise in pixels of the image as given. A zoomed
  query whose crop does not contain the target (the judge's centre) cannot be answered from
  what it shows: the simulator then ranks the marks at random;
- ``depth_factor``: for a judge that reads depth (``cost_marks``, the embodied judges), each
  mark's distance from the camera is perceived with a relative error whose persistent and
  fresh parts are ``depth_factor`` × ``bias`` and × ``noise``: depth cues (circle size and
  colour) are read worse than image position, as the paper found;
- ``confusion``: the chance of reporting a neighbour's label instead, growing as marks crowd;
- ``format_failure``: the chance of a reply with no usable answer;
- ``disobey``: the chance of giving a different number of labels than asked;
- answer styles (JSON, fenced JSON, chain of thought then the answer, ``Arrow:`` lists);
- latency with jitter, and injectable exceptions (``error_rate`` or a ``fail`` hook).

Two profiles reproduce the oracles of issue 13's side-by-side comparison with the official
PIVOT demo; they are test instruments, not models: ``oracle-perfect`` picks the k labels
nearest the true centre; ``oracle-noisy`` believes the target is off by a persistent
per-example bias N(0, 0.05 W) per axis (seeded by the judge's key) plus fresh noise
N(0, 0.08 W) per axis on every call, and picks the k labels nearest that point. Neither
confuses labels, fails a format or gives a wrong number of labels.

Each reply is a pure function of (seed, request), so runs are reproducible whatever order
concurrent calls arrive in.
"""

from __future__ import annotations

import asyncio
import hashlib
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from pivot_vlm.errors import ConfigError, VLMError
from pivot_vlm.judges import DepthJudge, Judge
from pivot_vlm.marks import Mark
from pivot_vlm.parsing.regions import REGION_MARKER, REGIONS, region_cell
from pivot_vlm.validation import check_float
from pivot_vlm.vlm.base import Completion, ImagePart, Message, Usage

STYLES = ("json", "fenced", "cot", "plain")


@dataclass(frozen=True)
class SimProfile:
    """Parameters of the simulator's error model (see the module docstring)."""

    name: str
    bias: float = 0.0
    noise: float = 0.0
    confusion: float = 0.0
    format_failure: float = 0.0
    disobey: float = 0.0
    styles: tuple[tuple[str, float], ...] = (("json", 1.0),)
    latency_s: float = 0.0
    jitter: float = 0.2
    error_rate: float = 0.0
    depth_factor: float = 3.0

    def __post_init__(self) -> None:
        for name in ("bias", "noise"):
            check_float(name, getattr(self, name), 0.0, 1.0)
        for name in ("confusion", "format_failure", "disobey", "jitter", "error_rate"):
            check_float(name, getattr(self, name), 0.0, 1.0)
        check_float("latency_s", self.latency_s, 0.0, 3600.0)
        check_float("depth_factor", self.depth_factor, 0.0, 100.0)
        if not self.styles or any(s not in STYLES or w < 0 for s, w in self.styles):
            raise ConfigError(f"styles must be (style, weight) pairs with style in {STYLES}")


PROFILES: Mapping[str, SimProfile] = MappingProxyType(
    {
        "perfect": SimProfile("perfect"),
        # Calibrated with benchmarks/quality.py so that one iteration with one call lands about
        # 0.2 of the image width off, as GPT-4V did in the paper's offline navigation table.
        "default": SimProfile(
            "default",
            bias=0.12,
            noise=0.07,
            confusion=0.3,
            format_failure=0.05,
            disobey=0.1,
            styles=(("json", 0.4), ("fenced", 0.2), ("cot", 0.3), ("plain", 0.1)),
        ),
        # The simulated worlds' default: distinct objects on a table are easier to point at
        # than the navigation targets "default" was calibrated on (GPT-4V reaches the object
        # in most trials of the paper's Table 2). Chosen, not fitted to any figure.
        "tabletop": SimProfile(
            "tabletop",
            bias=0.02,
            noise=0.05,
            confusion=0.3,
            format_failure=0.05,
            disobey=0.1,
            styles=(("json", 0.4), ("fenced", 0.2), ("cot", 0.3), ("plain", 0.1)),
        ),
        "weak": SimProfile(
            "weak",
            bias=0.2,
            noise=0.15,
            confusion=0.5,
            format_failure=0.15,
            disobey=0.3,
            styles=(("json", 0.3), ("fenced", 0.2), ("cot", 0.4), ("plain", 0.1)),
        ),
    }
)


# Issue 13's oracles: test instruments, not models, so they are kept out of PROFILES (the
# profiles offered as VLM choices); ``sim:oracle-perfect`` and ``sim:oracle-noisy`` resolve.
ORACLE_PROFILES: Mapping[str, SimProfile] = MappingProxyType(
    {
        "oracle-perfect": SimProfile("oracle-perfect"),
        "oracle-noisy": SimProfile("oracle-noisy", bias=0.05, noise=0.08),
    }
)


def get_profile(name: str) -> SimProfile:
    """A named profile (or oracle); ConfigError lists the profiles on a miss."""
    try:
        return PROFILES[name] if name in PROFILES else ORACLE_PROFILES[name]
    except KeyError:
        raise ConfigError(
            f"unknown simulator profile {name!r}; choose one of {', '.join(PROFILES)}"
        ) from None


_K_RE = re.compile(
    r"\b(?:choose|select|pick|give|list|output|return|identify|top|up to|at most)\b"
    r"[^\d\n.]{0,40}?\b(\d{1,2})\b",
    re.IGNORECASE,
)
_CHOOSE_RE = re.compile(r"\bchoose (?:the )?(?:top )?(\d{1,2})\b", re.IGNORECASE)


def read_request(prompt: str) -> tuple[int, bool, bool]:
    """What the prompt asks for: (how many labels, worst first?, ``Arrow:`` format?).

    The built-in templates say "Choose K …" or "Return K …"; the last such phrase wins (the
    instruction, which may hold numbers of its own, usually comes before it). Like a model, the
    simulator can be misled by an instruction that itself asks for a number of labels.
    """
    found = _CHOOSE_RE.findall(prompt) or _K_RE.findall(prompt)
    k = int(found[-1]) if found else 1
    low = prompt.lower()
    worst = low.find("worst")
    worst_first = worst >= 0 and (low.find("best", worst) > worst)
    return max(k, 1), worst_first, "arrow: [" in low


def check_point_format(fmt: str, named: str) -> None:
    """The simulator answers direct-pointing questions in Gemini's ``[y, x]`` format only;
    ``named`` is how the caller's user wrote the format (a flag, a grid setting)."""
    if fmt != "gemini":
        raise ConfigError(
            "the simulated VLM answers direct pointing in Gemini's format only; "
            f"{named} needs a real model"
        )


class SimVLM:
    """A simulated VLM answering from ``judge`` with the error model of ``profile``."""

    simulated = True

    def __init__(
        self,
        judge: Judge,
        profile: str | SimProfile = "default",
        *,
        seed: int = 0,
        latency_s: float | None = None,
        fail: Callable[[int], BaseException | None] | None = None,
    ) -> None:
        prof = get_profile(profile) if isinstance(profile, str) else profile
        if latency_s is not None:
            prof = replace(prof, latency_s=latency_s)
        self.judge = judge
        self.profile = prof
        self.seed = int(seed)
        self.fail = fail
        self.name = f"sim:{prof.name}"
        self.calls = 0
        self._bias: dict[float, np.ndarray] = {}  # by image width

    def bias_px(self, width: float) -> np.ndarray:
        """This example's persistent offset in pixels for an image ``width`` wide (worked out
        once per judge and width: a pure function of them, the seed and the profile)."""
        key = float(width)  # the seed, judge and profile are fixed for this simulator
        found = self._bias.get(key)
        if found is None:
            rng = _rng(self.seed, b"bias", self.judge.key.encode())
            found = rng.normal(0.0, self.profile.bias * width, size=2)
            if len(self._bias) >= 64:
                self._bias.clear()
            self._bias[key] = found
        return found.copy()

    def depth_bias(self) -> float:
        """This example's persistent relative error in perceived depth (0.1: 10 % too far)."""
        rng = _rng(self.seed, b"depth-bias", self.judge.key.encode())
        return float(rng.normal(0.0, self.profile.bias * self.profile.depth_factor))

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        index = self.calls
        self.calls += 1
        if self.fail is not None and (exc := self.fail(index)) is not None:
            raise exc
        start = time.perf_counter()
        prompt = "\n\n".join(m.text for m in messages)
        images = [img for m in messages for img in m.images]
        request = (prompt.encode(), *(img.data for img in images))
        rng = _rng(self.seed, *request)
        if self.profile.latency_s:  # its own stream: the answers do not depend on the latency
            jitter = self.profile.jitter * (2 * _rng(self.seed, b"latency", *request).random() - 1)
            await asyncio.sleep(self.profile.latency_s * max(0.0, 1 + jitter))
        if rng.random() < self.profile.error_rate:
            raise VLMError(f"{self.name}: simulated transient failure on call {index}")
        marked = [img for img in images if img.marks]
        if marked:
            text = self._answer(prompt, marked[-1], rng)
        elif images and "[y, x]" in prompt:  # a direct-pointing question (Gemini's format)
            text = self._point(images[-1], rng)
        elif images and REGION_MARKER in prompt:  # the text-only baseline's question
            text = self._region(images[-1], rng)
        else:
            text = "I don't see any labels."
        pixels = sum(img.width * img.height for img in images)
        usage = Usage(len(prompt) // 4 + pixels // 750, len(text) // 4, 0.0)
        return Completion(text, usage, time.perf_counter() - start, self.name)

    def _point(self, image: ImagePart, rng: np.random.Generator) -> str:
        """Where it believes the target is, as ``[y, x]`` normalised to 0–1000."""
        w, h = image.width / image.scale, image.height / image.scale
        noise = rng.normal(0, self.profile.noise * w, 2)
        x, y = np.clip(np.array(self.judge.center) + self.bias_px(w) + noise, 0, [w, h])
        return f'[{{"point": [{round(1000 * y / h)}, {round(1000 * x / w)}], "label": "target"}}]'

    def _region(self, image: ImagePart, rng: np.random.Generator) -> str:
        """Which of the 3×3 regions it believes the target is in, in words."""
        w, h = image.width / image.scale, image.height / image.scale
        if rng.random() < self.profile.format_failure:
            return "It is hard to say which region that is."
        noise = rng.normal(0, self.profile.noise * w, 2)
        x, y = np.clip(np.array(self.judge.center) + self.bias_px(w) + noise, 0, [w - 1, h - 1])
        col, row = region_cell(float(x), float(y), (w, h))
        if rng.random() < self.profile.confusion:  # as with marks: a neighbour instead
            col, row = np.clip([col, row] + rng.choice([-1, 0, 1], 2, replace=True), 0, 2)
        return f"Region: {REGIONS[3 * int(row) + int(col)]}"

    def _answer(self, prompt: str, image: ImagePart, rng: np.random.Generator) -> str:
        p = self.profile
        k, worst_first, arrow = read_request(prompt)
        marks = image.marks
        labels = np.array([m.label for m in marks])
        centers = np.array([m.center for m in marks], float)
        radii = np.array([m.radius for m in marks], float)
        shown = image.width / image.scale  # the width shown, in pixels of the image as given
        width = shown if image.source_size is None else float(image.source_size[0])
        if rng.random() < p.format_failure:
            return _failure(rng, labels, arrow)
        seen = centers - self.bias_px(width) - rng.normal(0.0, p.noise * shown, size=2)
        if image.view is not None and not _inside(self.judge.center, image.view):
            order = rng.permutation(len(marks))  # the target is not in the crop shown
        else:
            order = np.argsort(self._cost(marks, seen, rng), kind="stable")
        if rng.random() < p.disobey:
            k += int(rng.choice([-1, 1, 2]))
        k = int(np.clip(k, 1, len(marks)))
        picked: list[int] = []
        for i in order[:k]:
            j = _confused(i, centers, radii, p.confusion, rng)
            lab = int(labels[j])
            if lab not in picked:
                picked.append(lab)
        style = _choose(rng, p.styles)
        return _format(picked, style, arrow, worst_first, labels, rng)

    def _cost(
        self, marks: Sequence[Mark], seen: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """The judge's cost of each mark as perceived at ``seen``.

        A :class:`~pivot_vlm.judges.DepthJudge` also gets each mark's perceived depth (NaN
        for a mark without one); any other judge is asked ``cost(seen)`` and the random
        stream is the same as before depth existed.
        """
        if not isinstance(self.judge, DepthJudge):
            return np.asarray(self.judge.cost(seen), float)
        p = self.profile
        depth = np.array([np.nan if m.depth is None else m.depth for m in marks], float)
        error = self.depth_bias() + rng.normal(0.0, p.noise * p.depth_factor, size=len(marks))
        perceived = depth * np.maximum(1.0 + error, 0.05)
        return np.asarray(self.judge.cost_marks(marks, seen, perceived), float)


def _inside(point: tuple[float, float], box: tuple[float, float, float, float]) -> bool:
    return box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3]


def _rng(seed: int, *parts: bytes) -> np.random.Generator:
    digest = hashlib.sha256(b"\0".join(parts)).digest()
    words = np.frombuffer(digest, dtype=np.uint32)
    return np.random.default_rng(np.random.SeedSequence([seed, *words.tolist()]))


def _confused(
    i: int, centers: np.ndarray, radii: np.ndarray, confusion: float, rng: np.random.Generator
) -> int:
    """Mark ``i``, or its nearest neighbour with a chance that grows as they crowd together."""
    if confusion <= 0 or len(centers) < 2:
        return i
    d = np.hypot(*(centers - centers[i]).T)
    d[i] = np.inf
    j = int(np.argmin(d))
    touching = radii[i] + radii[j]
    chance = confusion * min(1.0, (touching / max(d[j], 1e-9)) ** 2)
    return j if rng.random() < chance else i


def _choose(rng: np.random.Generator, weighted: tuple[tuple[str, float], ...]) -> str:
    names = [n for n, _ in weighted]
    w = np.array([x for _, x in weighted], float)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _format(
    picked: list[int],
    style: str,
    arrow: bool,
    worst_first: bool,
    labels: np.ndarray,
    rng: np.random.Generator,
) -> str:
    """The reply for ``picked`` (best first), listed in the order the prompt asked for."""
    listed = ", ".join(str(x) for x in (picked[::-1] if worst_first else picked))
    answer = f"Arrow: [{listed}]" if arrow else '{"points": [' + listed + "]}"
    if style == "fenced":
        return f"```{'' if arrow else 'json'}\n{answer}\n```"
    if style == "cot":
        others = [int(x) for x in labels if int(x) not in picked]
        rejected = rng.choice(others, size=min(2, len(others)), replace=False) if others else []
        lines = [f"Label {x} does not fit the instruction." for x in rejected]
        lines.append(f"Label {picked[0]} matches it best.")
        return " ".join(lines) + f"\nFinal answer: {answer}"
    if style == "plain":
        things = "arrows" if arrow else "points"
        if worst_first:
            return f"The {things} from worst to best are {listed}."
        return f"The best {things} are {listed}."
    return answer


def _failure(rng: np.random.Generator, labels: np.ndarray, arrow: bool) -> str:
    """A reply with no usable answer: a refusal, a truncated answer, or labels not drawn."""
    start, end = ("Arrow: [", "]") if arrow else ('{"points": [', "]}")
    options = (
        "I'm sorry, I can't tell which label fits.",
        start,
        start + str(int(labels.max()) + 7) + end,
    )
    return options[int(rng.integers(len(options)))]
