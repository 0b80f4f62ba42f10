"""Readable figures: each baseline its own style, whole-number ticks, legends beside the data."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from PIL import Image

from fakes.cli import cli
from pivot_vlm.evaluation.plots import BASELINE_STYLES

if importlib.util.find_spec("matplotlib") is None:  # found, not imported: the tests import it
    pytest.skip("matplotlib is not installed (the eval extra has it)", allow_module_level=True)


def test_baselines_never_share_a_style() -> None:
    styles = [tuple(sorted(s.items())) for s in BASELINE_STYLES.values()]
    assert len(set(styles)) == len(styles) == 3
    assert len({s["color"] for s in BASELINE_STYLES.values()}) == 3


def test_plots_keep_the_legend_beside_the_axes(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    p = cli(
        "eval", "bundled:1", "--vlm", "sim", "--grid", "iterations=1,2",
        "--grid", "method=pivot,text,random", "--limit", "3", "--out", str(out), "--traces", "0",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    with Image.open(out / "plots" / "distance_vs_iterations.png") as im:
        width, height = im.size
    assert width / height > 1.7  # room on the right for the legend, outside the axes


def test_plotting_leaves_the_callers_matplotlib_alone(tmp_path: Path) -> None:
    import matplotlib
    import matplotlib.pyplot as plt

    previous = matplotlib.get_backend()
    plt.switch_backend("svg")  # the caller's choice, which plotting must not change
    try:
        p = cli(
            "eval", "bundled:1", "--vlm", "sim", "--grid", "iterations=1,2", "--limit", "2",
            "--out", str(tmp_path / "eval"), "--traces", "0",
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert (tmp_path / "eval" / "plots" / "distance_vs_iterations.png").exists()
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == []
    finally:
        plt.switch_backend(previous)
