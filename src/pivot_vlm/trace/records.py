"""What a run did, in memory and on disk: every VLM call with its image, marks, prompt and answer.

A trace folder holds ``trace.json``, the annotated images as PNG under ``images/`` and the
HTML report. Each image is what the VLM was sent (decoded, so a JPEG's pixels are kept
losslessly); images are ``image_scale`` times the size of the image as given, while marks and
pixels in ``trace.json`` are always in pixels of the image as given. Reports, replays,
evaluations and the web demo all read this format; its ``schema`` field versions it.

While a run writes into a folder (``Trace.open``) its calls are not kept in memory: each image
goes to a file and each record to an unnamed temporary file in the folder as it comes (read
back when asked), and ``trace.json`` is written one call at a time. :func:`scan_trace` reads
one the same way (the report); :func:`load_trace` gives the whole file as a dict.
"""

from __future__ import annotations

import io
import json
import operator
import pickle
import shutil
import tempfile
import threading
import weakref
from array import array
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any, overload

import numpy as np
from PIL import Image

from pivot_vlm.errors import PivotError
from pivot_vlm.marks import Mark
from pivot_vlm.usage import Usage

SCHEMA = "pivot-vlm/trace/v1"
CALL_LISTS = ("iterations", "aggregation_calls", "init_calls")  # in trace.json's order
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


class _Spool:
    """An unnamed temporary file (in the trace folder, so on its disk) that bytes are appended
    to and read back from by position; it goes away when closed or when its owner does.

    A process keeps at most ``_OPEN_SPOOLS`` record spools open (a file descriptor each):
    past that, the oldest one's lists read their records back into memory and it closes, so
    a program holding thousands of results does not run out of descriptors."""

    def __init__(self, folder: Path, *, counted: bool = True) -> None:
        self.folder = folder
        try:
            self._file = tempfile.TemporaryFile(dir=folder)
        except OSError as exc:
            raise _write_error(folder, exc) from None
        self._lock = threading.Lock()
        self.size = 0
        self.lists: list[weakref.ref[CallList]] = []  # the lists whose records it holds
        weakref.finalize(self, self._file.close)
        if counted:
            _count_open(self)

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def retire(self) -> None:
        """Close, once every list on it holds its records in memory."""
        for ref in self.lists:
            if (calls := ref()) is not None:
                calls.hold_all()
        self.close()

    def put(self, data: bytes) -> int:
        """Append ``data``; where it starts."""
        with self._lock:
            try:
                self._file.seek(self.size)
                self._file.write(data)
            except OSError as exc:
                raise _write_error(self.folder, exc) from None
            at = self.size
            self.size += len(data)
            return at

    def get(self, at: int, size: int) -> bytes:
        with self._lock:
            try:
                self._file.seek(at)
                data = self._file.read(size)
            except (OSError, ValueError) as exc:
                raise PivotError(f"cannot read the trace's calls back: {exc}") from None
        if len(data) != size:
            raise PivotError("cannot read the trace's calls back: the spool file is short")
        return data

    def copy_to(self, out: IO[bytes]) -> None:
        """Write everything appended so far to ``out``."""
        with self._lock:
            self._file.flush()
            self._file.seek(0)
            left = self.size
            while left > 0:
                chunk = self._file.read(min(left, 1 << 20))
                if not chunk:
                    raise PivotError("cannot read the trace's calls back: the spool file is short")
                out.write(chunk)
                left -= len(chunk)


_OPEN_SPOOLS = 128
_open_spools: list[weakref.ref[_Spool]] = []
_open_lock = threading.Lock()


def _count_open(spool: _Spool) -> None:
    with _open_lock:
        _open_spools[:] = [s for s in _open_spools if (t := s()) is not None and not t.closed]
        _open_spools.append(weakref.ref(spool))
        victims = [s() for s in _open_spools[: max(0, len(_open_spools) - _OPEN_SPOOLS)]]
        del _open_spools[: len(victims)]
    for victim in victims:
        if victim is not None:
            victim.retire()


def _write_error(folder: Path, exc: OSError) -> PivotError:
    return PivotError(f"cannot write the trace to {folder}: {exc.strerror or exc}")


class _Calls(Sequence[CallRecord]):
    """What the on-disk call lists share with ``list``: indexing (slices give lists), equality
    with a list, ``+``; a copy or a pickle of one is a plain list."""

    @overload
    def __getitem__(self, i: int) -> CallRecord: ...
    @overload
    def __getitem__(self, i: slice) -> list[CallRecord]: ...
    def __getitem__(self, i: int | slice) -> CallRecord | list[CallRecord]:
        n = len(self)
        if isinstance(i, slice):
            return [self._at(j) for j in range(*i.indices(n))]
        j = operator.index(i)
        if j < 0:
            j += n
        if not 0 <= j < n:
            raise IndexError("call index out of range")
        return self._at(j)

    def _at(self, j: int) -> CallRecord:
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, list | _Calls):
            return NotImplemented
        return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))

    __hash__ = None  # type: ignore[assignment]

    def __add__(self, other: Iterable[CallRecord]) -> list[CallRecord]:
        return [*self, *other]

    def __radd__(self, other: Iterable[CallRecord]) -> list[CallRecord]:
        return [*other, *self]

    def __reduce__(self) -> tuple[Any, ...]:
        return (list, (list(self),))

    def __repr__(self) -> str:
        return f"<{len(self)} call records on disk>"


class CallList(_Calls):
    """A trace's list of calls (``Trace.iterations``, …) while it writes into a folder: each
    record appended is pickled into the trace's spool file and unpickled when read (a new
    object each time), so memory holds two numbers per call. With ``keep_json`` (a live
    trace), each record is also kept as compact trace.json text, so a live rewrite copies
    bytes rather than encoding every call again."""

    def __init__(self, spool: _Spool, *, live: bool = False) -> None:
        self._spool = spool
        spool.lists.append(weakref.ref(self))
        self._where = array("q")  # (offset, size) per record in the spool
        self._held: dict[int, CallRecord] = {}  # records kept in memory, by position
        self._json: _Spool | None = None
        self._json_on = False
        self.images_on_disk = True  # no record here holds its image's bytes
        if live:
            self.keep_json()

    def __len__(self) -> int:
        return len(self._where) // 2

    def __iter__(self) -> Iterator[CallRecord]:
        j = 0
        while j < len(self):
            yield self._at(j)
            j += 1

    def _at(self, j: int) -> CallRecord:
        held = self._held.get(j)
        if held is not None:
            return held
        at, size = self._where[2 * j], self._where[2 * j + 1]
        record: CallRecord = pickle.loads(self._spool.get(at, size))
        return record

    def append(self, record: CallRecord) -> None:
        data: bytes | None = None
        if not self._spool.closed:
            try:
                data = pickle.dumps(record, protocol=pickle.HIGHEST_PROTOCOL)
            except (pickle.PicklingError, TypeError, AttributeError):
                pass  # held in memory instead
        if data is None:
            self._held[len(self)] = record
            self._where.extend((-1, 0))
        else:
            self._where.extend((self._spool.put(data), len(data)))
        if self._json_on:
            self._put_json(record)
        if record.image:
            self.images_on_disk = False

    def hold_all(self) -> None:
        """Read every record into memory (the spool is about to close)."""
        for j in range(len(self)):
            if j not in self._held:
                self._held[j] = self._at(j)

    def keep_json(self, keep: bool = True) -> None:
        """Keep each record's trace.json text from now on (and for those already here), or
        (``keep=False``) no longer."""
        if not keep:
            self._json_on = False
            if self._json is not None:
                self._json.close()
                self._json = None
        elif not self._json_on:
            self._json_on = True
            for record in self:
                self._put_json(record)

    def _put_json(self, record: CallRecord) -> None:
        if self._json is None:
            self._json = _Spool(self._spool.folder, counted=False)
        text = json.dumps(record.to_dict())
        self._json.put(((", " if self._json.size else "") + text).encode("ascii"))

    def write_compact(self, out: IO[bytes]) -> None:
        """The records as trace.json's compact form writes them, comma-separated."""
        self.keep_json()
        if self._json is not None:
            self._json.copy_to(out)


class _Chain(_Calls):
    """Several call lists read as one, in order."""

    def __init__(self, *parts: Sequence[CallRecord]) -> None:
        self._parts = parts

    def __len__(self) -> int:
        return sum(len(p) for p in self._parts)

    def __iter__(self) -> Iterator[CallRecord]:
        for part in self._parts:
            yield from part

    def _at(self, j: int) -> CallRecord:
        for part in self._parts:
            if j < len(part):
                return part[j]
            j -= len(part)
        raise IndexError("call index out of range")


@dataclass(eq=False)
class Trace:
    """Everything a run recorded; ``answer`` is filled in when the run ends. ``context`` holds
    the context images sent before the current view in every query, as sent (their bytes).

    Once ``open`` on a folder, the call lists are :class:`CallList` (records on disk, read
    back when asked: each read gives a new record object), and ``records`` a view of them."""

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
            raise _write_error(out, exc) from None
        self.folder = out
        self.live = live
        self._write_context(out)
        spool: _Spool | None = None
        for name in CALL_LISTS:
            part = getattr(self, name)
            if isinstance(part, CallList):
                if live:
                    part.keep_json()
            elif not part:
                spool = spool or _Spool(out)
                setattr(self, name, CallList(spool, live=live))

    @property
    def context_names(self) -> list[str]:
        """Where the context images are, relative to the trace folder."""
        return [f"images/context{i}{_suffix(data)}" for i, data in enumerate(self.context)]

    def _write_context(self, folder: Path) -> None:
        try:
            for name, data in zip(self.context_names, self.context, strict=True):
                (folder / name).write_bytes(data)
        except OSError as exc:
            raise _write_error(folder, exc) from None

    def add(self, record: CallRecord, into: list[CallRecord]) -> CallRecord:
        """Append ``record`` to ``into`` (one of the call lists); with an open folder its image
        goes to disk now. Returns the record as kept. Safe to call from several threads."""
        with self._guard():
            if self.folder is not None and record.image:
                name = record.image_name
                try:
                    (self.folder / name).write_bytes(record.image)
                except OSError as exc:
                    raise _write_error(self.folder, exc) from None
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
        if any(isinstance(p, _Calls) for p in parts):
            return _Chain(*parts)  # type: ignore[return-value]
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
            jobs: list[tuple[Image.Image | bytes, Path]] = [(self.source, images / "input.png")]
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
            with ThreadPoolExecutor(max_workers=2) as pool:  # zlib releases the GIL
                list(pool.map(_save_png, jobs))
        except OSError as exc:
            raise _write_error(out, exc) from None
        path = self.write_json(out)
        for part in self._parts:
            if isinstance(part, CallList):
                part.keep_json(False)  # the run is written: no more live rewrites to feed
        return path

    def write_json(self, folder: Path, *, compact: bool = False) -> Path:
        """Replace ``folder/trace.json`` atomically with the trace as it stands, written one
        call at a time (``compact``: on one line, the live rewrites; the text is what
        ``json.dumps(self.to_dict())`` would give, with ``indent=1`` unless compact)."""
        path = folder / "trace.json"
        tmp = path.with_suffix(".json.tmp")
        with self._guard():
            try:
                with tmp.open("wb") as out:
                    _dump_trace(self._head(), out, compact=compact)
                tmp.replace(path)
            except OSError as exc:
                raise _write_error(folder, exc) from None
        return path


def _is_call_list(key: str, value: Any) -> bool:
    return key in CALL_LISTS and isinstance(value, list | _Calls)


def _dump_trace(head: Mapping[str, Any], out: IO[bytes], *, compact: bool) -> None:
    """``json.dumps(head, indent=None if compact else 1)``, written piece by piece: each call
    list one record at a time, a :class:`CallList` in compact form by copying its text."""
    indent = None if compact else 1
    comma, line = (", ", "") if compact else (",", "\n ")

    def dump(value: Any, pad: str) -> bytes:
        text = json.dumps(value, indent=indent)
        return (text if compact else text.replace("\n", pad)).encode("ascii")

    out.write(b"{")
    for n, (key, value) in enumerate(head.items()):
        out.write(f"{comma if n else ''}{line}{json.dumps(key)}: ".encode("ascii"))
        if not _is_call_list(key, value):
            out.write(dump(value, "\n "))
        elif not value:
            out.write(b"[]")
        elif compact and isinstance(value, CallList):
            out.write(b"[")
            value.write_compact(out)
            out.write(b"]")
        else:
            out.write(b"[")
            for i, record in enumerate(value):
                out.write(f"{comma if i else ''}{'' if compact else chr(10) + '  '}".encode())
                out.write(dump(record.to_dict(), "\n  "))
            out.write(b"]" if compact else b"\n ]")
    out.write(b"}" if compact else b"\n}")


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
    for name, types in _TRACE_FIELDS.items():
        if name in data and (why := _wrong_value(name, data[name], types)) is not None:
            return why
    for part in ("init_calls", "iterations", "aggregation_calls"):
        for i, call in enumerate(data.get(part, ())):
            if (why := _wrong_call(f"{part}[{i}]", call)) is not None:
                return why
    return None


def _wrong_value(where: str, value: Any, types: tuple[type, ...]) -> str | None:
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
        return f"{where} must be {names}, got {type(value).__name__}"
    return None


def _wrong_call(where: str, call: Any) -> str | None:
    """What is wrong with the call record ``call`` (at ``where``) for a reader; None if nothing."""
    if not isinstance(call, dict):
        return f"{where} must be an object, got {type(call).__name__}"
    for name, types in _CALL_FIELDS.items():
        if name in call and (why := _wrong_value(f"{where}.{name}", call[name], types)):
            return why
    for key in ("parsed", "selected"):
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in call.get(key, ())):
            return f"{where}.{key} must be a list of integers"
    if not all(isinstance(m, dict) for m in call.get("marks", ())):
        return f"{where}.marks must be a list of objects"
    return None


class TraceScan:
    """A trace.json read without holding its calls: ``fields`` has every top-level field but
    the call lists, ``counts`` how many calls each list holds; ``calls()`` reads them again,
    one at a time, from the file as it was opened (one replaced meanwhile is not mixed in)."""

    def __init__(
        self,
        path: Path,
        fields: dict[str, Any],
        counts: dict[str, int],
        *,
        file: IO[str] | None = None,
        data: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = path
        self.fields = fields
        self.counts = counts
        self._file = file
        self._data = data

    def calls(self) -> Iterator[tuple[str, dict[str, Any]]]:
        """(list name, call record) for every call, in the file's order."""
        if self._file is None:
            data = self._data or {}
            for part in CALL_LISTS:
                for call in data.get(part) or ():
                    yield part, call
            return
        try:
            self._file.seek(0)
            for kind, key, value in _JSONStream(self._file).events():
                if kind == "call":
                    yield key, value
        except (OSError, ValueError) as exc:
            raise PivotError(f"cannot read trace {self.path}: {exc}") from None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

    def __enter__(self) -> TraceScan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Unusual(Exception):
    """A trace.json the streaming reader leaves to :func:`load_trace`."""


def scan_trace(path: str | Path) -> TraceScan:
    """Read a ``trace.json`` (or the folder holding one) one field and one call at a time,
    checking it as :func:`load_trace` does (and failing with the same error), without holding
    its calls; close the result (or use it in a ``with``) when done."""
    p = Path(path)
    if p.is_dir():
        p = p / "trace.json"
    handle: IO[str] | None = None
    try:
        handle = p.open(encoding="utf-8", newline="")
        fields: dict[str, Any] = {}
        counts: dict[str, int] = {}
        for kind, key, value in _JSONStream(handle).events():
            if kind == "field":
                if key in counts:
                    raise _Unusual(key)
                fields[key] = value
            elif kind == "list":
                if key in counts or key in fields:
                    raise _Unusual(key)  # a repeated field: json.loads keeps the last one
                counts[key] = 0
            else:
                if _wrong_call(f"{key}[{counts[key]}]", value) is not None:
                    raise _Unusual(key)
                counts[key] += 1
        if fields.get("schema") != SCHEMA or _wrong_field(fields) is not None:
            raise _Unusual("schema")
    except (OSError, ValueError, _Unusual):
        if handle is not None:
            handle.close()
        data = load_trace(p)  # the error it gives, or an unusual but valid file read whole
        fields = {k: v for k, v in data.items() if k not in CALL_LISTS}
        counts = {k: len(data[k]) for k in CALL_LISTS if k in data}
        return TraceScan(p, fields, counts, data=data)
    return TraceScan(p, fields, counts, file=handle)


_SPACE = " \t\n\r"
_NUMBER_TEXT = "0123456789.eE+-"


class _JSONStream:
    """A JSON object read from a text file a piece at a time: its fields as
    ``("field", key, value)``, and for a call list ``("list", key, None)`` then
    ``("call", key, record)`` per element; ``ValueError`` (as ``json.loads`` would raise one)
    on text that is not one JSON object."""

    def __init__(self, file: IO[str]) -> None:
        self._file = file
        self._buf = ""
        self._pos = 0
        self._eof = False
        self._decoder = json.JSONDecoder()

    def _more(self, size: int = 1 << 16) -> bool:
        if self._eof:
            return False
        chunk = self._file.read(size)
        if not chunk:
            self._eof = True
            return False
        self._buf = self._buf[self._pos :] + chunk
        self._pos = 0
        return True

    def _peek(self) -> str:
        """The next character that is not white space ('' at the end), not consumed."""
        while True:
            buf, pos = self._buf, self._pos
            while pos < len(buf) and buf[pos] in _SPACE:
                pos += 1
            self._pos = pos
            if pos < len(buf):
                return buf[pos]
            if not self._more():
                return ""

    def _take(self, *expected: str) -> str:
        found = self._peek()
        if found not in expected or not found:
            where = "the end" if not found else repr(found)
            raise ValueError(f"expecting {' or '.join(map(repr, expected))}, found {where}")
        self._pos += 1
        return found

    def _value(self) -> Any:
        self._peek()
        size = 1 << 16
        while True:
            try:
                value, end = self._decoder.raw_decode(self._buf, self._pos)
            except json.JSONDecodeError:
                if not self._more(size):
                    raise
                size *= 2  # a long value: read ahead faster
                continue
            if (
                isinstance(value, int | float)
                and not self._buf[end:].strip(_NUMBER_TEXT)
                and self._more(size)
            ):
                continue  # a number may go on past the buffer ("12" of "12.5")
            self._pos = end
            return value

    def events(self) -> Iterator[tuple[str, str, Any]]:
        self._take("{")
        if self._peek() == "}":
            self._pos += 1
        else:
            while True:
                key = self._value()
                if not isinstance(key, str):
                    raise ValueError("expecting a property name")
                self._take(":")
                if key in CALL_LISTS and self._peek() == "[":
                    self._pos += 1
                    yield "list", key, None
                    if self._peek() == "]":
                        self._pos += 1
                    else:
                        while True:
                            yield "call", key, self._value()
                            if self._take(",", "]") == "]":
                                break
                else:
                    yield "field", key, self._value()
                if self._take(",", "}") == "}":
                    break
        if self._peek():
            raise ValueError("extra data after the trace")
