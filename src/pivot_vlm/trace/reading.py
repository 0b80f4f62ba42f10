"""Reading a trace.json: :func:`load_trace` gives the whole file as a dict; :func:`scan_trace`
reads it one field and one call at a time (the report), checked the same way."""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from pivot_vlm.errors import PivotError
from pivot_vlm.trace.schema import CALL_LISTS, SCHEMA, wrong_call, wrong_field

__all__ = ["TraceScan", "load_trace", "scan_trace"]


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
    wrong = wrong_field(data)
    if wrong is not None:
        raise PivotError(f"{p} is not a valid pivot-vlm trace: {wrong}")
    return data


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
                if wrong_call(f"{key}[{counts[key]}]", value) is not None:
                    raise _Unusual(key)
                counts[key] += 1
        if fields.get("schema") != SCHEMA or wrong_field(fields) is not None:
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
