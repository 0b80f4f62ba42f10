"""What a run did, in memory and on disk: every VLM call with its image, marks, prompt and answer.

A trace folder holds ``trace.json``, the annotated images as PNG under ``images/`` and the
HTML report. Each image is what the VLM was sent (decoded, so a JPEG's pixels are kept
losslessly); images are ``image_scale`` times the size of the image as given, while marks and
pixels in ``trace.json`` are always in pixels of the image as given. Reports, replays,
evaluations and the web demo all read this format; its ``schema`` field versions it.
"""

from __future__ import annotations

import io
import json
import shutil
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pivot_vlm.errors import PivotError
from pivot_vlm.marks import Mark
from pivot_vlm.usage import Usage

SCHEMA = "pivot-vlm/trace/v1"
_CALL_IMAGES = ("instance*_iter*.*", "aggregate_iter*.*", "init_iter*.*", "context*.*")


def _suffix(data: bytes) -> str:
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
        return f"images/{who}_iter{self.index}{_suffix(self.image)}"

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


@dataclass(eq=False)
class Trace:
    """Everything a run recorded; ``answer`` is filled in when the run ends. ``context`` holds
    the context images sent before the current view in every query, as sent (their bytes)."""

    meta: dict[str, Any]
    source: Image.Image
    image_scale: float = 1.0
    context: tuple[bytes, ...] = ()
    iterations: list[CallRecord] = field(default_factory=list)
    aggregation_calls: list[CallRecord] = field(default_factory=list)
    init_calls: list[CallRecord] = field(default_factory=list)
    answer: dict[str, Any] | None = None
    answer_image: Image.Image | None = None
    wall_s: float = 0.0
    error: str | None = None
    folder: Path | None = None  # where each call's image is written as it comes (``open``)
    live: bool = False  # with a folder: trace.json rewritten (atomically) after every call

    def open(self, folder: str | Path, *, live: bool = False) -> None:
        """Write into ``folder`` as the run goes: each call's image is put on disk when the
        call is recorded and dropped from memory, so memory does not grow with the calls;
        ``live`` also rewrites trace.json after every call, so a crash loses nothing."""
        out = Path(folder)
        images = out / "images"
        try:
            images.mkdir(parents=True, exist_ok=True)
            for old in [p for pattern in _CALL_IMAGES for p in images.glob(pattern)]:
                old.unlink()  # a folder used before keeps no stale iterations
        except OSError as exc:
            raise PivotError(f"cannot write the trace to {out}: {exc.strerror or exc}") from None
        self.folder = out
        self.live = live
        self._write_context(out)

    @property
    def context_names(self) -> list[str]:
        """Where the context images are, relative to the trace folder."""
        return [f"images/context{i}{_suffix(data)}" for i, data in enumerate(self.context)]

    def _write_context(self, folder: Path) -> None:
        try:
            for name, data in zip(self.context_names, self.context, strict=True):
                (folder / name).write_bytes(data)
        except OSError as exc:
            raise PivotError(f"cannot write the trace to {folder}: {exc.strerror or exc}") from None

    def add(self, record: CallRecord, into: list[CallRecord]) -> CallRecord:
        """Append ``record`` to ``into`` (one of the call lists); with an open folder its image
        goes to disk now. Returns the record as kept."""
        if self.folder is not None and record.image:
            name = record.image_name
            try:
                (self.folder / name).write_bytes(record.image)
            except OSError as exc:
                raise PivotError(
                    f"cannot write the trace to {self.folder}: {exc.strerror or exc}"
                ) from None
            record = replace(record, image=b"", image_file=name)
        into.append(record)
        if self.live and self.folder is not None:
            self.write_json(self.folder, compact=True)
        return record

    @property
    def records(self) -> list[CallRecord]:
        return self.init_calls + self.iterations + self.aggregation_calls

    @property
    def calls(self) -> int:
        return len(self.records)

    @property
    def usage(self) -> Usage:
        total = Usage()
        for r in self.records:
            total = total + r.usage
        return total

    def to_dict(self) -> dict[str, Any]:
        usage = self.usage
        return {
            "schema": SCHEMA,
            **self.meta,
            "answer": self.answer,
            "error": self.error,
            "wall_s": round(self.wall_s, 6),
            "calls": self.calls,
            "usage": usage.to_dict(),
            "image_scale": self.image_scale,
            "source_image": "images/input.png",
            "answer_image": "images/answer.png" if self.answer_image is not None else None,
            "context_images": self.context_names,
            "iterations": [r.to_dict() for r in self.iterations],
            "aggregation_calls": [r.to_dict() for r in self.aggregation_calls],
            "init_calls": [r.to_dict() for r in self.init_calls],
        }

    def write(self, folder: str | Path) -> Path:
        """Write ``trace.json`` and the images into ``folder`` (each call's image as the bytes
        sent, the input and the answer as PNG); returns the JSON's path."""
        out = Path(folder)
        spooled = self.folder
        if spooled is None or spooled.resolve() != out.resolve():
            self.open(out)  # removes stale images, writes the context; spooled records copied
        try:
            images = out / "images"
            jobs: list[tuple[Image.Image | bytes, Path]] = [(self.source, images / "input.png")]
            if self.answer_image is not None:
                jobs.append((self.answer_image, images / "answer.png"))
            for r in self.records:  # the very bytes sent: no re-encoding
                if r.image:
                    (out / r.image_name).write_bytes(r.image)
                elif r.image_file is not None and spooled is not None and spooled != self.folder:
                    shutil.copyfile(spooled / r.image_file, out / r.image_file)
            with ThreadPoolExecutor(max_workers=2) as pool:  # zlib releases the GIL
                list(pool.map(_save_png, jobs))
        except OSError as exc:
            raise PivotError(f"cannot write the trace to {out}: {exc.strerror or exc}") from None
        return self.write_json(out)

    def write_json(self, folder: Path, *, compact: bool = False) -> Path:
        """Replace ``folder/trace.json`` atomically with the trace as it stands (``compact``:
        on one line, with the C encoder, three times faster: the live rewrites)."""
        path = folder / "trace.json"
        tmp = path.with_suffix(".json.tmp")
        try:
            text = json.dumps(self.to_dict(), indent=None if compact else 1)
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(path)
        except OSError as exc:
            raise PivotError(f"cannot write the trace to {folder}: {exc.strerror or exc}") from None
        return path


def _save_png(job: tuple[Image.Image | bytes, Path]) -> None:
    image, path = job
    if isinstance(image, bytes):
        image = Image.open(io.BytesIO(image))
    image.save(path, compress_level=1)


def load_trace(path: str | Path) -> dict[str, Any]:
    """Read a ``trace.json`` (or the folder holding one) as a dict."""
    p = Path(path)
    if p.is_dir():
        p = p / "trace.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PivotError(f"cannot read trace {p}: {exc}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise PivotError(f"{p} is not a pivot-vlm trace (schema {SCHEMA})")
    wrong = _wrong_field(data)
    if wrong is not None:
        raise PivotError(f"{p} is not a valid pivot-vlm trace: {wrong}")
    return data


_NUMBER = (int, float)
_OPTIONAL_TEXT = (str, type(None))
# What readers (the report, replays, evaluations) rely on: field -> the types it may have.
_TRACE_FIELDS: dict[str, tuple[type, ...]] = {
    "instruction": (str,),
    "image_size": (list,),
    "space": (dict,),
    "vlm": (dict,),
    "config": (dict,),
    "answer": (dict, type(None)),
    "error": _OPTIONAL_TEXT,
    "wall_s": _NUMBER,
    "calls": (int,),
    "usage": (dict,),
    "image_scale": _NUMBER,
    "source_image": _OPTIONAL_TEXT,
    "answer_image": _OPTIONAL_TEXT,
    "context_images": (list,),
    "iterations": (list,),
    "aggregation_calls": (list,),
    "init_calls": (list,),
}
_CALL_FIELDS: dict[str, tuple[type, ...]] = {
    "instance": (int, type(None)),
    "index": (int,),
    "image": (str,),
    "marks": (list,),
    "actions": (list,),
    "prompt": (str,),
    "response": _OPTIONAL_TEXT,
    "error": _OPTIONAL_TEXT,
    "parsed": (list,),
    "selected": (list,),
    "latency_s": _NUMBER,
    "usage": (dict,),
    "request_sha256": (str,),
    "view": (list, type(None)),
}


def _wrong_field(data: Mapping[str, Any]) -> str | None:
    """The first field whose type a reader could not use, said in words; None if all fit.
    A missing field is left to the reader (the report shows what is there)."""

    def wrong(where: str, value: Any, types: tuple[type, ...]) -> str | None:
        if isinstance(value, bool) and bool not in types or not isinstance(value, types):
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            return f"{where} must be {names}, got {type(value).__name__}"
        return None

    for name, types in _TRACE_FIELDS.items():
        if name in data and (why := wrong(name, data[name], types)) is not None:
            return why
    for part in ("init_calls", "iterations", "aggregation_calls"):
        for i, call in enumerate(data.get(part, ())):
            if not isinstance(call, dict):
                return f"{part}[{i}] must be an object, got {type(call).__name__}"
            for name, types in _CALL_FIELDS.items():
                if name in call and (why := wrong(f"{part}[{i}].{name}", call[name], types)):
                    return why
            for key in ("parsed", "selected"):
                if not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in call.get(key, ())
                ):
                    return f"{part}[{i}].{key} must be a list of integers"
            if not all(isinstance(m, dict) for m in call.get("marks", ())):
                return f"{part}[{i}].marks must be a list of objects"
    return None
