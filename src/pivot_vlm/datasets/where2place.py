"""Where2Place (RoboPoint's free-space benchmark): 100 cluttered scenes, a region mask each.

Layout of ``wentao-yuan/where2place`` on the Hugging Face hub (and RoboPoint's
``datasets/where2place``)::

    point_questions.jsonl   {"question_id": ..., "image": "00.jpg", "text": ..., "category": ...}
    images/00.jpg ...
    masks/00.jpg ...        binary masks as JPEG, white = the desired free space

RoboPoint's ``summarize_vqa.py`` reads the mask of question ``idx`` (0-based line number) as
``masks/{idx:02d}.jpg``; other loaders use ``masks/{image}``. Both name the same file when
images are ``00.jpg`` … ``99.jpg``; this loader tries ``masks/{image}``, then the line-number
name, then the same stems as ``.png``. The masks are JPEG, so a pixel counts as target above
grey level 127 (RoboPoint averages ``mask / 255`` instead, a soft score).

``text`` ends with RoboPoint's answer-format request ("Your answer should be formatted as a
list of tuples ..."); the instruction is the text before it (the full text stays in
``meta["text"]``). ``category`` is copied as given (the benchmark distinguishes seen from
unseen relation types; the exact values are not documented, so they pass through).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pivot_vlm.datasets.example import Example, MaskTarget
from pivot_vlm.datasets.files import decoded_lines, json_line
from pivot_vlm.errors import ConfigError

__all__ = ["MASK_THRESHOLD", "instruction_from_text", "load_where2place"]

MASK_THRESHOLD = 127
_FORMAT_SUFFIX = " Your answer should"


def instruction_from_text(text: str) -> str:
    """The task part of a RoboPoint question, without its answer-format request."""
    head = text.split(_FORMAT_SUFFIX, 1)[0].strip()
    return head or text.strip()


def load_where2place(
    root: str | os.PathLike[str], *, questions: str = "point_questions.jsonl"
) -> Iterator[Example]:
    """Examples from a Where2Place folder; image and mask paths are checked, not opened."""
    base = Path(root)
    qfile = base / questions
    if not qfile.is_file():
        raise ConfigError(f"Where2Place questions not found: {qfile}")
    return _examples(base, qfile)


def _examples(base: Path, qfile: Path) -> Iterator[Example]:
    try:
        fp = qfile.open("rb")
    except OSError as exc:
        raise ConfigError(f"cannot read {qfile}: {exc.strerror or exc}") from None
    with fp:
        idx = -1
        for lineno, line in decoded_lines(fp, qfile):
            if not line.strip():
                continue
            idx += 1
            where = f"{qfile}:{lineno}"
            yield _example(json_line(line, where), idx, base, where)


def _example(row: Any, idx: int, base: Path, where: str) -> Example:
    if not isinstance(row, dict):
        raise ConfigError(f"{where}: a question must be a JSON object")
    for name in ("question_id", "image", "text"):
        if name not in row:
            raise ConfigError(f"{where}: missing field {name!r}")
    image = base / "images" / str(row["image"])
    if not image.is_file():
        raise ConfigError(f"{where}: image file not found: {image}")
    mask = _find_mask(base, str(row["image"]), idx)
    if mask is None:
        raise ConfigError(
            f"{where}: no mask for {row['image']} in {base / 'masks'} "
            f"(tried {row['image']} and {idx:02d}.jpg)"
        )
    text = str(row["text"])
    category = row.get("category")
    return Example(
        str(row["question_id"]),
        instruction_from_text(text),
        MaskTarget(str(mask), threshold=MASK_THRESHOLD),
        str(image),
        None if category is None else str(category),
        {"text": text, "index": idx, "image_file": row["image"], "mask_file": mask.name},
    )


def _find_mask(base: Path, image: str, idx: int) -> Path | None:
    masks = base / "masks"
    stem = Path(image).stem
    for name in (image, f"{idx:02d}.jpg", f"{stem}.png", f"{idx:02d}.png"):
        p = masks / name
        if p.is_file():
            return p
    return None
