"""The search's own flags through the command line: the first iteration's count by area,
zoom, and stopping when the instances agree."""

from __future__ import annotations

import json
from pathlib import Path

from fakes.cli import cli, one_line_error


def test_init_samples_area_flag(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "area"
    done = cli(
        "run", str(photo), "the mug", "--vlm", "sim:perfect", "--sim-target", "100,80",
        "--init-samples", "area", "--radius", "6", "-n", "1", "-e", "1", "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    trace = json.loads((out / "trace.json").read_text())
    assert trace["config"]["init_samples"] == "area"
    assert len(trace["iterations"][0]["marks"]) == 17  # 2.5 % of 320x240 in marks of r 6
    bad = cli(
        "run", str(photo), "x", "--vlm", "sim", "--sim-target", "5,5", "--init-samples", "lots"
    )
    assert "--init-samples must be an integer or 'area'" in one_line_error(bad)


def test_agree_stop_flag(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "agree"
    done = cli(
        "run", str(photo), "the mug", "--vlm", "sim:perfect", "--sim-target", "100,80",
        "-n", "6", "-e", "3", "--agree-stop", "0.05", "--out", str(out), "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    trace = json.loads((out / "trace.json").read_text())
    assert trace["config"]["agree_stop"] == 0.05
    assert {i["stop"] for i in trace["answer"]["instances"]} == {"agreed"}
    assert len(trace["iterations"]) < 18
    bad = cli("run", str(photo), "x", "--vlm", "sim", "--sim-target", "5,5", "--agree-stop", "2")
    assert "--agree-stop" in one_line_error(bad)
