"""The trace.json format's version and shape: its schema name, its call lists (in the file's
order), and the field types that readers (the report, replays, evaluations) rely on, checked
by :func:`wrong_field` and :func:`wrong_call`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["CALL_LISTS", "SCHEMA", "wrong_call", "wrong_field"]

SCHEMA = "pivot-vlm/trace/v1"
CALL_LISTS = ("iterations", "aggregation_calls", "init_calls")  # in trace.json's order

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


def wrong_field(data: Mapping[str, Any]) -> str | None:
    """The first field whose type a reader could not use, said in words; None if all fit.
    A missing field is left to the reader (the report shows what is there)."""
    for name, types in _TRACE_FIELDS.items():
        if name in data and (why := _wrong_value(name, data[name], types)) is not None:
            return why
    for part in ("init_calls", "iterations", "aggregation_calls"):
        for i, call in enumerate(data.get(part, ())):
            if (why := wrong_call(f"{part}[{i}]", call)) is not None:
                return why
    return None


def _wrong_value(where: str, value: Any, types: tuple[type, ...]) -> str | None:
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
        return f"{where} must be {names}, got {type(value).__name__}"
    return None


def wrong_call(where: str, call: Any) -> str | None:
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
