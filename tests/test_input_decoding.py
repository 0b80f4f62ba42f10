"""Input files decode cleanly: a manifest, a dataset's own files or a results store that is
not what it should be is one ``error:`` line naming the file (exit 2), never ``internal
error:``; a UTF-8 BOM and CRLF line ends are accepted."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest
from PIL import Image

from fakes.cli import cli, one_line_error
from pivot_vlm.datasets import read_manifest
from pivot_vlm.errors import ConfigError

ROWS = [
    {"id": "a", "image": "a.png", "instruction": "Point at the café.", "box": [10, 10, 40, 40]},
    {"id": "b", "image": "a.png", "instruction": "Point at the sky.", "point": [60, 20]},
]


def _folder(tmp_path: Path) -> Path:
    Image.new("RGB", (100, 80), (120, 140, 160)).save(tmp_path / "a.png")
    return tmp_path


def _lines(rows: list[dict]) -> list[bytes]:
    return [json.dumps(r, ensure_ascii=False).encode("utf-8") for r in rows]


def test_a_manifest_with_an_invalid_byte_names_its_line(tmp_path: Path) -> None:
    _folder(tmp_path)
    first, second = _lines(ROWS)
    m = tmp_path / "m.jsonl"
    m.write_bytes(first + b"\n" + second.replace(b"sky", b"sk\xff") + b"\n")
    with pytest.raises(ConfigError, match=r"m\.jsonl:2: not valid UTF-8") as info:
        list(read_manifest(m))
    assert "\n" not in str(info.value)
    line = one_line_error(cli("eval", str(m), "--vlm", "sim", "--out", str(tmp_path / "o")))
    assert line.startswith(f"error: {m}:2: not valid UTF-8")
    p = cli("eval", str(m), "--vlm", "sim", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "internal error" not in p.stderr


def test_a_bom_and_crlf_line_ends_are_accepted(tmp_path: Path) -> None:
    _folder(tmp_path)
    m = tmp_path / "m.jsonl"
    m.write_bytes(b"\xef\xbb\xbf" + b"\r\n".join([b"# comment", *_lines(ROWS)]) + b"\r\n")
    examples = list(read_manifest(m))
    assert [e.id for e in examples] == ["a", "b"]
    assert examples[0].instruction == "Point at the café."
    bom_first = tmp_path / "n.jsonl"
    bom_first.write_bytes(b"\xef\xbb\xbf" + b"\r\n".join(_lines(ROWS)) + b"\r\n")
    assert [e.id for e in read_manifest(bom_first)] == ["a", "b"]


def test_dataset_files_with_an_invalid_byte_are_one_line(tmp_path: Path) -> None:
    from pivot_vlm.datasets import load_dataset

    w2p = tmp_path / "w2p"
    (w2p / "images").mkdir(parents=True)
    (w2p / "point_questions.jsonl").write_bytes(b'{"question_id": 1, "image": "0\xff.jpg"}\n')
    pb = tmp_path / "pb"
    pb.mkdir()
    (pb / "data.json").write_bytes(b'[{"user_input": "caf\xe9"}]')
    rs = tmp_path / "rs"
    rs.mkdir()
    (rs / "annotations.json").write_bytes(b'\xef\xbb\xbf[{"question": "\xc3"}]')
    cases = [
        (f"where2place:{w2p}", r"point_questions\.jsonl:1: not valid UTF-8"),
        (f"pointbench:{pb}", r"data\.json: not valid UTF-8 \(line 1"),
        (f"robospatial:{rs}", r"annotations\.json: not valid UTF-8 \(line 1"),
    ]
    for spec, message in cases:
        with pytest.raises(ConfigError, match=message):
            list(load_dataset(spec))
        p = cli("eval", spec, "--vlm", "sim", "--out", str(tmp_path / "o"))
        assert p.returncode == 2 and "internal error" not in p.stderr, p.stderr


def test_json_dataset_files_with_a_bom_are_read(tmp_path: Path) -> None:
    from pivot_vlm.datasets.pointbench import load_pointbench

    pb = tmp_path / "pb"
    (pb / "images" / "spatial").mkdir(parents=True)
    (pb / "masks").mkdir()
    Image.new("RGB", (20, 10)).save(pb / "images" / "spatial" / "x.png")
    Image.new("L", (20, 10), 255).save(pb / "masks" / "x.png")
    item = {"image_filename": "x.png", "mask_filename": "x.png", "user_input": "café",
            "category": "spatial"}  # fmt: skip
    (pb / "data.json").write_bytes(b"\xef\xbb\xbf" + json.dumps([item]).encode())
    (ex,) = list(load_pointbench(pb))
    assert ex.instruction == "café"


def test_refcoco_instances_with_an_invalid_byte(tmp_path: Path) -> None:
    import pickle

    from pivot_vlm.datasets.refcoco import load_refcoco_refs

    (tmp_path / "refcoco").mkdir()
    (tmp_path / "images" / "mscoco" / "images" / "train2014").mkdir(parents=True)
    (tmp_path / "refcoco" / "refs(unc).p").write_bytes(pickle.dumps([]))
    (tmp_path / "refcoco" / "instances.json").write_bytes(b'{"images": "\xff"}')
    with pytest.raises(ConfigError, match=r"instances\.json: not valid UTF-8"):
        list(load_refcoco_refs(tmp_path))


def test_a_prompt_file_or_price_file_with_an_invalid_byte(tmp_path: Path) -> None:
    _folder(tmp_path)
    m = tmp_path / "m.jsonl"
    m.write_bytes(b"\n".join(_lines(ROWS)) + b"\n")
    prompt = tmp_path / "p.json"
    prompt.write_bytes(b'{"name": "caf\xe9"}')
    p = cli("eval", str(m), "--vlm", "sim", "--grid", f"prompt={prompt}",
            "--out", str(tmp_path / "o1"))  # fmt: skip
    assert p.returncode == 2 and "p.json" in one_line_error(p)
    prices = tmp_path / "prices.toml"
    prices.write_bytes(b'"openai:x" = {input = 1, output = "\xff"}')
    p = cli("eval", str(m), "--vlm", "sim", "--prices", str(prices), "--out", str(tmp_path / "o2"))
    assert p.returncode == 2 and "prices.toml" in one_line_error(p)


# --- a results store edited by hand ------------------------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A finished evaluation (2 examples, pivot and random): its manifest and folder, made
    once; tests edit copies of the folder."""
    root = _folder(tmp_path_factory.mktemp("evaluated"))
    m = root / "m.jsonl"
    m.write_bytes(b"\n".join(_lines(ROWS)) + b"\n")
    out = root / "ev"
    p = cli("eval", str(m), "--vlm", "sim:perfect", "--grid", "iterations=1",
            "method=pivot,random", "--out", str(out), "--traces", "0")  # fmt: skip
    assert p.returncode == 0, p.stderr
    return m, out


@pytest.fixture
def evaluated(finished: tuple[Path, Path], tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the finished evaluation's folder, this test's to edit."""
    m, out = finished
    return m, Path(shutil.copytree(out, tmp_path / "ev"))


EDITS = [
    ("UPDATE results SET metrics = '[1, 2]' WHERE rowid = 1", "metrics"),
    ("UPDATE results SET metrics = '{\"accuracy\": \"high\"}' WHERE rowid = 1", "accuracy"),
    ("UPDATE results SET metrics = 'not json' WHERE rowid = 1", "metrics"),
    ("UPDATE results SET status = 'great' WHERE rowid = 1", "status"),
    ("UPDATE results SET prediction = '{oops' WHERE rowid = 1", "prediction"),
    ("UPDATE results SET prediction = '\"text\"' WHERE rowid = 1", "prediction"),
    ("UPDATE results SET prediction = '{\"calls\": \"many\"}' WHERE rowid = 1", "calls"),
    ("UPDATE results SET prediction = '{\"usage\": {\"cost_usd\": \"free\"}}' WHERE rowid = 1",
     "cost_usd"),
    ("UPDATE results SET seed = 'zero' WHERE rowid = 1", "seed"),
    ("UPDATE results SET category = X'FF' WHERE rowid = 1", "category"),
    ("UPDATE configs SET settings = '[]' WHERE position = 0", "settings"),
    ("UPDATE configs SET settings = '{\"iterations\": \"many\"}' WHERE position = 0", "settings"),
    ("UPDATE configs SET settings = '{\"colour\": 1}' WHERE position = 0", "settings"),
    ("UPDATE run SET value = 'nope' WHERE key = 'vlm'", "vlm"),
    ("UPDATE run SET value = '\"sim\"' WHERE key = 'vlm'", "vlm"),
    ("UPDATE run SET value = '[\"x\"]' WHERE key = 'seeds'", "seeds"),
    ("UPDATE run SET value = '5' WHERE key = 'dataset'", "dataset"),
    ("ALTER TABLE results DROP COLUMN metrics", "metrics"),
]  # fmt: skip


@pytest.mark.parametrize(("sql", "field"), EDITS)
def test_a_hand_edited_store_is_one_error_line(evaluated, sql: str, field: str) -> None:
    m, out = evaluated
    db = out / "results.sqlite"
    with sqlite3.connect(db) as conn:
        conn.execute(sql)
    conn.close()
    report = cli("report", str(out))
    line = one_line_error(report)
    assert report.returncode == 2 and "internal error" not in report.stderr
    assert str(db) in line and field in line, line
    resume = cli("eval", str(m), "--vlm", "sim:perfect", "--grid", "iterations=1",
                 "method=pivot,random", "--out", str(out), "--traces", "0", "--resume")  # fmt: skip
    assert resume.returncode == 2 and "internal error" not in resume.stderr, resume.stderr
    line = one_line_error(resume)
    assert str(db) in line and field in line, line
