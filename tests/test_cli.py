"""End to end through the command line, as a user runs it: ``main(argv)`` in this process
(exit status, stdout and stderr apart), and a real process where the process is the point."""

from __future__ import annotations

import json
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fakes.cli import cli, cli_process, one_line_error


def test_run_json(photo: Path, tmp_path: Path) -> None:
    """A real ``python -m pivot_vlm`` process: stdout holds the JSON and nothing else."""
    out = tmp_path / "out"
    p = cli_process(
        "run",
        str(photo),
        "Point at the target.",
        "--vlm",
        "sim:perfect",
        "--sim-target",
        "200,90",
        "--iterations",
        "3",
        "--parallel",
        "2",
        "--out",
        str(out),
        "--json",
    )
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)  # stdout holds the JSON object and nothing else
    assert data["calls"] == 6 and data["vlm"] == {"name": "sim:perfect", "simulated": True}
    assert np.hypot(data["pixel"][0] - 200, data["pixel"][1] - 90) < 15
    assert Path(data["trace"]).is_file() and Path(data["report"]).is_file()
    assert "instance 1 iteration 3" in p.stderr and "SIMULATED" in p.stderr


def test_run_human_output_and_default_out_dir(photo: Path, tmp_path: Path) -> None:
    p = cli(
        "run",
        str(photo),
        "Point at the target.",
        "--vlm",
        "sim",
        "--sim-box",
        "150,60,250,120",
        "--aggregate",
        "vlm",
        "--space",
        "arrow",
        "--origin",
        "bottom",
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("answer: pixel (") and "(simulated)" in p.stdout
    (folder,) = (tmp_path / "pivot-out").iterdir()
    trace = json.loads((folder / "trace.json").read_text())
    assert trace["space"]["type"] == "Arrow2D" and len(trace["aggregation_calls"]) == 1
    assert (folder / "images" / "input.png").read_bytes() == photo.read_bytes()  # as given


def test_vlm_from_environment_and_latency(photo: Path, tmp_path: Path) -> None:
    p = cli(
        "run",
        str(photo),
        "x",
        "--sim-target",
        "10,10",
        "--sim-latency",
        "0.05",
        "--iterations",
        "1",
        "--out",
        str(tmp_path / "o"),
        "--json",
        env={"PIVOT_VLM": "sim:weak"},
    )
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["vlm"]["name"] == "sim:weak" and data["wall_s"] >= 0.04


def test_no_vlm_lists_the_options(photo: Path) -> None:
    """The installed ``pivot-vlm`` script, a real process: bad input is one line, status 2."""
    script = Path(sys.executable).with_name("pivot-vlm")
    assert script.is_file(), "pip install -e . puts the pivot-vlm script beside python"
    p = cli_process("run", str(photo), "x", command=(str(script),))
    assert p.returncode == 2, p.stderr
    line = one_line_error(p)
    assert "--vlm" in line and "PIVOT_VLM" in line and "sim[:perfect|default|tabletop|weak]" in line


def test_example_runs_offline(tmp_path: Path) -> None:
    p = cli("example", "tabletop", "--out", str(tmp_path / "ex"), "--json")
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["vlm"]["simulated"] and Path(data["report"]).is_file()
    p = cli("example", "tabletop", "--vlm", "sim:perfect", "--out", str(tmp_path / "ex2"), "--json")
    x, y = json.loads(p.stdout)["pixel"]
    assert 520 < x < 720 and 260 < y < 460  # near the blue block (560, 300, 680, 420)


def test_example_photo_and_list(tmp_path: Path) -> None:
    p = cli("example", "coffee", "--out", str(tmp_path / "c"))
    assert p.returncode == 0, p.stderr
    assert "ground truth box" in p.stdout
    listing = cli("example", "--list")
    assert listing.returncode == 0 and "tabletop" in listing.stdout and "coffee" in listing.stdout


def record(photo: Path, out: Path) -> None:
    """A successful simulated run written to ``out``."""
    p = cli("run", str(photo), "x", "--vlm", "sim", "--sim-target", "5,5", "--out", str(out))
    assert p.returncode == 0, p.stderr


def test_report_regenerates(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    record(photo, out)
    (out / "report.html").unlink()
    p = cli("report", str(out))
    assert p.returncode == 0 and (out / "report.html").is_file()
    one_line_error(cli("report", str(tmp_path / "nothing")))


@pytest.mark.parametrize("mode", ["L", "RGBA", "P", "I;16", "LA", "1"])
def test_odd_image_modes_are_accepted(tmp_path: Path, mode: str) -> None:
    arr = (np.arange(64 * 80).reshape(64, 80) % 256).astype(np.uint8)
    if mode == "I;16":
        img = Image.fromarray(arr.astype(np.uint16) * 257)
    elif mode in ("RGBA", "LA"):
        img = Image.fromarray(np.dstack([arr] * 4)).convert(mode)
    else:
        img = Image.fromarray(arr).convert(mode)
    path = tmp_path / "odd.png"
    img.save(path)
    p = cli(
        "run",
        str(path),
        "x",
        "--vlm",
        "sim",
        "--sim-target",
        "40,30",
        "--out",
        str(tmp_path / "o"),
        "--samples",
        "4",
        "--top-k",
        "2",
        "--json",
    )
    assert p.returncode == 0, p.stderr


def _bomb(path: Path) -> None:
    """A valid-looking PNG header claiming 100000 × 100000 pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 100))
        + chunk(b"IEND", b"")
    )


def bad_image(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.png"
    if kind == "missing":
        return path
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("not an image")
    elif kind == "truncated":
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (200, 200, 3), np.uint8)).save(
            path
        )
        path.write_bytes(path.read_bytes()[:3000])
    elif kind == "bomb":
        _bomb(path)
    elif kind == "tiny":
        Image.new("RGB", (6, 6), (9, 9, 9)).save(path)
    return path


@pytest.mark.parametrize("kind", ["missing", "empty", "text", "truncated", "bomb"])
def test_bad_images_fail_cleanly(tmp_path: Path, kind: str) -> None:
    path = bad_image(tmp_path, kind)
    line = one_line_error(cli("run", str(path), "x", "--vlm", "sim", "--sim-target", "1,1"))
    assert path.name in line


def test_image_too_small_for_a_mark(tmp_path: Path) -> None:
    path = bad_image(tmp_path, "tiny")
    p = cli("run", str(path), "x", "--vlm", "sim", "--sim-target", "1,1")
    assert "the 6x6 image is too small for marks" in one_line_error(p)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--top-k", "11"], "--top-k must be at most"),
        (["--iterations", "0"], "--iterations must be"),
        (["--samples", "0"], "--samples must be"),
        (["--parallel", "0"], "--parallel must be"),
        (["--aggregate", "vote"], "--aggregate must be"),
        (["--space", "cube"], "--space must be"),
        (["--space", "arrow", "--origin", "9000,1"], "outside"),
        (["--prompt", "nope"], "nope"),
        (["--layout", "image,task"], "--layout must name each of"),
        (["--space", "arrow", "--origin", "top"], "--origin must be center, bottom or a pixel"),
        (["--out", ""], "--out is empty"),
        (["--out", "/proc/no/such"], "cannot write the trace folder"),
        (["--vlm", "replay:/nonexistent"], "cannot read trace"),
        (["--vlm", "sim:oracle"], "perfect"),
        (["--vlm", "hf:/no/such/model"], "hf:"),
        (["--vlm", "banana"], "unknown VLM spec"),
        (["--iterations", "abc"], "--iterations"),
    ],
)
def test_impossible_parameters(photo: Path, args: list[str], expected: str) -> None:
    line = one_line_error(
        cli("run", str(photo), "x", "--vlm", "sim", "--sim-target", "5,5", *args)
        if "--vlm" not in args
        else cli("run", str(photo), "x", "--sim-target", "5,5", *args)
    )
    assert expected in line


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--sim-target", "400,10"], "outside the 320x240 image"),
        (["--sim-target", "a,b"], "--sim-target takes 2"),
        (["--sim-box", "10,10,5,5"], "--sim-box"),
        ([], "needs a ground truth"),
    ],
)
def test_simulator_ground_truth_errors(photo: Path, args: list[str], expected: str) -> None:
    assert expected in one_line_error(cli("run", str(photo), "x", "--vlm", "sim", *args))


def test_empty_instruction(photo: Path) -> None:
    assert "instruction is empty" in one_line_error(
        cli("run", str(photo), "  ", "--vlm", "sim", "--sim-target", "5,5")
    )


def test_a_vlm_that_never_answers_keeps_results(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    record(photo, out)
    # replaying with another seed finds no recorded answers: a clean failure, trace still written
    again = tmp_path / "again"
    p = cli("run", str(photo), "x", "--vlm", f"replay:{out}", "--seed", "9", "--out", str(again))
    line = one_line_error(p, after_progress=True)
    assert "no usable selection" in line
    assert json.loads((again / "trace.json").read_text())["error"]


def test_partly_failed_run_warns_and_records_ground_truth(photo: Path, tmp_path: Path) -> None:
    out = tmp_path / "rec"
    record(photo, out)
    assert json.loads((out / "trace.json").read_text())["ground_truth"] == {"point": [5.0, 5.0]}
    # 5 iterations replayed from a 3-iteration recording: 6 calls have no recorded answer
    p = cli(
        "run", str(photo), "x", "--vlm", f"replay:{out}", "-n", "5", "--out", str(tmp_path / "b")
    )
    assert p.returncode == 0, p.stderr
    assert "warning: 6 of 15 VLM calls failed" in p.stderr
    assert "15 VLM calls to replay:sim:default (simulated)" in p.stdout
    same = cli("run", str(photo), "x", "--vlm", f"replay:{out}", "--out", str(out))
    assert "is the trace being replayed" in one_line_error(same)


def test_example_says_whether_it_hit() -> None:
    p = cli("example", "tabletop", "--vlm", "sim:perfect")
    assert p.returncode == 0 and "the answer is inside" in p.stdout


def test_point_baseline_with_the_simulator(photo: Path) -> None:
    p = cli("point", str(photo), "the dot", "--vlm", "sim:perfect", "--sim-target", "100,50")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("point: pixel (") and "from sim:perfect (simulated)" in p.stdout
    x, y = (float(v) for v in p.stdout.split("(")[1].split(")")[0].split(","))
    assert abs(x - 100) <= 0.6 and abs(y - 50) <= 0.6  # Gemini's 0–1000 grid on a 320×240 image
    assert "--point-format must be one of" in one_line_error(
        cli("point", str(photo), "x", "--vlm", "sim", "--point-format", "nope")
    )
    assert "instruction is empty" in one_line_error(cli("point", str(photo), " ", "--vlm", "sim"))
