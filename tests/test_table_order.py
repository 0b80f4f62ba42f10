"""Evaluation tables list PIVOT's configurations in grid order, then the baselines."""

from __future__ import annotations

from pathlib import Path

from fakes.cli import cli
from pivot_vlm.evaluation.settings import expand_grid


def test_the_grid_puts_baselines_after_every_pivot_configuration() -> None:
    grid = expand_grid(["iterations=1,3", "method=pivot,direct,text"])
    assert [(s.method, s.iterations) for s in grid if s.method == "pivot"] == [
        ("pivot", 1),
        ("pivot", 3),
    ]
    methods = [s.method for s in grid]
    assert methods.index("direct") > methods.index("pivot") + 1
    assert methods[-2:] == ["direct", "text"]


def test_the_table_rows_follow_that_order(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    p = cli(
        "eval", "bundled:2", "--limit", "2", "--vlm", "sim", "--grid", "iterations=1,3",
        "--grid", "method=pivot,text", "--out", str(out), "--traces", "0",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    rows = [ln for ln in (out / "table.md").read_text().splitlines() if ln.startswith("| ")]
    labels = [r.split("|")[1].strip() for r in rows[1:]]
    assert [i for i, label in enumerate(labels) if "text" in label] == [len(labels) - 1], labels


def test_a_layout_axis_under_the_simulator_says_it_is_ignored(tmp_path: Path) -> None:
    p = cli(
        "eval", "bundled:1", "--vlm", "sim", "--grid", "layout=P-I-T,I-T-P", "--limit", "2",
        "--out", str(tmp_path / "eval"), "--traces", "0",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "the simulated VLM ignores the prompt's layout" in p.stderr
