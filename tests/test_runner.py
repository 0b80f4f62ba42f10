"""The loop end to end with the simulator and scripted VLMs: answers, concurrency, budget, trace."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from pivot_vlm import (
    Arrow2D,
    Completion,
    ConfigError,
    ImageError,
    Message,
    NoAnswerError,
    PivotConfig,
    PivotError,
    PointJudge,
    ReplayVLM,
    ScriptedVLM,
    SimVLM,
    VLMRateLimitError,
    arun,
    run,
)
from pivot_vlm.engine.optimizer import OptimizerConfig
from pivot_vlm.parsing.selection import parse_selection

TARGET = (200.0, 90.0)


def sim(profile: str = "perfect", **kw: Any) -> SimVLM:
    return SimVLM(PointJudge(*TARGET), profile, **kw)


def test_perfect_sim_converges_on_the_target(photo: Path) -> None:
    result = run(photo, "Point at the target.", sim(), config=PivotConfig(iterations=4, seed=1))
    assert np.hypot(*(np.array(result.pixel) - TARGET)) < 0.03 * 320
    assert result.calls == 12 and len(result.instances) == 3


def test_answer_is_an_action_the_vlm_chose(photo: Path) -> None:
    config = PivotConfig(parallel=1, seed=2, answer="best")  # the paper's; the default is "mean"
    result = run(photo, "Point at the target.", sim("default"), config=config)
    chosen = [
        r.actions[r.marks.index(next(m for m in r.marks if m.label == r.selected[0]))]
        for r in result.trace.iterations
        if r.selected
    ]
    assert any(np.allclose(result.action, c) for c in chosen)
    assert np.allclose(result.action, chosen[-1])
    assert result.pixel == (result.action[0], result.action[1])  # drawn where it is


def test_fit_aggregate_is_the_mean_of_instance_answers(photo: Path) -> None:
    result = run(photo, "Point at the target.", sim("default"), config=PivotConfig(seed=3))
    answers = np.stack([r.action for r in result.instances])
    assert np.allclose(result.action, answers.mean(axis=0))


def test_same_seed_same_run(photo: Path) -> None:
    cfg = PivotConfig(seed=11)
    a = run(photo, "Point at the target.", sim("weak"), config=cfg)
    b = run(photo, "Point at the target.", sim("weak"), config=cfg)
    c = run(photo, "Point at the target.", sim("weak"), config=PivotConfig(seed=12))
    assert np.array_equal(a.action, b.action)
    assert [r.response for r in a.trace.iterations] == [r.response for r in b.trace.iterations]
    assert not np.array_equal(a.action, c.action)


class Tracking:
    """A VLM that records how many of its calls are in flight at once."""

    name, simulated = "tracking", True

    def __init__(self) -> None:
        self.in_flight = self.most = 0

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        self.in_flight += 1
        self.most = max(self.most, self.in_flight)
        await asyncio.sleep(0.01)
        self.in_flight -= 1
        return Completion('{"points": [1]}')


def test_parallel_instances_run_concurrently(photo: Path) -> None:
    vlm = Tracking()
    run(photo, "x", vlm, config=PivotConfig(parallel=3, iterations=2))
    assert vlm.most == 3


def test_vlm_aggregation_asks_once_more_and_takes_its_pick(photo: Path) -> None:
    def script(messages: Sequence[Message], i: int) -> str:
        return '{"points": [2]}' if i == 6 else '{"points": [1, 2]}'

    vlm = ScriptedVLM(script)
    result = run(photo, "x", vlm, config=PivotConfig(parallel=3, iterations=2, aggregate="vlm"))
    assert result.calls == 7 and len(result.trace.aggregation_calls) == 1
    agg = result.trace.aggregation_calls[0]
    assert [m.label for m in agg.marks] == [1, 2, 3] and agg.selected == (2,)
    assert np.allclose(result.action, result.instances[1].action)


def test_vlm_aggregation_falls_back_to_fit_when_the_pick_is_unusable(photo: Path) -> None:
    vlm = ScriptedVLM(lambda m, i: "no idea" if i == 6 else '{"points": [1]}')
    result = run(photo, "x", vlm, config=PivotConfig(parallel=3, iterations=2, aggregate="vlm"))
    assert np.allclose(result.action, np.mean([r.action for r in result.instances], axis=0))


def test_early_stop_once_converged(photo: Path) -> None:
    cfg = PivotConfig(iterations=10, parallel=1, early_stop=0.08, top_k=1)
    result = run(photo, "x", sim(), config=cfg)
    (inst,) = result.instances
    assert inst.stop == "converged" and inst.iterations < 10 and result.calls == inst.iterations


def test_max_calls_is_a_hard_budget(photo: Path) -> None:
    result = run(photo, "x", sim(), config=PivotConfig(iterations=5, parallel=3, max_calls=7))
    assert result.calls == 7
    assert "max_calls" in {r.stop for r in result.instances}
    assert sum(r.iterations for r in result.instances) == 7
    agg = run(
        photo,
        "x",
        sim(),
        config=PivotConfig(iterations=5, parallel=3, max_calls=7, aggregate="vlm"),
    )
    assert agg.calls == 7 and len(agg.trace.aggregation_calls) == 1


def test_bad_answers_and_errors_are_recorded_not_fatal(photo: Path) -> None:
    answers = ["I am not sure", VLMRateLimitError("429 too many requests"), '{"points": [4]}']
    result = run(photo, "x", ScriptedVLM(answers), config=PivotConfig(parallel=1, iterations=3))
    first, second, third = result.trace.iterations
    assert first.kept and first.selected == () and first.response == "I am not sure"
    assert second.kept and second.error == "429 too many requests" and second.response is None
    assert third.selected == (4,) and not third.kept
    assert np.allclose(result.action, third.actions[3])


def test_no_usable_answer_fails_but_keeps_the_trace(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(NoAnswerError, match="no usable selection in 6 calls"):
        run(
            photo,
            "x",
            ScriptedVLM(lambda m, i: "nothing"),
            config=PivotConfig(parallel=2, iterations=3),
            out_dir=out,
        )
    trace = json.loads((out / "trace.json").read_text())
    assert trace["answer"] is None and "no usable selection" in trace["error"]
    assert len(trace["iterations"]) == 6 and (out / "report.html").exists()


def test_worst_first_prompts_are_reversed(photo: Path) -> None:
    vlm = ScriptedVLM(["Arrow: [7, 2, 5]"])
    cfg = PivotConfig(iterations=1, parallel=1, prompt="manipulation_online_direct")
    space = Arrow2D.from_image(320, 240, "bottom")
    result = run(photo, "reach the cup", vlm, space, cfg)
    assert result.trace.iterations[0].selected == (5, 2, 7)


def test_trace_folder(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "t"
    result = run(
        photo,
        "Point at the target.",
        sim("default"),
        config=PivotConfig(parallel=2, iterations=2),
        out_dir=out,
    )
    assert result.trace_path == out / "trace.json" and result.report_path == out / "report.html"
    trace = json.loads(result.trace_path.read_text())
    assert trace["answer"]["pixel"] == pytest.approx(list(result.pixel))
    assert (
        trace["calls"] == 4
        and trace["wall_s"] > 0
        and trace["vlm"] == {"name": "sim:default", "simulated": True}
    )
    assert {(it["instance"], it["index"]) for it in trace["iterations"]} == {
        (0, 0),
        (0, 1),
        (1, 0),
        (1, 1),
    }
    for it in trace["iterations"]:
        assert (out / it["image"]).is_file()
        assert {"label", "center", "radius"} <= set(it["marks"][0])
        assert "the target" in it["prompt"].lower() or "Point at the target." in it["prompt"]
        assert (
            it["selected"] == parse_selection(it["response"], [m["label"] for m in it["marks"]])[:3]
            or it["kept_distribution"]
        )
    assert "SIMULATED" in (out / "report.html").read_text()


def test_replay_reproduces_a_run(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    cfg = PivotConfig(seed=5)
    first = run(photo, "Point at the target.", sim("weak"), config=cfg, out_dir=out)
    again = run(photo, "Point at the target.", ReplayVLM.from_trace(out), config=cfg)
    assert np.array_equal(first.action, again.action)
    with pytest.raises(NoAnswerError, match="no recorded response"):
        run(photo, "Point at the target.", ReplayVLM.from_trace(out), config=PivotConfig(seed=6))


def test_downscaled_image_keeps_marks_in_original_pixels(photo: Path) -> None:
    seen: list[Message] = []

    def script(messages: Sequence[Message], i: int) -> str:
        seen.extend(messages)
        return '{"points": [1]}'

    result = run(
        photo,
        "x",
        ScriptedVLM(script),
        config=PivotConfig(parallel=1, iterations=1, max_side=160, image_format="jpeg"),
    )
    (img,) = seen[-1].images
    assert (img.width, img.height, img.mime) == (
        160,
        120,
        "image/jpeg",
    ) and img.scale == pytest.approx(0.5)
    assert img.marks == result.trace.iterations[0].marks
    assert np.allclose(result.pixel, result.trace.iterations[0].marks[0].center)


def test_bad_parameters_fail_before_any_call(photo: Path) -> None:
    vlm = ScriptedVLM([])
    with pytest.raises(ConfigError, match="top_k must be at most the number of samples"):
        PivotConfig(top_k=11, optimizer=OptimizerConfig(samples=10))
    with pytest.raises(ConfigError, match="iterations"):
        PivotConfig(iterations=0)
    with pytest.raises(ConfigError, match="aggregate"):
        PivotConfig(aggregate="vote")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="prompt|template"):
        PivotConfig(prompt="nope")
    with pytest.raises(ConfigError, match="instruction is empty"):
        run(photo, "   ", vlm)
    with pytest.raises(ImageError):
        run(photo.parent / "missing.png", "x", vlm)
    assert vlm.requests == []


async def test_arun_is_awaitable(photo: Path) -> None:
    result = await arun(photo, "x", sim(), config=PivotConfig(iterations=1, parallel=2))
    assert result.calls == 2


def test_large_images_are_downscaled_once_and_answers_stay_in_original_pixels(
    tmp_path: Path,
) -> None:
    big = np.random.default_rng(0).integers(0, 255, (1500, 2400, 3), dtype=np.uint8)
    seen: list[Message] = []

    def script(messages: Sequence[Message], i: int) -> str:
        seen.extend(messages)
        return '{"points": [1]}'

    out = tmp_path / "big"
    cfg = PivotConfig(parallel=1, iterations=1, max_side=600)
    result = run(big, "x", ScriptedVLM(script), config=cfg, out_dir=out)
    (img,) = seen[-1].images
    assert (img.width, img.height) == (600, 375) and img.scale == pytest.approx(0.25)
    mark = result.trace.iterations[0].marks[0]
    assert mark.radius == pytest.approx(0.022 * 1500)  # sized for the image as given
    assert np.allclose(result.pixel, mark.center)
    trace = json.loads((out / "trace.json").read_text())
    assert trace["image_scale"] == pytest.approx(0.25) and trace["image_size"] == [2400, 1500]
    from PIL import Image

    assert Image.open(out / trace["iterations"][0]["image"]).size == (600, 375)


def test_unwritable_out_dir_fails_before_any_call(photo: Path, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    vlm = ScriptedVLM([])
    with pytest.raises(ConfigError, match="cannot write the trace folder"):
        run(photo, "x", vlm, out_dir=tmp_path / "file" / "sub")
    assert vlm.requests == []


def test_top_k_shrinks_to_the_marks_that_fit(tmp_path: Path) -> None:
    small = np.full((60, 60, 3), 90, np.uint8)
    cfg = PivotConfig(parallel=1, iterations=2, optimizer=OptimizerConfig(samples=20), top_k=10)
    result = run(small, "x", sim(), config=cfg)
    first = result.trace.iterations[0]
    assert first.shortfall > 0 and len(first.marks) + first.shortfall == 20
    assert len(first.selected) == len(first.marks) < 10


def test_run_inside_an_event_loop_says_to_await_arun(photo: Path) -> None:
    async def inside() -> None:
        with pytest.raises(PivotError, match="await arun"):
            run(photo, "x", sim())

    asyncio.run(inside())


def test_reused_folder_keeps_no_stale_images(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    run(photo, "x", sim(), config=PivotConfig(parallel=2, iterations=3), out_dir=out)
    run(photo, "x", sim(), config=PivotConfig(parallel=1, iterations=1), out_dir=out)
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == ["answer.png", "input.png", "instance0_iter0.jpg"]  # the JPEG as sent


def test_the_input_image_is_the_given_png_itself_or_what_the_run_saw(
    photo: Path, tmp_path: Path
) -> None:
    cfg = PivotConfig(parallel=1, iterations=1)
    run(photo, "x", sim(), config=cfg, out_dir=tmp_path / "plain")
    assert (tmp_path / "plain" / "images" / "input.png").read_bytes() == photo.read_bytes()
    rgba = tmp_path / "rgba.png"
    Image.open(photo).convert("RGBA").save(rgba)
    small = replace(cfg, max_side=100)
    for name, source, config in (("rgba", rgba, cfg), ("downscaled", photo, small)):
        result = run(source, "x", sim(), config=config, out_dir=tmp_path / name)
        written = Image.open(tmp_path / name / "images" / "input.png")
        assert written.mode == "RGB" and written.tobytes() == result.trace.source.tobytes(), name
    assert Image.open(tmp_path / "downscaled" / "images" / "input.png").size == (100, 75)


def test_the_answer_image_outlines_a_recorded_box(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "gt"
    run(photo, "x", sim(), config=PivotConfig(parallel=1, iterations=1), out_dir=out,
        ground_truth={"box": [40, 50, 120, 100]})  # fmt: skip
    img = np.asarray(Image.open(out / "images" / "answer.png").convert("RGB"))
    assert tuple(img[50, 80]) == (255, 215, 0) and tuple(img[75, 40]) == (255, 215, 0)
