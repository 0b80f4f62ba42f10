"""A trace's call lists on disk: records pickled into an unnamed temporary file in the trace
folder as they come and read back when asked, so a long run's memory does not grow with its
calls (:class:`CallList`), and several lists read as one (:class:`CallChain`)."""

from __future__ import annotations

import operator
import pickle
import tempfile
import threading
import weakref
from array import array
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any, overload

from pivot_vlm.errors import PivotError
from pivot_vlm.trace.call import CallRecord, call_text

__all__ = ["CallChain", "CallList", "CallSequence", "Spool", "write_error"]


class Spool:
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
            raise write_error(folder, exc) from None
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
                raise write_error(self.folder, exc) from None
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
_open_spools: list[weakref.ref[Spool]] = []
_open_lock = threading.Lock()


def _count_open(spool: Spool) -> None:
    with _open_lock:
        _open_spools[:] = [s for s in _open_spools if (t := s()) is not None and not t.closed]
        _open_spools.append(weakref.ref(spool))
        victims = [s() for s in _open_spools[: max(0, len(_open_spools) - _OPEN_SPOOLS)]]
        del _open_spools[: len(victims)]
    for victim in victims:
        if victim is not None:
            victim.retire()


def write_error(folder: Path, exc: OSError) -> PivotError:
    """The error for a trace folder that cannot be written."""
    return PivotError(f"cannot write the trace to {folder}: {exc.strerror or exc}")


class CallSequence(Sequence[CallRecord]):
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
        if not isinstance(other, list | CallSequence):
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


class CallList(CallSequence):
    """A trace's list of calls (``Trace.iterations``, …) while it writes into a folder: each
    record appended is pickled into the trace's spool file and unpickled when read (a new
    object each time), so memory holds two numbers per call. With ``keep_json`` (a live
    trace), each record is also kept as compact trace.json text, so a live rewrite copies
    bytes rather than encoding every call again."""

    def __init__(self, spool: Spool, *, live: bool = False) -> None:
        self._spool = spool
        spool.lists.append(weakref.ref(self))
        self._where = array("q")  # (offset, size) per record in the spool
        self._held: dict[int, CallRecord] = {}  # records kept in memory, by position
        self._json: Spool | None = None
        self._json_at = array("q")  # (offset, size) per record's kept text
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
            self._keep(record)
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
                self._json_at = array("q")
        elif not self._json_on:
            self._json_on = True
            for record in self:
                self._keep(record)

    def _keep(self, record: CallRecord) -> None:
        """Keep ``record``'s JSON text; if that fails, keep none (all kept again, in order,
        when next asked for), so no text is ever taken for another record's."""
        try:
            self._put_json(record)
        except BaseException:
            self.keep_json(False)
            raise

    def _put_json(self, record: CallRecord) -> None:
        if self._json is None:
            self._json = Spool(self._spool.folder, counted=False)
        text = call_text(record)
        comma = b", " if self._json.size else b""
        at = self._json.put(comma + text)
        self._json_at.extend((at + len(comma), len(text)))

    def texts(self) -> Iterator[bytes]:
        """Each record's compact trace.json text (``json.dumps(record.to_dict())``), one at a
        time: its kept text where there is one, else encoded from the record."""
        kept = self._json if self._json_on and len(self._json_at) == len(self._where) else None
        for j in range(len(self)):
            if kept is not None:
                yield kept.get(self._json_at[2 * j], self._json_at[2 * j + 1])
            else:
                yield call_text(self._at(j))

    def write_compact(self, out: IO[bytes]) -> None:
        """The records as trace.json's compact form writes them, comma-separated."""
        self.keep_json()
        if self._json is not None:
            self._json.copy_to(out)


class CallChain(CallSequence):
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
