"""One VLM call as a trace records it, and as trace.json holds it (``CallRecord.to_dict``)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pivot_vlm.marks import Mark
from pivot_vlm.usage import Usage

__all__ = ["CallRecord", "call_text", "image_suffix"]


def image_suffix(data: bytes) -> str:
    """The file suffix of encoded image bytes: ``.jpg`` for a JPEG, else ``.png``."""
    return ".jpg" if data[:2] == b"\xff\xd8" else ".png"


@dataclass(frozen=True, eq=False)
class CallRecord:
    """One VLM call: an iteration of an instance, or the aggregation query (instance None)."""

    instance: int | None
    index: int
    image: bytes
    marks: tuple[Mark, ...]
    actions: np.ndarray
    prompt: str
    response: str | None
    error: str | None
    parsed: tuple[int, ...]
    selected: tuple[int, ...]
    kept: bool
    distribution: Mapping[str, Any] | None
    latency_s: float
    usage: Usage
    request_sha256: str
    shortfall: int = 0
    finish_reason: str | None = None
    cached: bool = False
    stage: str = "iteration"  # or "aggregate", "init" (a direct-pointing start)
    image_file: str | None = None  # set once the image is on disk (``image`` is then empty)
    best: tuple[float, ...] | None = None  # the instance's top-ranked candidate so far
    answer: tuple[float, ...] | None = None  # its estimate after this call (config.answer)
    # the part of the image as given that the call's image shows, (x0, y0, x1, y1) in its
    # pixels; None: the whole image (a zoomed call shows a crop, upscaled)
    view: tuple[float, float, float, float] | None = None

    @property
    def image_name(self) -> str:
        if self.image_file is not None:
            return self.image_file
        who = self.stage if self.instance is None else f"instance{self.instance}"
        return f"images/{who}_iter{self.index}{image_suffix(self.image)}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "instance": self.instance,
            "index": self.index,
            "image": self.image_name,
            "marks": [m.to_dict() for m in self.marks],
            "actions": [[float(v) for v in a] for a in self.actions],
            "prompt": self.prompt,
            "response": self.response,
            "error": self.error,
            "parsed": list(self.parsed),
            "selected": list(self.selected),
            "kept_distribution": self.kept,
            "distribution": None if self.distribution is None else dict(self.distribution),
            "best": None if self.best is None else [float(v) for v in self.best],
            "answer": None if self.answer is None else [float(v) for v in self.answer],
            "latency_s": round(self.latency_s, 6),
            "usage": self.usage.to_dict(),
            "request_sha256": self.request_sha256,
            "shortfall": self.shortfall,
            "finish_reason": self.finish_reason,
            "cached": self.cached,
            "stage": self.stage,
            "view": None if self.view is None else [float(v) for v in self.view],
        }


def call_text(call: CallRecord | Mapping[str, Any]) -> bytes:
    """A call's compact trace.json text: ``json.dumps`` of its dict (of the record's, for a
    :class:`CallRecord`)."""
    doc = call.to_dict() if isinstance(call, CallRecord) else call
    return json.dumps(doc).encode("ascii")
