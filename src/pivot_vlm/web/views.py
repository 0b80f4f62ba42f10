"""What the demo shows, as plain values (no Gradio here, so it is tested without a browser):
the truth set by clicking, the images drawn (the truth, the chosen marks, the answer), the
answer's text and every error as one sentence.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from PIL import Image, ImageDraw
from pydantic import ValidationError

from pivot_vlm.errors import PivotError, one_line
from pivot_vlm.prompting.render import draw_truth, mark_radius, render_marks
from pivot_vlm.server.errors import APIError
from pivot_vlm.spaces import ActionSpace

Truth = dict[str, list[float]]

CHOSEN = (20, 200, 90)
"""The ring drawn around the labels the VLM chose, and the answer's fill."""

# Refusals worded for the page (the API's wording names JSON fields)
_FRIENDLY = {
    "no_truth": "The simulated VLM answers from a ground truth: click on the image to set one "
    "(once for a point, twice for a box).",
    "empty_instruction": "Type an instruction: say what the VLM should find or do.",
    "no_vlm": "Choose a VLM.",
}


def sentence(exc: BaseException) -> str:
    """``exc`` as one sentence for the page: never a traceback, never more than one line."""
    if isinstance(exc, APIError):
        text = _FRIENDLY.get(exc.code, exc.message)
    elif isinstance(exc, ValidationError):
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        text = f"{where}: {first.get('msg', 'invalid')}" if where else "the settings are invalid"
    elif isinstance(exc, PivotError):
        text = one_line(exc)
    else:
        text = f"something went wrong on the server ({type(exc).__name__}); its log says more"
    return as_sentence(text)


def as_sentence(text: str, limit: int = 400) -> str:
    """``text`` on one line, capitalised, ending with a full stop, at most ``limit`` chars."""
    text = " ".join(str(text).split()) or "Something went wrong"
    if len(text) > limit:
        text = text[: limit - 1].rstrip() + "…"
    text = text[0].upper() + text[1:]
    return text if text.endswith((".", "!", "?", "…")) else text + "."


# -- the truth, set by clicking -------------------------------------------------------------


def click(truth: Truth | None, xy: Sequence[float], size: tuple[int, int]) -> Truth:
    """The truth after a click at ``xy``: the first click sets a point, the second makes the
    box with the first as its opposite corner, a third starts again with a point."""
    w, h = size
    x = min(max(float(xy[0]), 0.0), float(w))
    y = min(max(float(xy[1]), 0.0), float(h))
    if truth and "point" in truth:
        px, py = truth["point"]
        x0, x1 = sorted((px, x))
        y0, y1 = sorted((py, y))
        if x1 - x0 >= 2 and y1 - y0 >= 2:  # a box needs some area; else move the point
            return {"box": [x0, y0, x1, y1]}
    return {"point": [x, y]}


def truth_text(truth: Truth | None) -> str:
    """The truth as the page states it."""
    if not truth:
        return (
            "**Truth:** none. Click on the image to set one: once for a point, "
            "twice for a box (opposite corners)."
        )
    if "box" in truth:
        x0, y0, x1, y1 = truth["box"]
        return f"**Truth:** box ({x0:.0f}, {y0:.0f}) – ({x1:.0f}, {y1:.0f}). A click starts again."
    x, y = truth["point"]
    return f"**Truth:** point ({x:.0f}, {y:.0f}). Click again for a box, with this as a corner."


def with_truth(image: Image.Image, truth: Truth | None) -> Image.Image:
    """A copy of ``image`` with ``truth`` outlined in yellow (the report's colour)."""
    return draw_truth(image.convert("RGB"), truth)  # convert gives a new image


# -- the iterations -------------------------------------------------------------------------


def mark_chosen(
    image: Image.Image,
    marks: Sequence[Mapping[str, Any]],
    selected: Sequence[int],
    scale: float = 1.0,
) -> Image.Image:
    """``image`` (an annotated call image) with a green ring around each chosen label.

    ``marks`` are the trace's marks (pixels of the image as given), ``scale`` the trace's
    ``image_scale`` (the annotated image's pixels per pixel of the image as given)."""
    out = image.convert("RGB")
    draw = ImageDraw.Draw(out)
    chosen = set(selected)
    for mark in marks:
        if mark.get("label") not in chosen:
            continue
        cx, cy = (float(v) * scale for v in mark["center"])
        r = float(mark["radius"]) * scale
        width = max(3, round(r * 0.3))
        ring = r + width
        draw.ellipse((cx - ring, cy - ring, cx + ring, cy + ring), outline=CHOSEN, width=width)
    return out


def caption(event: Mapping[str, Any]) -> str:
    """A call's caption in its instance's gallery: the iteration and what was chosen."""
    head = f"iteration {int(event.get('iteration', 0)) + 1}"
    if event.get("error"):
        return f"{head}: the call failed: {event['error']}"[:200]
    chosen = event.get("selected") or []
    if not chosen:
        return f"{head}: no usable choice (the distribution is kept)"
    return f"{head}: chose {', '.join(str(v) for v in chosen)}"


# -- the answer -----------------------------------------------------------------------------


def answer_image(
    image: Image.Image, space: ActionSpace, action: Sequence[float], truth: Truth | None
) -> Image.Image:
    """``image`` with the truth (yellow) and the answer (a green mark, an arrow in an arrow
    space) drawn where the space draws it."""
    w, h = image.size
    mark = space.to_marks(np.asarray([action], float), [0], mark_radius(w, h))[0]
    return render_marks(with_truth(image, truth), [replace(mark, color=CHOSEN)])


def answer_text(
    summary: Mapping[str, Any],
    *,
    simulated: bool,
    links: bool,
) -> str:
    """The run's outcome in Markdown: the answer's pixel, hit or miss and the distance when a
    truth is known, calls and cost, and (``links``) the report and trace in the API."""
    status = summary.get("status")
    lines = []
    who = f"`{summary.get('vlm')}`"
    if simulated:
        who = f"the **SIMULATED** VLM {who} (not a model: it answers from the truth you set)"
    answer = summary.get("answer")
    if status == "done" and answer:
        x, y = answer["pixel"]
        lines.append(f"### Answer: pixel ({x:.1f}, {y:.1f})")
        error = summary.get("error_px")
        if error is not None and math.isfinite(float(error)):
            hit = summary.get("hit")
            verdict = {True: "**HIT**", False: "**MISS**"}.get(hit, "A point truth: no hit or miss")
            lines.append(
                f"{verdict} · {float(error):.1f} px from the truth's centre "
                f"({float(summary.get('error_w') or 0.0):.3f} of the image width)"
            )
        else:
            lines.append("No truth was set, so there is no hit or miss.")
    else:
        lines.append(f"### Run {status}")
        if summary.get("error"):
            lines.append(as_sentence(str(summary["error"])))
    usage = summary.get("usage") or {}
    cost = usage.get("cost_usd")
    calls = int(summary.get("calls") or 0)
    money = "cost unknown" if cost is None else f"${float(cost):.4f}"
    wall = summary.get("wall_s")
    took = "" if wall is None else f" · {float(wall):.1f} s"
    lines.append(f"{calls} call{'s' if calls != 1 else ''} · {money}{took} · by {who}")
    run_id = summary.get("id")
    if links and run_id:
        lines.append(
            f"[report](/v1/runs/{run_id}/report) · [trace](/v1/runs/{run_id}/trace) · "
            f"run `{run_id}`"
        )
    elif run_id:
        lines.append(
            f"Run `{run_id}`: download its report and trace below (the API's "
            "`/v1/runs/…` links need the bearer token)."
        )
    return "\n\n".join(lines)


def progress_text(status: str, calls: int, planned: int, vlm: str, simulated: bool) -> str:
    """One line while a run goes: its status and calls so far."""
    who = f"SIMULATED VLM `{vlm}`" if simulated else f"`{vlm}`"
    if status == "queued":
        return f"Queued: waiting for a free slot ({who})."
    return f"Running: {calls} of {planned} calls answered by {who}."
