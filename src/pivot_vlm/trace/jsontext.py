"""``json.dumps(value, indent=1)``, faster: the standard library encodes indented JSON in pure
Python, one generator step per token; this joins strings (its C parts encode each string).

The text is exactly what ``json.dumps(value, indent=1)`` gives; anything unusual (a key that
is not a string, a float that is not finite, a type ``json`` does not know) is handed to
``json.dumps`` itself for that value, so its output and errors stay the standard's."""

from __future__ import annotations

import json
from json.encoder import encode_basestring_ascii
from typing import Any

__all__ = ["dumps_indented"]

_INF = float("inf")
_float_repr = float.__repr__
_int_repr = int.__repr__


def dumps_indented(value: Any, pad: str = "\n") -> str:
    """``json.dumps(value, indent=1)`` with every line after the first starting ``pad``
    (``"\\n"`` plus the spaces of the depth ``value`` sits at)."""
    if isinstance(value, str):
        return encode_basestring_ascii(value)  # type: ignore[no-any-return]
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, int):
        return _int_repr(value)
    if isinstance(value, float):
        if value != value or value in (_INF, -_INF):
            return _standard(value, pad)
        return _float_repr(value)
    if isinstance(value, dict):
        if not value:
            return "{}"
        inner = pad + " "
        parts = []
        for key, item in value.items():
            if not isinstance(key, str):
                return _standard(value, pad)
            parts.append(encode_basestring_ascii(key) + ": " + dumps_indented(item, inner))
        return "{" + inner + ("," + inner).join(parts) + pad + "}"
    if isinstance(value, list | tuple):
        if not value:
            return "[]"
        inner = pad + " "
        items = [dumps_indented(v, inner) for v in value]
        return "[" + inner + ("," + inner).join(items) + pad + "]"
    return _standard(value, pad)


def _standard(value: Any, pad: str) -> str:
    return json.dumps(value, indent=1).replace("\n", pad)
