"""report.html's calls: each call's card (its image, the labels chosen, the reply, the prompt
and the candidates), a long run's one-line cards, and the iterations' rows, one per instance."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from pivot_vlm.trace.formatting import (
    as_list,
    as_map,
    as_text,
    esc,
    group_key,
    ordinal,
    seconds,
    sort_order,
    tokens,
    vec,
)
from pivot_vlm.trace.thumbnails import image_link, linked_thumbnail

__all__ = ["IterationRows", "call_cell", "cells_row"]


class IterationRows:
    """The iterations by instance, as they are read. In full, each instance's records; in
    compact mode only its last iteration's record (by index; the last read among equals)
    and the others' brief cards with their indexes, so a long run keeps a few hundred bytes
    per call (the cards it will write)."""

    def __init__(self, compact: bool, folder: Path) -> None:
        self.compact = compact
        self.folder = folder
        self.records: dict[Any, list[Mapping[str, Any]]] = {}
        self.last: dict[Any, Mapping[str, Any]] = {}
        # per instance: the brief cards' indexes and cards; a card read later than another
        # with the same index comes after it, so a stable sort by index orders them as before
        self.briefs: dict[Any, tuple[list[Any], list[str]]] = {}

    def add(self, r: Mapping[str, Any]) -> None:
        key = group_key(r.get("instance"))
        recs = self.records.setdefault(key, [])
        if not self.compact:
            recs.append(r)
            return
        indexes, cards = self.briefs.setdefault(key, ([], []))
        last = self.last.get(key)
        if last is not None and _order(r) < _order(last):
            indexes.append(r.get("index"))
            cards.append(_brief_cell(r))
            return
        if last is not None:  # a stable sort by index puts it before this one
            indexes.append(last.get("index"))
            cards.append(_brief_cell(last))
        self.last[key] = r

    def ensure(self, key: Any) -> None:
        self.records.setdefault(key, [])

    def row(self, key: Any) -> str | None:
        """The instance's row; None when it has no calls."""
        if self.compact:
            last = self.last.get(key)
            if last is None:
                return None
            indexes, cards = self.briefs.get(key, ([], []))
            ranked = sorted(range(len(cards)), key=lambda i: sort_order(group_key(indexes[i])))
            return cells_row([*(cards[i] for i in ranked), call_cell(last, self.folder)])
        recs = self.records[key]
        if not recs:
            return None
        return cells_row(call_cell(r, self.folder) for r in sorted(recs, key=_order))


def _order(r: Mapping[str, Any]) -> tuple[int, float, str]:
    return sort_order(group_key(r.get("index")))


def cells_row(cells: Iterable[str]) -> str:
    return '<div class="row">' + "".join(cells) + "</div>"


def call_cell(r: Mapping[str, Any], folder: Path) -> str:
    stage = {"init": "direct guess"}.get(str(r.get("stage")), "aggregation")
    who = stage if r.get("instance") is None else f"iteration {ordinal(r.get('index'))}"
    selected = as_list(r.get("selected"))
    marks = [m for m in as_list(r.get("marks")) if isinstance(m, Mapping)]
    badges = []
    if r.get("error"):
        badges.append('<span class="badge bad">call failed</span>')
    if r.get("kept_distribution"):
        badges.append('<span class="badge warn">no valid answer · distribution kept</span>')
    elif r.get("instance") is not None:
        badges.append('<span class="badge ok">distribution refit</span>')
    shortfall = r.get("shortfall")
    if isinstance(shortfall, int) and not isinstance(shortfall, bool) and shortfall > 0:
        badges.append(
            f'<span class="badge warn" title="{shortfall} candidate(s) could not be placed '
            f'without crowding">{len(marks)} of {len(marks) + shortfall} marks fit</span>'
        )
    out = [
        '<div class="cell card">',
        f"<div><strong>{esc(who)}</strong> "
        f'<span class="muted small">· {len(marks)} marks · {esc(seconds(r.get("latency_s")))}'
        f"{tokens(r.get('usage'))}</span></div>",
        linked_thumbnail(folder, r.get("image"), f"{who} annotated image"),
        "<div>selected: "
        + (
            "".join(
                f'<span class="chip sel" title="rank {i}">{esc(s)}</span>'
                for i, s in enumerate(selected, 1)
            )
            or '<span class="muted">none</span>'
        )
        + "</div>",
    ]
    parsed = as_list(r.get("parsed"))
    if parsed != selected:
        why = (
            f" (the labels the reply named, in its order; the best {len(selected)} were kept "
            "as selected, as many as the prompt asked for)"
        )
        out.append(
            '<div class="small muted">parsed: '
            + ("".join(f'<span class="chip">{esc(p)}</span>' for p in parsed) or "none")
            + esc(why)
            + "</div>"
        )
    view = as_list(r.get("view"))
    if len(view) == 4:
        badges.append(
            '<span class="badge" title="the image shows this part of the input, upscaled; '
            'marks and actions are in pixels of the input">'
            f"zoom: x {esc(_px(view[0]))}–{esc(_px(view[2]))}, "
            f"y {esc(_px(view[1]))}–{esc(_px(view[3]))}</span>"
        )
    if badges:
        out.append(f"<div>{' '.join(badges)}</div>")
    if r.get("error"):
        out.append(f'<div class="err small">error:</div><pre class="err">{esc(r["error"])}</pre>')
    response = r.get("response")
    out.append('<div class="small muted">response:</div>')
    out.append(
        '<pre class="muted">(no response)</pre>'
        if response is None
        else f"<pre>{esc(response)}</pre>"
    )
    dist = as_map(r.get("distribution"))
    if dist:
        out.append(
            f'<div class="small muted">next: mean {vec(dist.get("mean"))} · '
            f"std {vec(dist.get('std'))}</div>"
        )
    out.append(f"<details><summary>prompt</summary><pre>{esc(r.get('prompt'))}</pre></details>")
    if marks:
        out.append(_marks_table(marks, as_list(r.get("actions")), selected))
    sha = r.get("request_sha256")
    if sha:
        out.append(
            f'<div class="small muted" title="{esc(sha)}">request {esc(str(sha)[:12])}</div>'
        )
    out.append("</div>")
    return "\n".join(out)


def _px(value: Any) -> str:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    return f"{value:.0f}" if number else "?"


def _brief_cell(r: Mapping[str, Any]) -> str:
    """A call of a long run in one line: which iteration, what was chosen, a link to its image."""
    selected = "".join(
        f'<span class="chip sel">{esc(s)}</span>' for s in as_list(r.get("selected"))
    )
    image = as_text(r.get("image"))
    link = image_link(image) if image else ""
    failed = ' <span class="badge bad">call failed</span>' if r.get("error") else ""
    chosen = selected or '<span class="muted">none</span>'
    number = esc(ordinal(r.get("index")))
    return (
        f'<div class="cell card brief"><strong>iteration {number}</strong> '
        f"{chosen}{failed} {link}</div>"
    )


def _marks_table(marks: list[Mapping[str, Any]], actions: list[Any], selected: list[Any]) -> str:
    rank = {group_key(s): i for i, s in enumerate(selected, 1)}
    lines = [
        f"<details><summary>candidates ({len(marks)})</summary>",
        '<table class="marks"><tr><th>label</th><th>action</th><th>pixel</th><th>rank</th></tr>',
    ]
    for i, m in enumerate(marks):
        label = m.get("label")
        pos = rank.get(group_key(label))
        act = vec(actions[i]) if i < len(actions) else ""
        row = '<tr class="sel">' if pos else "<tr>"
        lines.append(
            f"{row}<td>{esc(label)}</td><td>{act}</td>"
            f"<td>{vec(m.get('center'))}</td><td>{pos or ''}</td></tr>"
        )
    lines.append("</table></details>")
    return "".join(lines)
