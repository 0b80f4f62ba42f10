"""What a run did, in memory and on disk: every VLM call with its image, marks, prompt and answer.

A trace folder holds ``trace.json``, the annotated images as PNG under ``images/`` and the
HTML report. Each image is what the VLM was sent (decoded, so a JPEG's pixels are kept
losslessly); images are ``image_scale`` times the size of the image as given, while marks and
pixels in ``trace.json`` are always in pixels of the image as given. Reports, replays,
evaluations and the web demo all read this format; its ``schema`` field versions it.

While a run writes into a folder (``Trace.open``) its calls are not kept in memory: each image
goes to a file and each record to an unnamed temporary file in the folder as it comes (read
back when asked; :mod:`pivot_vlm.trace.spool`), and ``trace.json`` is written one call at a
time. :mod:`pivot_vlm.trace.reading` reads one back.
"""

from __future__ import annotations

import io
import json
import shutil
import threading
import zlib
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from PIL import Image

from pivot_vlm.trace.call import CallRecord, call_text, image_suffix
from pivot_vlm.trace.reading import load_trace
from pivot_vlm.trace.schema import CALL_LISTS, SCHEMA
from pivot_vlm.trace.spool import CallChain, CallList, CallSequence, Spool, write_error
from pivot_vlm.usage import Usage

# CallRecord and load_trace: re-exported
__all__ = ["CallRecord", "Trace", "load_trace", "trace_text"]

_CALL_IMAGES = ("instance*_iter*.*", "aggregate_iter*.*", "init_iter*.*", "context*.*")


@dataclass(eq=False)
class Trace:
    """Everything a run recorded; ``answer`` is filled in when the run ends. ``context`` holds
    the context images sent before the current view in every query, as sent (their bytes);
    ``source_png``, where set, a PNG file holding exactly ``source`` (the input's own, see
    :class:`~pivot_vlm.prompting.images.LoadedImage`), written as ``input.png`` unchanged.

    Once ``open`` on a folder, the call lists are :class:`CallList` (records on disk, read
    back when asked: each read gives a new record object), and ``records`` a view of them."""

    meta: dict[str, Any]
    source: Image.Image
    image_scale: float = 1.0
    context: tuple[bytes, ...] = ()
    source_png: bytes | None = field(default=None, repr=False)
    iterations: list[CallRecord] = field(default_factory=list)
    aggregation_calls: list[CallRecord] = field(default_factory=list)
    init_calls: list[CallRecord] = field(default_factory=list)
    answer: dict[str, Any] | None = None
    answer_image: Image.Image | None = None
    wall_s: float = 0.0
    error: str | None = None
    folder: Path | None = None  # where each call's image is written as it comes (``open``)
    live: bool = False  # with a folder: trace.json rewritten (atomically) after every call
    # the calls' usage summed as ``add`` records them (init, then iterations, then aggregation)
    _usage: Usage = field(default_factory=Usage, init=False, repr=False)
    _usage_calls: int = field(default=0, init=False, repr=False)
    _usage_stage: int = field(default=0, init=False, repr=False)

    def open(self, folder: str | Path, *, live: bool = False) -> None:
        """Write into ``folder`` as the run goes: each call's image is put on disk when the
        call is recorded and dropped from memory, and so is the rest of its record (empty call
        lists become :class:`CallList`), so memory does not grow with the calls; ``live`` also
        rewrites trace.json after every call, so a crash loses nothing."""
        out = Path(folder)
        images = out / "images"
        try:
            images.mkdir(parents=True, exist_ok=True)
            for old in [p for pattern in _CALL_IMAGES for p in images.glob(pattern)]:
                old.unlink()  # a folder used before keeps no stale iterations
        except OSError as exc:
            raise write_error(out, exc) from None
        self.folder = out
        self.live = live
        self._write_context(out)
        spool: Spool | None = None
        for name in CALL_LISTS:
            part = getattr(self, name)
            if isinstance(part, CallList):
                if live:
                    part.keep_json()
            elif not part:
                spool = spool or Spool(out)
                setattr(self, name, CallList(spool, live=live))

    @property
    def context_names(self) -> list[str]:
        """Where the context images are, relative to the trace folder."""
        return [f"images/context{i}{image_suffix(data)}" for i, data in enumerate(self.context)]

    def _write_context(self, folder: Path) -> None:
        try:
            for name, data in zip(self.context_names, self.context, strict=True):
                (folder / name).write_bytes(data)
        except OSError as exc:
            raise write_error(folder, exc) from None

    def add(self, record: CallRecord, into: list[CallRecord]) -> CallRecord:
        """Append ``record`` to ``into`` (one of the call lists); with an open folder its image
        goes to disk now. Returns the record as kept. Safe to call from several threads."""
        with self._guard():
            if self.folder is not None and record.image:
                name = record.image_name
                try:
                    (self.folder / name).write_bytes(record.image)
                except OSError as exc:
                    raise write_error(self.folder, exc) from None
                record = replace(record, image=b"", image_file=name)
            into.append(record)
            stage = next((k for k, p in enumerate(self._parts) if p is into), None)
            if stage is not None:
                if stage < self._usage_stage:
                    self._usage_stage = 3  # out of order: the sum is not the records' own
                self._usage_stage = max(self._usage_stage, stage)
                self._usage = self._usage + record.usage
                self._usage_calls += 1
            if self.live and self.folder is not None:
                self.write_json(self.folder, compact=True)
            return record

    def _guard(self) -> threading.RLock:
        """The lock of this trace's writes (made when first needed; not copied or pickled)."""
        lock = self.__dict__.get("_rlock")
        if lock is None:
            lock = self.__dict__.setdefault("_rlock", threading.RLock())
        return lock  # type: ignore[no-any-return]

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_rlock", None)
        return state

    @property
    def _parts(self) -> tuple[list[CallRecord], list[CallRecord], list[CallRecord]]:
        return (self.init_calls, self.iterations, self.aggregation_calls)

    @property
    def records(self) -> list[CallRecord]:
        """Every call, the direct guess first, then the iterations, then the aggregation: a
        list, or with an open folder a read-only view of the lists on disk."""
        parts = self._parts
        if any(isinstance(p, CallSequence) for p in parts):
            return CallChain(*parts)  # type: ignore[return-value]
        return [r for p in parts for r in p]

    @property
    def calls(self) -> int:
        return sum(len(p) for p in self._parts)

    @property
    def usage(self) -> Usage:
        parts = self._parts
        if (
            all(isinstance(p, CallList) for p in parts)
            and self._usage_stage < 3
            and self._usage_calls == self.calls
        ):
            return self._usage  # what summing the records would give, without reading them
        total = Usage()
        for p in parts:
            for r in p:
                total = total + r.usage
        return total

    def _head(self) -> dict[str, Any]:
        """``to_dict`` with the call lists as they are (records, not dicts)."""
        return {
            "schema": SCHEMA,
            **self.meta,
            "answer": self.answer,
            "error": self.error,
            "wall_s": round(self.wall_s, 6),
            "calls": self.calls,
            "usage": self.usage.to_dict(),
            "image_scale": self.image_scale,
            "source_image": "images/input.png",
            "answer_image": "images/answer.png" if self.answer_image is not None else None,
            "context_images": self.context_names,
            "iterations": self.iterations,
            "aggregation_calls": self.aggregation_calls,
            "init_calls": self.init_calls,
        }

    def to_dict(self) -> dict[str, Any]:
        """The whole trace as trace.json holds it (every call's record in memory at once)."""
        return {
            k: [r.to_dict() for r in v] if _is_call_list(k, v) else v
            for k, v in self._head().items()
        }

    def write(self, folder: str | Path) -> Path:
        """Write ``trace.json`` and the images into ``folder`` (each call's image as the bytes
        sent, the input and the answer as PNG); returns the JSON's path."""
        out = Path(folder)
        spooled = self.folder
        if spooled is None or spooled.resolve() != out.resolve():
            self.open(out)  # removes stale images, writes the context; spooled records copied
        moved = spooled is not None and spooled != self.folder
        try:
            images = out / "images"
            jobs: list[tuple[Image.Image, Path]] = []
            if self.source_png is not None:
                (images / "input.png").write_bytes(self.source_png)  # already its PNG
            else:
                jobs.append((self.source, images / "input.png"))
            if self.answer_image is not None:
                jobs.append((self.answer_image, images / "answer.png"))
            for part in self._parts:
                if isinstance(part, CallList) and part.images_on_disk and not moved:
                    continue  # every image already in this folder: no need to read the records
                for r in part:  # the very bytes sent: no re-encoding
                    if r.image:
                        (out / r.image_name).write_bytes(r.image)
                    elif r.image_file is not None and moved:
                        assert spooled is not None
                        shutil.copyfile(spooled / r.image_file, out / r.image_file)
            if len(jobs) > 1:
                with ThreadPoolExecutor(max_workers=2) as pool:  # zlib releases the GIL
                    list(pool.map(_save_png, jobs))
            else:
                for job in jobs:
                    _save_png(job)
        except OSError as exc:
            raise write_error(out, exc) from None
        path = self.write_json(out)
        with self._guard():
            for part in self._parts:
                if isinstance(part, CallList):
                    part.keep_json(False)  # the run is written: no more live rewrites to feed
        return path

    def write_json(self, folder: Path, *, compact: bool = False) -> Path:
        """Replace ``folder/trace.json`` atomically with the trace as it stands, written one
        call at a time: ``compact``, on one line (the live rewrites: what
        ``json.dumps(self.to_dict())`` gives), else in :func:`trace_text`'s layout."""
        path = folder / "trace.json"
        tmp = path.with_suffix(".json.tmp")
        with self._guard():
            try:
                with tmp.open("wb") as out:
                    _dump_trace(self._head(), out, compact=compact)
                tmp.replace(path)
            except OSError as exc:
                raise write_error(folder, exc) from None
        return path


def trace_text(doc: Mapping[str, Any]) -> str:
    """trace.json's text for the trace ``doc`` (``Trace.to_dict()``, or a trace read back):
    its fields indented by one space, and each call compact on a line of its own, so a
    trace of thousands of calls is as many lines, one call per line."""
    out = io.BytesIO()
    _dump_trace(doc, out, compact=False)
    return out.getvalue().decode("ascii")


def _is_call_list(key: str, value: Any) -> bool:
    return key in CALL_LISTS and isinstance(value, list | CallSequence)


def _dump_trace(head: Mapping[str, Any], out: IO[bytes], *, compact: bool) -> None:
    """``head`` (a trace's fields; its call lists of records, dicts or a :class:`CallList`)
    written piece by piece: ``compact``, as ``json.dumps(head)``; else as :func:`trace_text`
    lays it out. A :class:`CallList`'s calls are copied from their kept text."""
    comma, line = (", ", "") if compact else (",", "\n ")
    out.write(b"{")
    for n, (key, value) in enumerate(head.items()):
        out.write(f"{comma if n else ''}{line}{json.dumps(key)}: ".encode("ascii"))
        if not _is_call_list(key, value):
            text = json.dumps(value, indent=None if compact else 1)
            out.write((text if compact else text.replace("\n", "\n ")).encode("ascii"))
        elif not value:
            out.write(b"[]")
        elif compact and isinstance(value, CallList):
            out.write(b"[")
            value.write_compact(out)
            out.write(b"]")
        else:
            if isinstance(value, CallList):
                texts: Iterable[bytes] = value.texts()
            else:
                texts = (call_text(r) for r in value)
            out.write(b"[")
            for i, text in enumerate(texts):
                if i:
                    out.write(comma.encode("ascii"))
                if not compact:
                    out.write(b"\n  ")
                out.write(text)
            out.write(b"]" if compact else b"\n ]")
    out.write(b"}" if compact else b"\n}")


def _save_png(job: tuple[Image.Image, Path]) -> None:
    """``image`` as a PNG at ``path``, with zlib's run-length strategy: 10-30 % faster than
    level-1 deflate on photos and drawn images alike, and the files about as small."""
    image, path = job
    image.save(path, compress_level=1, compress_type=zlib.Z_RLE)
