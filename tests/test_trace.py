"""Trace folders: what is written, that it loads back, and that failures still write."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from pivot_vlm import PivotConfig, PivotError, PointJudge, SimVLM, run
from pivot_vlm.trace.reading import load_trace
from pivot_vlm.trace.schema import SCHEMA


def test_written_folder_round_trips(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "t"
    result = run(
        photo, "x", SimVLM(PointJudge(10, 10)), config=PivotConfig(parallel=1), out_dir=out
    )
    data = load_trace(out)
    assert data["schema"] == SCHEMA and data == json.loads((out / "trace.json").read_text())
    assert data["image_size"] == [320, 240] and data["instruction"] == "x"
    assert data["config"]["iterations"] == 3 and data["config"]["prompt"] == "default"
    assert Image.open(out / data["source_image"]).size == (320, 240)
    assert Image.open(out / data["answer_image"]).size == (320, 240)
    first = data["iterations"][0]
    assert first["request_sha256"] == result.trace.iterations[0].request_sha256
    assert len(first["actions"]) == len(first["marks"]) == 25  # the first iteration's default
    assert first["distribution"]["kind"] == "isotropic"
    assert not list(out.glob("*.tmp"))


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(PivotError, match="cannot read trace"):
        load_trace(tmp_path)
    (tmp_path / "trace.json").write_text('{"schema": "other"}')
    with pytest.raises(PivotError, match="not a pivot-vlm trace"):
        load_trace(tmp_path)


def test_unwritable_folder_is_one_error(photo: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(PivotError, match="cannot write the trace"):
        run(
            photo,
            "x",
            SimVLM(PointJudge(10, 10)),
            config=PivotConfig(iterations=1, parallel=1),
            out_dir=blocker / "sub",
        )
