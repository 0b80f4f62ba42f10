"""A server run's folder on disk (``DATA/runs/ID``), written as the run goes and read back.

Beside the CLI's files (``trace.json`` rewritten after every call, ``images/``,
``report.html``, which a finished run's folder gets when the report is first asked for: most
are never looked at, and rendering one costs more than the rest of the folder) a server run
keeps ``request.json`` (what was asked, without the image), ``status.json`` (what
``GET /v1/runs/{id}`` answers, written when the run is accepted and replaced atomically when it
ends; the trace shows its progress in between) and ``events.jsonl`` (one line per finished
call, then the final event). Every write here replaces a file whole or appends one line, so a
crash leaves each file as it was or as it became.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from pivot_vlm.errors import PivotError
from pivot_vlm.trace.records import load_trace, trace_text
from pivot_vlm.trace.report import render_report, write_report

STATUSES = ("queued", "running", "done", "failed", "cancelled", "interrupted")
FINISHED = frozenset({"done", "failed", "cancelled", "interrupted"})
RUN_ID = re.compile(r"^[A-Za-z0-9][\w-]{0,63}$")
INTERRUPTED = "interrupted: the server stopped while this run was unfinished"


def new_run_id(now: float | None = None) -> str:
    """A fresh run id that sorts by creation time: ``YYYYmmdd-HHMMSS-micros-random``."""
    t = time.time() if now is None else now
    micros = int((t % 1) * 1_000_000)
    return (
        f"{time.strftime('%Y%m%d-%H%M%S', time.localtime(t))}-{micros:06d}-{uuid.uuid4().hex[:6]}"
    )


def atomic_write(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` in one step (a reader sees the old file or the new)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_status(folder: Path, summary: dict[str, Any]) -> bool:
    """``status.json`` replaced by ``summary``; False if the disk refused it."""
    try:
        atomic_write(folder / "status.json", json.dumps(summary, separators=(",", ":")))
    except OSError:
        return False
    return True


class EventLog:
    """A running run's ``events.jsonl``, held open while it runs: each event one line,
    flushed as it comes; ``write`` says False once the disk has refused one."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "events.jsonl"
        self._file: Any = None
        self.ok = True

    def write(self, event: dict[str, Any]) -> bool:
        try:
            if self._file is None:
                self._file = self.path.open("a", encoding="utf-8")
            self._file.write(json.dumps(event, separators=(",", ":")) + "\n")
            self._file.flush()
        except OSError:
            self.ok = False
        return self.ok

    def close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None


def read_events(folder: Path) -> list[dict[str, Any]]:
    """The events recorded in ``folder`` (a torn last line, after a crash, is skipped)."""
    try:
        text = (folder / "events.jsonl").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return []
    events = []
    for line in text.splitlines():
        with contextlib.suppress(ValueError):
            event = json.loads(line)
            if isinstance(event, dict):
                events.append(event)
    return events


def read_status(folder: Path) -> dict[str, Any] | None:
    """``status.json`` of the run in ``folder``, or None if ``folder`` holds no server run."""
    try:
        status = json.loads((folder / "status.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(status, dict) or status.get("id") != folder.name:
        return None
    if status.get("status") not in STATUSES:
        status["status"] = "interrupted"
    return status


def run_ids(root: Path) -> list[str]:
    """The ids of the runs kept under ``root``, oldest first."""
    try:
        names = [e.name for e in os.scandir(root) if e.is_dir() and RUN_ID.match(e.name)]
    except OSError:
        return []
    return sorted(names)


def close_interrupted(folder: Path, status: dict[str, Any]) -> dict[str, Any]:
    """Mark the run in ``folder``, found unfinished after a restart, ``interrupted`` with what
    it had (calls, usage, wall time from its trace): its status, a final event, the trace's
    error and its report are written. Returns the new status."""
    try:
        trace: dict[str, Any] | None = load_trace(folder)
    except PivotError:  # none, or unreadable: the status says what it knew
        trace = None
    totals = {} if trace is None else {k: trace.get(k) for k in ("calls", "usage", "wall_s")}
    status = {**status, **{k: v for k, v in totals.items() if v is not None}}
    status["status"] = "interrupted"
    status["error"] = status.get("error") or INTERRUPTED
    planned = (status.get("progress") or {}).get("planned", 0)
    status["progress"] = {"calls": status.get("calls") or 0, "planned": planned}
    if trace is not None:
        with contextlib.suppress(PivotError, OSError, ValueError):
            if trace.get("error") is None:
                _set_error(folder, trace, "interrupted")
            else:
                write_report(folder)
    log = EventLog(folder)
    log.write({"type": "interrupted", **{k: v for k, v in status.items() if k != "status"}})
    log.close()
    write_status(folder, status)
    return status


def mark_trace(folder: Path, error: str) -> None:
    """Set the error of the trace in ``folder`` (e.g. ``cancelled`` where the library wrote
    ``interrupted``) and write its report again; nothing if there is no trace."""
    if not (folder / "trace.json").is_file():
        return
    with contextlib.suppress(PivotError, OSError, ValueError):
        _set_error(folder, load_trace(folder), error)


def _set_error(folder: Path, trace: dict[str, Any], error: str) -> None:
    trace["error"] = error
    atomic_write(folder / "trace.json", trace_text(trace))
    write_report(folder)


_report_lock = threading.Lock()  # two requests for a missing report write it once


def ensure_report(folder: Path) -> Path | None:
    """``report.html`` of the run in ``folder``, written from its trace if missing."""
    path = folder / "report.html"
    if path.is_file():
        return path
    with _report_lock:
        if path.is_file():
            return path
        if not (folder / "trace.json").is_file():
            return None
        try:
            return write_report(folder)
        except PivotError:
            return None


def live_report(folder: Path) -> str | None:
    """The report of a run still going, from its trace so far, rendered in memory (the
    folder's report.html is the run's own to write)."""
    try:
        return render_report(load_trace(folder), folder)
    except (PivotError, OSError):
        return None
