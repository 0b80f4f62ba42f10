"""The native JSONL manifest: one example per line, read lazily, written from any examples.

A row (see ``docs/datasets.md``)::

    {"id": "cup-1", "image": "images/kitchen.jpg", "instruction": "Point at the red cup.",
     "box": [120, 80, 210, 190], "category": "kitchen", "meta": {"source": "mine"}}

``image`` and ``mask`` paths are relative to the manifest's folder, as are those of the
optional ``context`` list (earlier views from other places, sent before ``image``, the current
view). Exactly one of ``point`` [x, y], ``box`` [x0, y0, x1, y1] (pixels, x1 > x0,
y1 > y0), ``mask`` (a PNG whose non-zero pixels are the target) or ``action`` (a reference
action in the space ``meta`` names, e.g. an arrow's [dx, dy]) is required. Blank lines and
lines starting with ``#`` are skipped. The file is UTF-8 (a byte-order mark and CRLF line ends
are accepted). Every error is one line naming ``file:line``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from PIL import Image

from pivot_vlm.datasets.example import (
    ActionTarget,
    BoxTarget,
    Example,
    InvalidTarget,
    MaskTarget,
    PointTarget,
    Target,
)
from pivot_vlm.datasets.files import decoded_lines, json_line
from pivot_vlm.errors import ConfigError, PivotError
from pivot_vlm.validation import is_number

__all__ = ["read_manifest", "write_manifest"]

_TARGETS = ("point", "box", "mask", "action")
_FIELDS = frozenset({"id", "image", "instruction", "category", "meta", "context", *_TARGETS})


def read_manifest(path: str | os.PathLike[str], *, check_files: bool = True) -> Iterator[Example]:
    """Yield the manifest's examples one line at a time; images are not opened.

    ``check_files`` verifies that each image (and mask) file exists, so a bad path fails at
    its line rather than mid-run. Raises ``ConfigError`` (``file:line: ...``) for a line that
    is not UTF-8, bad JSON, a missing or unknown field, zero or two targets, a malformed
    target, a duplicate id or a missing file; ``PivotError`` when the manifest itself cannot
    be read.
    """
    manifest = Path(path)
    base = manifest.parent
    seen: set[str] = set()
    try:
        fp = manifest.open("rb")
    except OSError as exc:
        raise PivotError(f"cannot read manifest {manifest}: {exc.strerror or exc}") from None
    with fp:
        for lineno, line in decoded_lines(fp, manifest):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            where = f"{manifest}:{lineno}"
            example = _parse_row(text, where, base, check_files)
            if example.id in seen:
                raise ConfigError(f"{where}: duplicate id {example.id!r}")
            seen.add(example.id)
            yield example


def _parse_row(text: str, where: str, base: Path, check_files: bool) -> Example:
    row = json_line(text, where)
    if not isinstance(row, dict):
        raise ConfigError(f"{where}: a row must be a JSON object, got {type(row).__name__}")
    unknown = sorted(set(row) - _FIELDS)
    if unknown:
        raise ConfigError(
            f"{where}: unknown field(s) {', '.join(unknown)}; "
            f"allowed: {', '.join(sorted(_FIELDS))} (put extras under 'meta')"
        )
    for name in ("id", "image", "instruction"):
        if name not in row:
            raise ConfigError(f"{where}: missing field {name!r}")
    ex_id = row["id"]
    if isinstance(ex_id, int) and not isinstance(ex_id, bool):
        ex_id = str(ex_id)
    if not isinstance(ex_id, str) or not ex_id:
        raise ConfigError(f"{where}: 'id' must be a non-empty string or an integer")
    instruction = row["instruction"]
    if not isinstance(instruction, str) or not instruction.strip():
        raise ConfigError(f"{where}: 'instruction' must be a non-empty string")
    category = row.get("category")
    if category is not None and not isinstance(category, str):
        raise ConfigError(f"{where}: 'category' must be a string or null")
    meta = row.get("meta", {})
    if not isinstance(meta, dict):
        raise ConfigError(f"{where}: 'meta' must be a JSON object")
    image = _file(row["image"], "image", where, base, check_files)
    target = _target(row, where, base, check_files)
    context = row.get("context", [])
    if not isinstance(context, list):
        raise ConfigError(f"{where}: 'context' must be a list of image paths")
    views = [_file(c, "context image", where, base, check_files) for c in context]
    return Example(ex_id, instruction, target, image, category, meta, views)


def _target(row: dict[str, Any], where: str, base: Path, check_files: bool) -> Target:
    given = [k for k in _TARGETS if k in row]
    if len(given) != 1:
        found = f"got {', '.join(given)}" if given else "got none"
        raise ConfigError(
            f"{where}: exactly one target of point, box, mask or action is needed, {found}"
        )
    kind = given[0]
    value = row[kind]
    if kind == "mask":
        return MaskTarget(_file(value, "mask", where, base, check_files))
    if kind == "action":
        if not isinstance(value, list) or not value or not all(is_number(v) for v in value):
            raise ConfigError(f"{where}: 'action' must be a list of finite numbers, got {value!r}")
        return ActionTarget(tuple(value))
    n = 2 if kind == "point" else 4
    if not isinstance(value, list) or len(value) != n or not all(is_number(v) for v in value):
        shape = "[x, y]" if kind == "point" else "[x0, y0, x1, y1]"
        raise ConfigError(f"{where}: {kind!r} must be {shape} (finite numbers), got {value!r}")
    if kind == "point":
        return PointTarget(*value)
    x0, y0, x1, y1 = value
    if not (x1 > x0 and y1 > y0):
        raise ConfigError(f"{where}: 'box' must have x1 > x0 and y1 > y0, got {value!r}")
    return BoxTarget(x0, y0, x1, y1)


def _file(value: Any, name: str, where: str, base: Path, check_files: bool) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: {name!r} must be a path string relative to the manifest")
    path = Path(value) if Path(value).is_absolute() else base / value
    if check_files and not path.is_file():
        raise ConfigError(f"{where}: {name} file not found: {path}")
    return str(path)


def write_manifest(
    path: str | os.PathLike[str], examples: Iterable[Example], *, media_dir: str = "media"
) -> int:
    """Write ``examples`` as a manifest at ``path``; returns how many rows were written.

    Images and masks given as paths are referenced relative to the manifest (not copied);
    ones held as bytes or loaders are saved as PNG files under ``media_dir`` beside it, so
    any dataset (generated ones included) can be frozen into the native format. A mask is
    written as 0/255, so its ``threshold`` is already applied.
    """
    manifest = Path(path)
    base = manifest.parent
    count = 0
    with manifest.open("w", encoding="utf-8") as fp:
        for ex in examples:
            if isinstance(ex.target, InvalidTarget):
                raise ConfigError(f"example {ex.id} cannot be written: {ex.target.reason}")
            row: dict[str, Any] = {
                "id": ex.id,
                "image": _image_entry(ex, base, media_dir),
                "instruction": ex.instruction,
            }
            t = ex.target
            if isinstance(t, PointTarget):
                row["point"] = [t.x, t.y]
            elif isinstance(t, BoxTarget):
                row["box"] = [t.x0, t.y0, t.x1, t.y1]
            elif isinstance(t, ActionTarget):
                row["action"] = list(t.action)
            else:
                row["mask"] = _mask_entry(ex, t, base, media_dir)
            if ex.category is not None:
                row["category"] = ex.category
            if ex.context:
                row["context"] = _context_entries(ex, base, media_dir)
            if ex.meta:
                row["meta"] = dict(ex.meta)
            fp.write(json.dumps(row, ensure_ascii=False, default=str) + "\n")
            count += 1
    return count


def _relative(path: str | os.PathLike[str], base: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()


def _media_path(base: Path, media_dir: str, ex_id: str, suffix: str) -> tuple[Path, str]:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in ex_id)[:80]
    digest = hashlib.sha1(ex_id.encode()).hexdigest()[:8]  # keeps sanitised names unique
    rel = f"{media_dir}/{safe}-{digest}{suffix}.png"
    out = base / rel
    out.parent.mkdir(parents=True, exist_ok=True)
    return out, rel


def _image_entry(ex: Example, base: Path, media_dir: str) -> str:
    if isinstance(ex.image, str | os.PathLike):
        return _relative(ex.image, base)
    out, rel = _media_path(base, media_dir, ex.id, "")
    ex.load_image().save(out)
    return rel


def _context_entries(ex: Example, base: Path, media_dir: str) -> list[str]:
    if all(isinstance(c, str | os.PathLike) for c in ex.context):
        return [_relative(c, base) for c in ex.context]  # type: ignore[arg-type]
    out = []
    for i, (source, image) in enumerate(zip(ex.context, ex.load_context(), strict=True)):
        if isinstance(source, str | os.PathLike):
            out.append(_relative(source, base))
            continue
        path, rel = _media_path(base, media_dir, ex.id, f".context{i}")
        image.save(path)
        out.append(rel)
    return out


def _mask_entry(ex: Example, t: MaskTarget, base: Path, media_dir: str) -> str:
    if isinstance(t.source, str | os.PathLike) and t.threshold == 0:
        return _relative(t.source, base)
    out, rel = _media_path(base, media_dir, ex.id, ".mask")
    Image.fromarray(t.load().astype("uint8") * 255).save(out)
    return rel
