"""Zoom: queries after the first show the crop around the distribution, upscaled to the
working size; candidates, answers and the trace stay in pixels of the image as given."""

from __future__ import annotations

import asyncio
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from fakes.cli import cli, one_line_error
from pivot_vlm import Arrow2D, ConfigError, PivotConfig, PointJudge, SimVLM, run
from pivot_vlm.engine.presets import preset_config
from pivot_vlm.marks import Mark
from pivot_vlm.prompting.zoom import View, zoom_view
from pivot_vlm.vlm.base import Completion, ImagePart, Message, TextPart
from pivot_vlm.vlm.simulated import SimProfile

W, H = 960, 640
TARGET = (700.0, 180.0)


class Recording:
    """A VLM that passes every request to ``inner`` and keeps the image each one marked."""

    simulated = True

    def __init__(self, inner: SimVLM) -> None:
        self.inner, self.name, self.parts = inner, inner.name, []

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        self.parts.extend(p for m in messages for p in m.images if p.marks)
        return await self.inner.complete(messages, **options)


def scene() -> np.ndarray:
    rng = np.random.default_rng(1)
    return rng.integers(60, 200, (H, W, 3), np.uint8)


def test_the_crop_keeps_the_working_aspect_and_its_smallest_size() -> None:
    v = zoom_view((700, 180), (5, 5), (W, H), (480, 320), 0.25)
    assert v is not None
    x0, y0, x1, y1 = v.box
    assert x1 - x0 == pytest.approx(0.25 * W) and y1 - y0 == pytest.approx(0.25 * H)
    assert (x0 + x1) / 2 == pytest.approx(700) and (y0 + y1) / 2 == pytest.approx(180)
    assert v.scale == pytest.approx(480 / 240)
    wide = zoom_view((700, 180), (60, 5), (W, H), (480, 320), 0.25)  # ±3σ = ±180 px in x
    assert wide is not None and wide.box[2] - wide.box[0] == pytest.approx(360)
    tall = zoom_view((500, 300), (5, 60), (W, H), (480, 320), 0.25)  # y decides, aspect kept
    assert tall is not None and tall.box[3] - tall.box[1] == pytest.approx(360)
    assert tall.box[2] - tall.box[0] == pytest.approx(540)
    edge = zoom_view((5, 630), (5, 5), (W, H), (480, 320), 0.25)  # moved inside the image
    assert edge is not None and edge.box[0] == 0 and edge.box[3] == H
    assert zoom_view((480, 320), (200, 200), (W, H), (480, 320), 0.25) is None  # whole image


def test_marks_are_placed_on_the_crop() -> None:
    v = View((100.0, 50.0, 340.0, 210.0), (480, 320))
    (m,) = v.place([Mark(3, (220.0, 130.0), 7.0, origin=(100.0, 50.0))])
    assert m.center == pytest.approx((240.0, 160.0)) and m.radius == pytest.approx(14.0)
    assert m.origin == pytest.approx((0.0, 0.0)) and m.label == 3


def zoomed_run(**cfg: Any) -> tuple[Any, Recording]:
    vlm = Recording(SimVLM(PointJudge(*TARGET), "oracle-perfect"))
    settings = {"iterations": 4, "parallel": 1, "zoom": 0.25, "max_side": 480, **cfg}
    return run(scene(), "the spot", vlm, config=PivotConfig(**settings)), vlm  # type: ignore[arg-type]


def test_zoom_maps_answers_back_to_the_image_as_given() -> None:
    result, vlm = zoomed_run()
    calls = result.trace.iterations
    assert calls[0].view is None and vlm.parts[0].view is None  # the first shows everything
    for record, part in zip(calls[1:], vlm.parts[1:], strict=True):
        assert record.view is not None and part.view == record.view
        assert part.source_size == (W, H)
        x0, y0, x1, y1 = record.view
        assert x1 - x0 >= 0.25 * W - 1e-6
        sent = Image.open(io.BytesIO(record.image))
        assert sent.size == (480, 320) == (part.width, part.height)  # the working size
        centers = np.array([m.center for m in record.marks])  # pixels of the image as given
        assert np.all((centers[:, 0] > x0) & (centers[:, 0] < x1))
        assert np.all((centers[:, 1] > y0) & (centers[:, 1] < y1))
        # drawn at the working radius: smaller in the image as given
        r_work = calls[0].marks[0].radius * 0.5  # max_side 480 of 960: scale 0.5
        assert record.marks[0].radius * part.scale == pytest.approx(r_work)
        assert record.marks[0].radius < calls[0].marks[0].radius
        # the oracle picked the marks nearest the target, as drawn: the labels map back
        near = np.argsort(np.hypot(*(centers - TARGET).T))[: len(record.selected)]
        assert set(record.selected) == {record.marks[i].label for i in near}
    assert np.hypot(*(np.array(result.pixel) - TARGET)) < 3.0
    report_call = result.trace.to_dict()["iterations"][1]
    assert report_call["view"] == [float(v) for v in calls[1].view]


def test_zoom_off_by_default_and_in_the_paper_preset() -> None:
    assert PivotConfig().zoom is None and preset_config("paper").zoom is None
    assert preset_config("paper", zoom=0.3).zoom == 0.3
    result, vlm = zoomed_run(zoom=None)
    assert all(r.view is None for r in result.trace.iterations)
    assert all(p.view is None and p.source_size is None for p in vlm.parts)


def test_zoom_needs_image_pixels_and_a_fraction() -> None:
    with pytest.raises(ConfigError, match="zoom needs a space whose actions are image pixels"):
        run(
            scene(),
            "x",
            SimVLM(PointJudge(*TARGET)),
            Arrow2D.from_image(W, H),
            PivotConfig(zoom=0.25),
        )
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="zoom must be in"):
            PivotConfig(zoom=bad)


def part(marks: list[Mark], view: tuple[float, ...] | None, i: int = 0) -> list[Message]:
    w = 240 if view else W  # a quarter of the width, shown at the same working size
    image = ImagePart(
        b"img%d" % i, "image/png", 480, 320, 480 / w, tuple(marks),
        view=view, source_size=(W, H) if view else None,  # type: ignore[arg-type]
    )  # fmt: skip
    return [Message("user", (TextPart(f"Choose 1 label. ({i})"), image))]


def pick(vlm: SimVLM, messages: list[Message]) -> int:
    text = asyncio.run(vlm.complete(messages)).text
    return int(json.loads(text)["points"][0])


def test_the_simulator_keeps_its_bias_in_pixels_of_the_image_as_given() -> None:
    vlm = SimVLM(PointJudge(*TARGET), SimProfile("b", bias=0.05))
    believed = np.array(TARGET) + vlm.bias_px(W)
    grid = [
        (TARGET[0] + dx, TARGET[1] + dy) for dx in range(-110, 111, 4) for dy in range(-70, 71, 4)
    ]
    marks = [Mark(i + 1, c, 1.0) for i, c in enumerate(grid)]
    view = (TARGET[0] - 120, TARGET[1] - 80, TARGET[0] + 120, TARGET[1] + 80)
    nearest = 1 + int(np.argmin(np.hypot(*(np.array(grid) - believed).T)))
    assert pick(vlm, part(marks, None)) == nearest
    assert pick(vlm, part(marks, view)) == nearest  # zoomed in: the same point believed


def test_the_simulator_perceives_a_zoomed_view_with_less_noise() -> None:
    vlm = SimVLM(PointJudge(*TARGET), SimProfile("n", noise=0.08))
    grid = np.array([(x, y) for x in range(580, 821, 3) for y in range(100, 261, 3)], float)
    marks = [Mark(i + 1, (float(x), float(y)), 1.0) for i, (x, y) in enumerate(grid)]
    view = (580.0, 100.0, 820.0, 260.0)

    def spread(v: tuple[float, ...] | None) -> float:
        picked = [grid[pick(vlm, part(marks, v, i)) - 1] for i in range(150)]
        return float(np.mean(np.hypot(*(np.array(picked) - TARGET).T)))

    whole, zoomed = spread(None), spread(view)
    # noise 0.08 of the width shown: 76.8 px on the whole image, 19.2 px on a quarter of it
    # (the whole image's picks are clipped to the grid, so the ratio reads below 4)
    assert zoomed < 0.45 * whole and zoomed == pytest.approx(0.08 * 240 * 1.25, rel=0.25)


def test_the_simulator_cannot_see_a_target_outside_the_crop() -> None:
    vlm = SimVLM(PointJudge(*TARGET), "oracle-perfect")
    marks = [Mark(i + 1, (100.0 + 10 * i, 500.0), 2.0) for i in range(20)]
    view = (80.0, 440.0, 320.0, 600.0)  # far from the target
    picks = {pick(vlm, part(marks, view, i)) for i in range(30)}
    assert len(picks) > 5  # no longer always the mark nearest the target (label 20)
    assert pick(vlm, part(marks, None)) == 20


def test_zoom_flags(tmp_path: Path) -> None:
    img = tmp_path / "scene.png"
    Image.fromarray(scene()).save(img)
    out = tmp_path / "zoomed"
    done = cli(
        "run", str(img), "the spot", "--vlm", "sim:oracle-perfect", "--sim-target", "700,180",
        "--zoom", "-n", "3", "-e", "1", "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    trace = json.loads((out / "trace.json").read_text())
    assert trace["config"]["zoom"] == 0.25
    assert trace["iterations"][0]["view"] is None and trace["iterations"][1]["view"] is not None
    assert "zoom: x" in (out / "report.html").read_text()
    bad = cli("run", str(img), "x", "--vlm", "sim", "--sim-target", "5,5", "--zoom-min", "2")
    assert "--zoom-min must be a fraction in (0, 1]" in one_line_error(bad)
    arrow = cli(
        "run", str(img), "x", "--vlm", "sim", "--sim-target", "5,5", "--zoom", "--space", "arrow"
    )
    assert "zoom needs a space whose actions are image pixels" in one_line_error(arrow)
