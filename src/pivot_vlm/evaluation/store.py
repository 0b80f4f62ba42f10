"""The results of an evaluation in one SQLite file, written as each example completes.

A row per example × configuration × seed, committed at once (WAL journal), so a crash or
``kill -9`` loses at most the examples in flight and ``--resume`` repeats none that finished.
A row's status is ``ok`` (scored), ``bad`` (the example cannot be used: an unreadable image,
ground truth outside the image; the reason is the prediction's ``error``) or ``error`` (the
model never answered: every call failed, a network outage, a bad key). ``bad`` and ``error``
rows are never scored and run again on resume; a model that answered but said nothing
usable is a finished miss.

Everything read back is checked (the file may have been edited by hand): a value of the
wrong type is a ``ConfigError`` naming the file and the row, never a crash further on.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from pivot_vlm.errors import ConfigError, PivotError
from pivot_vlm.evaluation.settings import EvalSettings
from pivot_vlm.validation import is_number

SCHEMA = "pivot-vlm/eval/v1"
STATUSES = ("ok", "bad", "error")

_TABLES = """
CREATE TABLE IF NOT EXISTS run (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS configs (
    key TEXT PRIMARY KEY, position INTEGER NOT NULL, settings TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS results (
    example TEXT NOT NULL,
    config TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL,
    category TEXT,
    metrics TEXT NOT NULL,
    prediction TEXT NOT NULL,
    finished REAL NOT NULL,
    PRIMARY KEY (example, config, seed)
);
"""


class ResultStore:
    """An evaluation's SQLite file; one writer (the process running the evaluation)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_TABLES)
        except (sqlite3.Error, OSError) as exc:
            raise ConfigError(f"cannot open the results store {self.path}: {exc}") from None
        try:
            schema = self.get_meta("schema")
            if schema is not None and schema != SCHEMA:
                raise ConfigError(f"{self.path} is a {schema} store; this version reads {SCHEMA}")
        except ConfigError:
            self._db.close()
            raise
        if schema is None:
            self.set_meta("schema", SCHEMA)

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _query(self, sql: str, args: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
        """The rows of a read, a damaged file or table a ConfigError naming the store."""
        try:
            yield from self._db.execute(sql, args)
        except sqlite3.Error as exc:
            raise ConfigError(f"cannot read the results store {self.path}: {exc}") from None

    def _bad(self, where: str, what: str) -> ConfigError:
        return ConfigError(f"{self.path}: {where}: {what} (was the file edited by hand?)")

    # run metadata -------------------------------------------------------------------------
    def get_meta(self, key: str) -> Any:
        """A run value (None if unset); the known ones (see :data:`META_TYPES`) are checked."""
        rows = list(self._query("SELECT value FROM run WHERE key = ?", (key,)))
        if not rows:
            return None
        value = _json(rows[0][0])
        if value is _NOT_JSON:
            raise self._bad(f"run value {key!r}", f"{_shown(rows[0][0])} is not JSON")
        check = META_TYPES.get(key)
        if value is not None and check is not None and not check(value):
            raise self._bad(f"run value {key!r}", f"{_shown(value)} is not {_META_WHAT[key]}")
        return value

    def set_meta(self, key: str, value: Any) -> None:
        self._db.execute(
            "INSERT OR REPLACE INTO run (key, value) VALUES (?, ?)", (key, json.dumps(value))
        )

    # configurations -----------------------------------------------------------------------
    def add_configs(self, configs: Sequence[EvalSettings]) -> None:
        """Record the grid's configurations (new ones after those already there)."""
        start = self._db.execute("SELECT COALESCE(MAX(position), -1) + 1 FROM configs").fetchone()
        for i, c in enumerate(configs):
            self._db.execute(
                "INSERT OR IGNORE INTO configs (key, position, settings) VALUES (?, ?, ?)",
                (c.key, start[0] + i, json.dumps(c.to_dict(), sort_keys=True)),
            )

    def configs(self) -> list[tuple[str, dict[str, Any]]]:
        """(key, settings) of every configuration, in grid order."""
        out = []
        for key, text in self._query("SELECT key, settings FROM configs ORDER BY position"):
            where = f"configuration {_shown(key)}"
            settings = _json(text)
            if not isinstance(key, str) or not key:
                raise self._bad(where, "its key is not a string")
            if not isinstance(settings, dict):
                raise self._bad(where, f"settings {_shown(text)} is not a JSON object")
            for name, value in settings.items():
                kind = _SETTING_TYPES.get(name)
                if kind is None:
                    raise self._bad(where, f"settings has an unknown field {_shown(name)}")
                if isinstance(value, bool) or not isinstance(value, kind):
                    raise self._bad(
                        where, f"settings field {name!r} is {_shown(value)}, not {kind.__name__}"
                    )
            out.append((key, settings))
        return out

    # results ------------------------------------------------------------------------------
    def done(self) -> set[tuple[str, str, int]]:
        """Finished (example, config, seed) triples: what a resumed run skips."""
        q = "SELECT example, config, seed FROM results WHERE status = 'ok'"
        out = set()
        for e, c, s in self._query(q):
            if not (isinstance(e, str) and isinstance(c, str) and _is_int(s)):
                raise self._bad(f"row ({_shown(e)}, {_shown(c)}, {_shown(s)})", "wrong types")
            out.add((e, c, int(s)))
        return out

    def count(self, status: str | None = None) -> int:
        if status is None:
            return int(next(self._query("SELECT COUNT(*) FROM results"))[0])
        q = "SELECT COUNT(*) FROM results WHERE status = ?"
        return int(next(self._query(q, (status,)))[0])

    def put(
        self,
        example: str,
        config: str,
        seed: int,
        *,
        status: str,
        category: str | None,
        metrics: Mapping[str, float | None],
        prediction: Mapping[str, Any],
    ) -> None:
        """Write one result now (replacing an earlier ``bad`` or ``error`` row for the same
        triple)."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
        try:
            self._db.execute(
                "INSERT OR REPLACE INTO results VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    example,
                    config,
                    int(seed),
                    status,
                    category,
                    json.dumps(dict(metrics)),
                    json.dumps(dict(prediction)),
                    time.time(),
                ),
            )
        except sqlite3.Error as exc:
            raise PivotError(f"cannot write to the results store {self.path}: {exc}") from None

    def rows(self, config: str | None = None) -> Iterator[dict[str, Any]]:
        """Results one at a time (a cursor, not a list: 10 000 rows stay out of memory), each
        checked: a value of the wrong type is a ConfigError naming the file and the row."""
        q = (
            "SELECT rowid, example, config, seed, status, category, metrics, prediction "
            "FROM results"
        )
        args: tuple[Any, ...] = ()
        if config is not None:
            q += " WHERE config = ?"
            args = (config,)
        for values in self._query(q + " ORDER BY rowid", args):
            yield self._row(*values)

    def _row(self, rowid: Any, e: Any, c: Any, s: Any, st: Any, cat: Any, m: Any, p: Any) -> dict:
        where = f"results row {rowid}"
        if not isinstance(e, str) or not e:
            raise self._bad(where, f"example {_shown(e)} is not a string")
        where = f"results row {rowid} (example {e!r})"
        if not isinstance(c, str):
            raise self._bad(where, f"config {_shown(c)} is not a string")
        if not _is_int(s):
            raise self._bad(where, f"seed {_shown(s)} is not an integer")
        if st not in STATUSES:
            raise self._bad(where, f"status {_shown(st)} is not one of {', '.join(STATUSES)}")
        if cat is not None and not isinstance(cat, str):
            raise self._bad(where, f"category {_shown(cat)} is not a string")
        metrics = _json(m)
        if not isinstance(metrics, dict):
            raise self._bad(where, f"metrics {_shown(m)} is not a JSON object")
        for name, value in metrics.items():
            if value is not None and not is_number(value):
                raise self._bad(where, f"metric {name!r} is {_shown(value)}, not a number")
        prediction = _json(p)
        if not isinstance(prediction, dict):
            raise self._bad(where, f"prediction {_shown(p)} is not a JSON object")
        problem = _prediction_problem(prediction)
        if problem:
            raise self._bad(where, f"prediction {problem}")
        return {
            "example": e,
            "config": c,
            "seed": int(s),
            "status": st,
            "category": cat,
            "metrics": metrics,
            "prediction": prediction,
        }


_NOT_JSON = object()

META_TYPES: dict[str, Any] = {
    "schema": lambda v: isinstance(v, str),
    "dataset": lambda v: isinstance(v, str),
    "kind": lambda v: isinstance(v, str),
    "vlm": lambda v: (
        isinstance(v, dict)
        and isinstance(v.get("spec"), str | None)
        and isinstance(v.get("simulated"), bool | None)
    ),
    "seeds": lambda v: isinstance(v, list) and all(_is_int(s) for s in v),
}
"""The run values an evaluation writes, and what each must be when read back."""

_META_WHAT = {
    "schema": "a string",
    "dataset": "a string",
    "kind": "a string",
    "vlm": 'an object {"spec": ..., "simulated": ...}',
    "seeds": "a list of integers",
}

_SETTING_TYPES: dict[str, type] = {
    f.name: int if f.type in ("int", int) else str for f in fields(EvalSettings)
}


def _json(text: Any) -> Any:
    if not isinstance(text, str | bytes):
        return _NOT_JSON
    try:
        return json.loads(text)
    except (ValueError, RecursionError):  # JSONDecodeError, bad UTF-8 in bytes
        return _NOT_JSON


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _shown(value: Any) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."


def _prediction_problem(pred: dict[str, Any]) -> str | None:
    """What is wrong with the prediction fields the summary reads (None if nothing)."""
    calls = pred.get("calls")
    if calls is not None and not (_is_int(calls) and calls >= 0):
        return f"calls {_shown(calls)} is not a count"
    error = pred.get("error")
    if error is not None and not isinstance(error, str):
        return f"error {_shown(error)} is not a string"
    usage = pred.get("usage")
    if usage is None:
        return None
    if not isinstance(usage, dict):
        return f"usage {_shown(usage)} is not a JSON object"
    for name in ("input_tokens", "output_tokens"):
        n = usage.get(name)
        if n is not None and not (_is_int(n) and n >= 0):
            return f"usage {name} {_shown(n)} is not a count"
    cost = usage.get("cost_usd")
    if cost is not None and not is_number(cost):
        return f"usage cost_usd {_shown(cost)} is not a number"
    return None
