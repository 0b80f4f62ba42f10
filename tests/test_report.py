"""The HTML report: self-contained, escaped, robust to missing images and failed runs."""

from __future__ import annotations

import base64
import html
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from pivot_vlm.trace.report import render_report, write_report
from pivot_vlm.trace.schema import SCHEMA

XSS = "<script>alert(1)</script>"
JPEG_SRC = "data:image/jpeg;base64,"


def _png(path: Path, color: tuple[int, int, int]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (32, 24), color).save(path)


def _call(instance: int | None, index: int, response: str | None, **extra: Any) -> dict[str, Any]:
    who = "aggregate" if instance is None else f"instance{instance}"
    rec: dict[str, Any] = {
        "instance": instance,
        "index": index,
        "image": f"images/{who}_iter{index}.png",
        "marks": [
            {"label": 1, "center": [4.0, 5.0], "radius": 2.0},
            {"label": 2, "center": [20.0, 10.0], "radius": 2.0},
            {"label": 3, "center": [28.0, 20.0], "radius": 2.0},
        ],
        "actions": [[4.0, 5.0], [20.0, 10.0], [28.0, 20.0]],
        "prompt": f"Pick the best marks for {who} (iteration {index}).",
        "response": response,
        "error": None,
        "parsed": [2, 3],
        "selected": [2, 3],
        "kept_distribution": False,
        "distribution": {"kind": "isotropic", "mean": [21.0, 12.0], "std": [3.0, 3.0]},
        "latency_s": 0.012,
        "usage": {"input_tokens": 100, "output_tokens": 10, "cost_usd": 0.001},
        "request_sha256": "ab" * 32,
        "shortfall": 0,
    }
    rec.update(extra)
    return rec


def _trace(simulated: bool = True) -> dict[str, Any]:
    iterations = [
        _call(0, 0, '{"points": [2, 3]}'),
        _call(0, 1, f"I choose 2 {XSS}"),
        _call(1, 0, "nothing useful", parsed=[], selected=[], kept_distribution=True),
        _call(1, 1, None, error="VLMTimeoutError: no answer in 30 s", parsed=[], selected=[]),
    ]
    return {
        "schema": SCHEMA,
        "instruction": "Point at the <red> cup & saucer",
        "image_size": [32, 24],
        "space": {"type": "ImagePoint", "low": [0.0, 0.0], "high": [32.0, 24.0]},
        "vlm": {"name": "sim-oracle", "simulated": simulated},
        "config": {
            "iterations": 2,
            "samples": 3,
            "parallel": 2,
            "aggregate": "vlm",
            "top_k": 2,
            "seed": 7,
            "prompt": "default",
            "early_stop": None,
            "max_calls": None,
            "covariance": "isotropic",
        },
        "answer": {
            "action": [20.5, 10.25],
            "pixel": [20.5, 10.25],
            "instances": [
                {"instance": 0, "action": [20.0, 10.0], "iterations": 2, "stop": "iterations"},
                {"instance": 1, "action": None, "iterations": 2, "stop": "iterations"},
            ],
        },
        "error": None,
        "wall_s": 1.5,
        "calls": 5,
        "usage": {"input_tokens": 500, "output_tokens": 50, "cost_usd": 0.005},
        "source_image": "images/input.png",
        "answer_image": "images/answer.png",
        "iterations": iterations,
        "aggregation_calls": [_call(None, 0, "1", parsed=[1], selected=[1])],
    }


def _folder(tmp: Path, trace: dict[str, Any]) -> Path:
    _png(tmp / "images" / "input.png", (200, 200, 200))
    if trace.get("answer_image"):
        _png(tmp / trace["answer_image"], (0, 200, 0))
    for i, rec in enumerate(trace["iterations"] + trace["aggregation_calls"]):
        _png(tmp / rec["image"], (10 * i, 50, 100))
    (tmp / "trace.json").write_text(json.dumps(trace), encoding="utf-8")
    return tmp


def _report(tmp: Path, trace: dict[str, Any]) -> str:
    path = write_report(tmp)
    assert path == tmp / "report.html"
    assert path.is_file()
    return path.read_text(encoding="utf-8")


def test_report_is_self_contained(tmp_path: Path) -> None:
    trace = _trace()
    text = _report(_folder(tmp_path, trace), trace)
    assert text.startswith("<!DOCTYPE html>")
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert "http://" not in text and "https://" not in text
    assert "<script" not in text.lower()
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', text)
    assert srcs and all(s.startswith(JPEG_SRC) for s in srcs)
    # 4 iterations + 1 aggregation call + the answer image
    assert text.count(JPEG_SRC) == len(srcs) == 6
    assert "data:image/png" not in text
    # each thumbnail links to its full-size file, by a path relative to the report
    hrefs = re.findall(r'<a[^>]*\shref="([^"]*)"', text)
    assert len(hrefs) == 6 and all(":" not in h and not h.startswith("/") for h in hrefs)
    assert '<a class="full" href="images/instance0_iter0.png"' in text
    assert '<a class="full" href="images/answer.png"' in text
    for h in hrefs:
        assert (tmp_path / h).is_file()


def _embedded(text: str) -> list[Image.Image]:
    return [
        Image.open(io.BytesIO(base64.b64decode(b64)))
        for b64 in re.findall(r'src="data:image/jpeg;base64,([^"]*)"', text)
    ]


def test_large_image_is_embedded_as_a_small_thumbnail(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, size=(2000, 3000, 3), dtype=np.uint8)
    big = folder / "images" / "answer.png"
    Image.fromarray(noise).save(big, compress_level=0)  # noise does not compress anyway
    text = _report(folder, trace)
    report = (folder / "report.html").stat().st_size
    assert report < big.stat().st_size / 5
    pics = _embedded(text)
    assert len(pics) == 6
    assert all(p.format == "JPEG" and p.mode == "RGB" for p in pics)
    assert max(p.size for p in pics) == (720, 480)  # aspect ratio kept, longest side 720
    assert all(max(p.size) <= 720 for p in pics)
    assert '<a class="full" href="images/answer.png"' in text  # the full size is a click away


def test_small_image_is_not_enlarged(tmp_path: Path) -> None:
    trace = _trace()
    text = _report(_folder(tmp_path, trace), trace)
    assert {p.size for p in _embedded(text)} == {(32, 24)}


def test_jpeg_and_transparent_images_are_embedded(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    Image.new("RGB", (64, 48), (250, 0, 0)).save(folder / "images" / "photo.JPG", quality=90)
    Image.new("RGBA", (40, 30), (0, 0, 0, 0)).save(folder / "images" / "clear.png")
    trace["answer_image"] = "images/photo.JPG"
    trace["iterations"][0]["image"] = "images/clear.png"
    text = render_report(trace, folder)
    assert "image missing" not in text
    assert text.count(JPEG_SRC) == 6
    assert 'href="images/photo.JPG"' in text
    sizes = {p.size: p for p in _embedded(text)}
    assert sizes[(40, 30)].getpixel((20, 15)) == (255, 255, 255)  # transparent → white


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("images/fake.png", "jpeg"),  # not the format its name says
        ("images/pic.gif", "gif"),  # a format the report does not read
        ("images/notes.txt", "text"),
        ("images", "dir"),
        ("images/half.png", "truncated"),
    ],
)
def test_unreadable_images_give_placeholders(tmp_path: Path, name: str, content: str) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    path = folder / name
    if content == "jpeg":
        Image.new("RGB", (8, 8)).save(path, format="JPEG")
    elif content == "gif":
        Image.new("RGB", (8, 8)).save(path)
    elif content == "text":
        path.write_text("hello", encoding="utf-8")
    elif content == "truncated":
        buf = io.BytesIO()
        Image.fromarray(np.arange(64 * 64 * 3, dtype=np.uint8).reshape(64, 64, 3)).save(
            buf, format="PNG"
        )
        path.write_bytes(buf.getvalue()[: len(buf.getvalue()) // 2])
    trace["iterations"][0]["image"] = name
    text = render_report(trace, folder)
    assert f"image missing: {name}" in text
    assert text.count(JPEG_SRC) == 5


def test_link_to_an_odd_file_name_is_quoted(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    name = "images/a b#1?x=<y>.png"
    _png(folder / name, (1, 2, 3))
    trace["iterations"][0]["image"] = name
    text = render_report(trace, folder)
    assert 'href="images/a%20b%231%3Fx%3D%3Cy%3E.png"' in text
    assert "<y>" not in text


def test_simulated_banner(tmp_path: Path) -> None:
    sim = _trace(simulated=True)
    real = _trace(simulated=False)
    assert "SIMULATED VLM" in _report(_folder(tmp_path / "sim", sim), sim)
    assert "SIMULATED VLM" not in _report(_folder(tmp_path / "real", real), real)


def test_text_is_escaped_and_shown(tmp_path: Path) -> None:
    trace = _trace()
    text = _report(_folder(tmp_path, trace), trace)
    assert XSS not in text
    assert html.escape(XSS) in text
    assert html.escape("Point at the <red> cup & saucer") in text
    assert "sim-oracle" in text
    assert "VLMTimeoutError: no answer in 30 s" in text
    assert "distribution kept" in text
    assert "Pick the best marks for instance1 (iteration 0)." in text
    assert "<details><summary>prompt</summary>" in text
    for key in ("iterations", "samples", "parallel", "aggregate", "top_k", "seed", "prompt"):
        assert f"<dt>{key}</dt>" in text
    assert "(20.5, 10.25)" in text  # the answer
    assert "Aggregation" in text


def test_grid_has_one_row_per_instance(tmp_path: Path) -> None:
    trace = _trace()
    text = _report(_folder(tmp_path, trace), trace)
    assert text.count('<div class="row">') == 3  # 2 instances + aggregation
    assert text.count('<div class="cell card">') == 5
    assert text.index("<h3>Instance 0") < text.index("<h3>Instance 1")


def test_missing_image_gives_placeholder(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    (folder / "images" / "instance0_iter1.png").unlink()
    (folder / "images" / "answer.png").write_bytes(b"not a png")
    text = _report(folder, trace)
    assert "image missing: images/instance0_iter1.png" in text
    assert "image missing: images/answer.png" in text
    assert text.count(JPEG_SRC) == 4


def test_image_outside_the_folder_is_not_read(tmp_path: Path) -> None:
    trace = _trace()
    _png(tmp_path / "secret.png", (1, 2, 3))
    trace["iterations"][0]["image"] = "../secret.png"
    text = _report(_folder(tmp_path / "run", trace), trace)
    assert "image missing: ../secret.png" in text


def test_symlink_out_of_the_folder_is_not_read(tmp_path: Path) -> None:
    trace = _trace()
    _png(tmp_path / "secret.png", (1, 2, 3))
    folder = _folder(tmp_path / "run", trace)
    link = folder / "images" / "link.png"
    try:
        link.symlink_to(tmp_path / "secret.png")
    except OSError:
        pytest.skip("cannot make symlinks here")
    trace["iterations"][0]["image"] = "images/link.png"
    text = render_report(trace, folder)
    assert "image missing: images/link.png" in text
    assert text.count(JPEG_SRC) == 5


def test_iterations_are_numbered_from_one(tmp_path: Path) -> None:
    trace = _trace()
    text = _report(_folder(tmp_path, trace), trace)
    labels = re.findall(r'<div class="cell card">\n<div><strong>([^<]*)</strong>', text)
    assert labels == ["iteration 1", "iteration 2", "iteration 1", "iteration 2", "aggregation"]
    assert 'alt="iteration 1 annotated image"' in text
    assert 'alt="aggregation annotated image"' in text


def test_ground_truth_is_shown_when_recorded(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    assert "ground truth" not in render_report(trace, folder)
    trace["ground_truth"] = {"box": [1, 2.5, 30, 20]}
    assert "<dt>ground truth</dt><dd>box (1, 2.5, 30, 20)</dd>" in render_report(trace, folder)
    trace["ground_truth"] = {"point": [16, 12], "note": "<b>"}
    text = render_report(trace, folder)
    assert "<dt>ground truth</dt><dd>point (16, 12); note &lt;b&gt;</dd>" in text
    assert text.index("<h2>Answer</h2>") < text.index("ground truth") < text.index("Iterations")


def test_shortfall_says_how_many_marks_fit(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    assert "marks fit" not in render_report(trace, folder)  # shortfall 0 everywhere
    trace["iterations"][1]["shortfall"] = 2
    text = render_report(trace, folder)
    assert text.count("marks fit") == 1
    assert "3 of 5 marks fit" in text
    cells = text.split('<div class="cell card">')
    assert "3 of 5 marks fit" in cells[2]  # instance 0, iteration 2


def test_a_zoomed_call_shows_the_part_of_the_image_it_shows(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    assert "zoom:" not in render_report(trace, folder)  # every call saw the whole image
    trace["iterations"][1]["view"] = [4.2, 3, 20.6, 15]
    cells = render_report(trace, folder).split('<div class="cell card">')
    assert [i for i, c in enumerate(cells) if "zoom:" in c] == [2]
    assert "zoom: x 4–21, y 3–15" in cells[2]


def test_failed_run_still_renders(tmp_path: Path) -> None:
    trace = _trace()
    trace.update(
        answer=None,
        answer_image=None,
        aggregation_calls=[],
        error="NoAnswerError: the VLM gave no usable selection in 4 calls <b>",
    )
    text = _report(_folder(tmp_path, trace), trace)
    assert "Run failed" in text
    assert html.escape("NoAnswerError: the VLM gave no usable selection in 4 calls <b>") in text
    assert "<h2>Answer</h2>" not in text
    assert text.count('<div class="cell card">') == 4


def test_failed_run_without_calls_or_images(tmp_path: Path) -> None:
    trace = _trace()
    trace.update(answer=None, answer_image=None, iterations=[], aggregation_calls=[])
    trace.update(error="KeyboardInterrupt", calls=0, config={}, usage={})
    (tmp_path / "trace.json").write_text(json.dumps(trace), encoding="utf-8")
    text = _report(tmp_path, trace)  # no images folder at all
    assert "KeyboardInterrupt" in text
    assert "No VLM call was recorded." in text


def test_output_is_deterministic(tmp_path: Path) -> None:
    trace = _trace()
    folder = _folder(tmp_path, trace)
    first = write_report(folder).read_bytes()
    assert write_report(folder).read_bytes() == first
    assert render_report(trace, folder) == first.decode("utf-8")


def test_not_a_trace_is_refused(tmp_path: Path) -> None:
    (tmp_path / "trace.json").write_text(json.dumps({"schema": "other"}), encoding="utf-8")
    with pytest.raises(Exception, match="not a pivot-vlm trace"):
        write_report(tmp_path)


def test_direct_guess_section(tmp_path: Path) -> None:
    import numpy as np

    from pivot_vlm import PivotConfig, PointJudge, SimVLM, run

    photo = np.full((120, 160, 3), 90, np.uint8)
    out = tmp_path / "direct"
    run(
        photo,
        "x",
        SimVLM(PointJudge(100, 40), "perfect"),
        config=PivotConfig(init="direct", parallel=1, iterations=1),
        out_dir=out,
    )
    text = (out / "report.html").read_text()
    assert "<h2>Direct guess</h2>" in text and "started around pixel (" in text
    assert "direct guess" in text and "[y, x]" in text  # the cell and its prompt


def test_a_reply_naming_more_labels_than_asked_is_explained(photo: Path, tmp_path: Path) -> None:
    from pivot_vlm import PivotConfig, ScriptedVLM, run

    config = PivotConfig(iterations=1, parallel=1)
    run(photo, "x", ScriptedVLM(["Points: 6, 4, 1, 9"]), config=config, out_dir=tmp_path)
    html = (tmp_path / "report.html").read_text()
    assert "parsed: " in html and "the best 3 were kept as selected" in html
