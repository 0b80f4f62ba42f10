"""Reading a dataset's text files: UTF-8, a byte-order mark at the start accepted, CRLF line
ends accepted, and a byte that is not UTF-8 a one-line ``ConfigError`` naming the file and
line (never a ``UnicodeDecodeError``)."""

from __future__ import annotations

import codecs
import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from pivot_vlm.errors import ConfigError

__all__ = ["decoded_lines", "json_line", "read_json"]


def decoded_lines(fp: IO[bytes], name: str | Path) -> Iterator[tuple[int, str]]:
    """(line number, text without its line end) for each line of a binary file: a BOM
    before the first line is dropped; ``\\r\\n`` and ``\\n`` end lines."""
    for lineno, raw in enumerate(fp, 1):
        if lineno == 1 and raw.startswith(codecs.BOM_UTF8):
            raw = raw[len(codecs.BOM_UTF8) :]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f"{name}:{lineno}: not valid UTF-8 (byte 0x{raw[exc.start]:02x} at column "
                f"{exc.start + 1}); save the file as UTF-8"
            ) from None
        yield lineno, text.rstrip("\r\n")


def json_line(text: str, where: str) -> Any:
    """One JSON Lines row; bad JSON is a ConfigError naming ``where`` (``file:line``) and
    the column."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{where}: bad JSON ({exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise ConfigError(f"{where}: bad JSON (nested too deeply)") from None


def read_json(path: Path) -> Any:
    """A whole JSON file (UTF-8, a BOM accepted); ``ConfigError`` naming the file (and line)
    when it cannot be read, is not UTF-8 or is not JSON."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from None
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8) :]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"{path}: not valid UTF-8 (line {line}, byte 0x{data[exc.start]:02x} at offset "
            f"{exc.start}); save the file as UTF-8"
        ) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: bad JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise ConfigError(f"{path}: bad JSON (nested too deeply)") from None
