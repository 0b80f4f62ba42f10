"""One estimator per number: ``distance@i`` is the answer the run would have given had it
stopped after iteration i, so ``distance@N`` is the final distance; both the top candidate and
the fitted mean are traced per instance and iteration."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from fakes.cli import cli
from pivot_vlm import PivotConfig, PointJudge, SimVLM, run


@pytest.mark.parametrize("aggregate", ["fit", "vlm"])
def test_distance_at_the_last_iteration_is_the_final_distance(
    tmp_path: Path, aggregate: str
) -> None:
    out = tmp_path / "eval"
    p = cli(
        "eval", "bundled:3", "--sample", "6", "--vlm", "sim:default", "--grid", "iterations=1,3",
        "parallel=1,3", f"aggregate={aggregate}", "--out", str(out), "--traces", "0",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    with sqlite3.connect(out / "results.sqlite") as db:
        rows = db.execute("SELECT config, metrics FROM results WHERE status = 'ok'").fetchall()
        settings = dict(db.execute("SELECT key, settings FROM configs").fetchall())
    assert len(rows) == 6 * 4  # every example under every configuration
    for config, metrics in rows:
        n = json.loads(settings[config]).get("iterations", 3)
        m = json.loads(metrics)
        assert m[f"distance@{n}"] == pytest.approx(m["distance"], abs=1e-12), (config, m)


def test_each_call_traces_the_top_candidate_and_the_fitted_mean(photo: Path) -> None:
    result = run(photo, "x", SimVLM(PointJudge(80, 60), "default"), config=PivotConfig())
    for r in result.trace.iterations:
        d = r.to_dict()
        assert "best" in d and "distribution" in d
        if r.selected:
            chosen = r.actions[[m.label for m in r.marks].index(r.selected[0])]
            assert d["best"] == [float(v) for v in chosen]
            assert d["distribution"]["mean"] is not None
            assert d["answer"] == d["distribution"]["mean"]  # the default estimate: the fit's mean
