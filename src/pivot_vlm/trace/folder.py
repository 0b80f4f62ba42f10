"""A run's folder on disk: owned by one process, checked writable before any call, then the
trace and its report."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

from pivot_vlm.errors import ConfigError
from pivot_vlm.trace.records import Trace
from pivot_vlm.trace.report import write_report
from pivot_vlm.trace.schema import SCHEMA


def check_writable(folder: Path) -> None:
    """Fail before any call if the trace could not be written, or would overwrite a
    ``trace.json`` that pivot-vlm did not write."""
    existing = folder / "trace.json"
    if existing.is_file() and not _is_trace(existing):
        raise ConfigError(
            f"{folder} holds a trace.json that pivot-vlm did not write; give another folder"
        )
    try:
        probe_writable(folder)
    except OSError as exc:
        raise ConfigError(
            f"cannot write the trace folder {folder}: {exc.strerror or exc}"
        ) from None


def probe_writable(folder: Path) -> None:
    """Create ``folder`` if needed and write (then remove) a file in it; OSError if not."""
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / ".pivot-write-test"
    probe.write_bytes(b"")
    probe.unlink()


def _is_trace(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return f'"schema": "{SCHEMA}"'.encode() in head


def write_run(trace: Trace, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``trace`` (trace.json and images/) and its report.html; their paths."""
    trace_path = trace.write(out_dir)
    return trace_path, write_report(trace_path.parent)


LOCK_NAME = ".pivot-lock"


@contextmanager
def hold_folder(folder: Path, flag: str = "--out", what: str = "trace folder") -> Iterator[Path]:
    """Own ``folder`` (created if needed) while inside: an exclusive lock on its
    ``.pivot-lock`` that the operating system drops when the process ends, however it ends.
    Another process asking for the same folder gets a ConfigError naming the holder's PID at
    once, and the holder's files are untouched."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / LOCK_NAME, "a+", encoding="ascii")  # noqa: SIM115
    except OSError as exc:
        raise ConfigError(f"cannot write the {what} {folder}: {exc.strerror or exc}") from None
    try:
        try:
            _lock(handle)
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            raise ConfigError(
                f"{flag} {folder} is in use by another pivot-vlm process (PID {holder}); "
                "wait for it to finish or give another folder"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield folder
    finally:
        handle.close()  # releases the lock


def _lock(handle: IO[str]) -> None:
    """Take the exclusive lock without waiting; OSError if another process holds it."""
    if fcntl is not None:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    else:  # Windows
        import msvcrt

        handle.seek(0)
        msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)
