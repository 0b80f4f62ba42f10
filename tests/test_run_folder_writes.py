"""A run's folder as it is written: the same trace as in memory, the calls in the order they
came back (each image on disk when ``on_call`` hears of it), ``report=False`` (the server's
runs), and cancellation mid-run."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pivot_vlm import PivotConfig, PointJudge, SimVLM, arun
from pivot_vlm.trace.records import CallRecord
from pivot_vlm.trace.report import write_report

TARGET = (120.0, 70.0)


def photo() -> Image.Image:
    rng = np.random.default_rng(3)
    return Image.fromarray(rng.integers(0, 255, (160, 240, 3)).astype(np.uint8))


def cfg(**kw: Any) -> PivotConfig:
    return PivotConfig(**{"iterations": 3, "parallel": 3, "seed": 5, **kw})


def test_a_folder_run_gives_the_answer_and_records_of_a_run_without_one(tmp_path: Path) -> None:
    async def both() -> tuple[Any, Any]:
        vlm = SimVLM(PointJudge(*TARGET), "default", seed=1)
        bare = await arun(photo(), "the cup", vlm, config=cfg())
        kept = await arun(
            photo(), "the cup", vlm, config=cfg(), out_dir=tmp_path / "run", live_trace=True
        )
        return bare, kept

    bare, kept = asyncio.run(both())
    assert kept.pixel == bare.pixel
    trace = json.loads((tmp_path / "run" / "trace.json").read_text())
    on_disk = [(r["instance"], r["index"], r["request_sha256"]) for r in trace["iterations"]]
    in_memory = [(r.instance, r.index, r.request_sha256) for r in bare.trace.iterations]
    assert sorted(on_disk) == sorted(in_memory)
    assert kept.report_path == tmp_path / "run" / "report.html" and kept.report_path.is_file()


def test_records_keep_the_order_their_calls_came_back_in(tmp_path: Path) -> None:
    seen: list[tuple[int | None, int]] = []

    def on_call(record: CallRecord) -> None:
        assert (tmp_path / record.image_name).is_file()  # the image is there when told
        seen.append((record.instance, record.index))

    async def go() -> None:
        vlm = SimVLM(PointJudge(*TARGET), "default", seed=2, latency_s=0.01)
        await arun(
            photo(), "the cup", vlm, config=cfg(), out_dir=tmp_path, on_call=on_call,
            live_trace=True,
        )  # fmt: skip

    asyncio.run(go())
    trace = json.loads((tmp_path / "trace.json").read_text())
    assert [(r["instance"], r["index"]) for r in trace["iterations"]] == seen
    assert len(seen) == 9


def test_report_false_leaves_the_report_to_be_rendered_on_demand(tmp_path: Path) -> None:
    async def go() -> Any:
        vlm = SimVLM(PointJudge(*TARGET), "default", seed=0)
        return await arun(photo(), "the cup", vlm, config=cfg(), out_dir=tmp_path, report=False)

    result = asyncio.run(go())
    assert result.report_path is None and not (tmp_path / "report.html").exists()
    trace = json.loads((tmp_path / "trace.json").read_text())
    assert trace["answer"]["pixel"] == [float(v) for v in result.pixel]
    assert {"input.png", "answer.png"} <= {p.name for p in (tmp_path / "images").iterdir()}
    assert write_report(tmp_path).read_text().startswith("<!DOCTYPE html>")


def test_a_run_cancelled_mid_way_keeps_every_call_it_was_told_of(tmp_path: Path) -> None:
    told: list[CallRecord] = []

    async def go() -> None:
        vlm = SimVLM(PointJudge(*TARGET), "default", seed=0, latency_s=0.02)
        task = asyncio.create_task(
            arun(
                photo(),
                "the cup",
                vlm,
                config=cfg(iterations=40, parallel=3),
                out_dir=tmp_path,
                on_call=told.append,
                live_trace=True,
                report=False,
            )  # fmt: skip
        )
        while len(told) < 7:
            await asyncio.sleep(0.005)
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass

    asyncio.run(go())
    trace = json.loads((tmp_path / "trace.json").read_text())
    assert trace["error"] == "interrupted" and trace["answer"] is None
    assert len(trace["iterations"]) == len(told) == trace["calls"]
    assert (tmp_path / "report.html").is_file()  # a cut run still gets its report
    assert not list(tmp_path.glob("*.tmp"))
