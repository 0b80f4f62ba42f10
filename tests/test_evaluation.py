"""Evaluation: grids, metrics, the store, the runner, resume after kill -9, the CLI."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fakes.cli import cli, one_line_error
from pivot_vlm.datasets import BoxTarget, Example, PointTarget
from pivot_vlm.datasets.benchmark import bundled_examples
from pivot_vlm.errors import ConfigError, PivotError
from pivot_vlm.evaluation.metrics import aggregate, cosine_similarity, score_point
from pivot_vlm.evaluation.run import SpecSource, evaluate
from pivot_vlm.evaluation.settings import EvalSettings, expand_grid, parse_axis
from pivot_vlm.evaluation.store import ResultStore
from pivot_vlm.evaluation.summary import summarize
from pivot_vlm.evaluation.tables import csv_table, markdown_table
from pivot_vlm.judges import BoxJudge
from pivot_vlm.parsing.regions import parse_region, region_center, region_of


def manifest(tmp_path: Path, n: int = 6, broken: bool = False) -> Path:
    """n examples on two 320×240 images: boxes around drawn squares."""
    img = Image.new("RGB", (320, 240), (120, 140, 160))
    img.save(tmp_path / "a.png")
    rows = []
    for i in range(n):
        x0, y0 = 20 + 45 * (i % 6), 30 + 60 * (i // 6 % 3)
        rows.append(
            {
                "id": f"ex{i}",
                "image": "a.png",
                "instruction": f"Point at square {i}.",
                "box": [x0, y0, x0 + 40, y0 + 40],
                "category": "left" if x0 < 160 else "right",
            }
        )
    if broken:
        (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
        rows.append({"id": "bad", "image": "broken.png", "instruction": "x", "box": [0, 0, 10, 10]})
    path = tmp_path / "m.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


# --- settings and grids ----------------------------------------------------------------------


def test_grid_is_the_cross_product_with_stable_keys() -> None:
    grid = expand_grid(["iterations=1,2,3", "parallel=1,3", "method=pivot,random"])
    assert len(grid) == 3 * 2 + 1  # random ignores iterations and parallel: one config
    again = expand_grid(
        {"method": ["pivot", "random"], "parallel": [1, 3], "iterations": [1, 2, 3]}
    )
    assert {c.key for c in grid} == {c.key for c in again}
    assert EvalSettings(iterations=2).key == EvalSettings(iterations=2).key
    assert EvalSettings(iterations=2).key != EvalSettings(iterations=3).key
    assert parse_axis("layout=P-I-T,I-T-P") == ("layout", ("P-I-T", "I-T-P"))
    assert EvalSettings(layout="I-T-P").pivot_config(0).layout == ("image", "task", "preamble")


@pytest.mark.parametrize(
    ("axis", "message"),
    [
        ("iters=1", "unknown grid axis 'iters'"),
        ("iterations=a", "takes integers"),
        ("iterations", "NAME=V1,V2"),
        ("layout=P-P-T", "layout must name each of preamble, image, task exactly once"),
        ("method=magic", "method must be one of"),
        ("prompt=nope", "prompt must be one of"),
        ("parallel=0", "parallel"),
    ],
)
def test_bad_grid_axes(axis: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        expand_grid([axis])


# --- metrics ---------------------------------------------------------------------------------


def test_point_metrics() -> None:
    judge = BoxJudge(100, 50, 200, 150)  # centre (150, 100)
    m = score_point((150 + 40, 100 + 30), judge, (400, 300))
    assert m["accuracy"] == 1.0 and m["answered"] == 1.0
    assert m["distance"] == pytest.approx(np.hypot(40 / 400, 30 / 300))
    assert m["l2"] == pytest.approx(50 / 400)
    miss = score_point((10, 10), judge, (400, 300))
    assert miss["accuracy"] == 0.0
    none = score_point(None, judge, (400, 300))
    assert none == {"accuracy": 0.0, "distance": None, "l2": None, "answered": 0.0}
    assert cosine_similarity([1, 0, 0], [2, 0, 0]) == pytest.approx(1.0)
    assert cosine_similarity([1, 0], [0, 3]) == pytest.approx(0.0)
    assert cosine_similarity([0, 0], [1, 1]) == 0.0


def test_aggregate_is_mean_and_std_over_seeds() -> None:
    rows = [
        {"seed": 0, "metrics": {"accuracy": 1.0, "distance": 0.1}},
        {"seed": 0, "metrics": {"accuracy": 0.0, "distance": None}},
        {"seed": 1, "metrics": {"accuracy": 1.0, "distance": 0.3}},
        {"seed": 1, "metrics": {"accuracy": 1.0, "distance": 0.5}},
    ]
    stats = aggregate(rows)
    assert stats["accuracy"].mean == pytest.approx((0.5 + 1.0) / 2)
    assert stats["accuracy"].std == pytest.approx(np.std([0.5, 1.0], ddof=1))
    assert stats["distance"].mean == pytest.approx((0.1 + 0.4) / 2)
    assert stats["distance"].n == 3


def test_regions() -> None:
    assert parse_region("Region: top right") == "top right"
    assert parse_region("I think it is in the upper-left part. Region: bottom centre") == "bottom"
    assert parse_region("It's in the middle") == "center"
    assert parse_region("no idea") is None
    assert region_of(*region_center("bottom left", (300, 300)), (300, 300)) == "bottom left"


# --- store and runner ------------------------------------------------------------------------


def test_evaluation_scores_pivot_above_random(tmp_path: Path) -> None:
    examples = bundled_examples(4, photos=False)
    grid = expand_grid(["method=pivot,random"])
    with ResultStore(tmp_path / "r.sqlite") as store:
        evaluate(examples, grid, SpecSource("sim:perfect"), store, seeds=(0, 1), concurrency=4)
        summaries = {s.settings["method"]: s for s in summarize(store)}
        assert store.count() == len(examples) * 2 * 2
    pivot, rand = summaries["pivot"], summaries["random"]
    assert pivot.n == rand.n == len(examples) and pivot.seeds == 2
    assert pivot.metrics["accuracy"].mean > 0.8 > rand.metrics["accuracy"].mean
    assert pivot.metrics["distance"].mean < rand.metrics["distance"].mean / 4
    assert "distance@3" in pivot.metrics  # error per iteration
    assert pivot.metrics["distance@3"].mean <= pivot.metrics["distance@1"].mean
    assert set(pivot.by_category) <= {"small", "medium", "large"}
    table = markdown_table(list(summaries.values()))
    assert "| pivot N3 E3 M10 |" in table and "± " in table
    assert csv_table(list(summaries.values())).splitlines()[0].startswith("key,label,method")


def test_a_second_run_into_the_same_store_needs_resume(tmp_path: Path) -> None:
    ex = [
        Example("a", "the box", BoxTarget(0, 0, 50, 50), image=lambda: Image.new("RGB", (100, 100)))
    ]
    grid = expand_grid(["method=random"])
    with ResultStore(tmp_path / "r.sqlite") as store:
        evaluate(ex, grid, None, store)
        with pytest.raises(ConfigError, match="pass --resume"):
            evaluate(ex, grid, None, store)
        evaluate(ex, grid, None, store, resume=True)  # nothing left to do
        assert store.count() == 1


def test_point_targets_have_no_accuracy_without_a_tolerance(tmp_path: Path) -> None:
    img = lambda: Image.new("RGB", (200, 100))  # noqa: E731
    ex = [
        Example("p", "there", PointTarget(50, 50), image=img),
        Example("t", "there", PointTarget(50, 50), image=img, meta={"tolerance": 20}),
    ]
    with ResultStore(tmp_path / "r.sqlite") as store:
        evaluate(ex, expand_grid(["iterations=2"]), SpecSource("sim:perfect"), store)
        rows = {r["example"]: r["metrics"] for r in store.rows()}
    assert rows["p"]["accuracy"] is None and rows["p"]["distance"] < 0.05
    assert rows["t"]["accuracy"] == 1.0


def test_a_model_that_never_answers_stops_the_run_and_is_retried(tmp_path: Path) -> None:
    ex = [
        Example(f"e{i}", "x", BoxTarget(0, 0, 50, 50), image=lambda: Image.new("RGB", (100, 100)))
        for i in range(30)
    ]
    from pivot_vlm.evaluation import run as run_module

    class Failing:
        simulated = True

        def for_example(self, example: Example, seed: int, judge: object):  # type: ignore[no-untyped-def]
            from pivot_vlm.errors import VLMConnectionError
            from pivot_vlm.vlm.scripted import ScriptedVLM

            return ScriptedVLM([VLMConnectionError("cannot reach 127.0.0.1:9")] * 20)

    with ResultStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(PivotError, match=r"the first 20 results all failed.*127.0.0.1:9"):
            evaluate(ex, expand_grid(["parallel=1"]), Failing(), store, concurrency=1)
        assert store.count("error") == run_module.FAIL_FAST and store.count("ok") == 0
        working = SpecSource("sim:default")  # the outage is over: resume retries the failures
        evaluate(ex, expand_grid(["parallel=1"]), working, store, resume=True, concurrency=4)
        assert store.count("ok") == 30 and store.count("error") == 0


# --- the command line --------------------------------------------------------------------------


def test_eval_cli_json_and_outputs(tmp_path: Path) -> None:
    m = manifest(tmp_path, broken=True)
    out = tmp_path / "ev"
    p = cli(
        "eval", str(m), "--vlm", "sim:perfect", "--grid", "iterations=1,3", "method=pivot,random",
        "--seeds", "2", "--out", str(out), "--json",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["simulated"] is True and "SIMULATED" in p.stderr
    configs = {c["label"]: c for c in summary["configs"]}
    assert set(configs) == {"pivot N1 E3 M10", "pivot N3 E3 M10", "random"}
    best = configs["pivot N3 E3 M10"]
    assert best["settings"]["iterations"] == 3 and best["n"] == 6 and best["errors"] == 2
    assert best["accuracy"] == 1.0 and best["distance"] < 0.05
    assert set(best["by_category"]) == {"left", "right"}
    assert "warning: 6 results not scored" in p.stderr  # the broken image, 3 configs × 2 seeds
    for name in ("summary.json", "table.md", "table.csv", "report.html", "plots"):
        assert (out / name).exists(), name
    assert list((out / "traces").glob("*/*/report.html"))
    html = (out / "report.html").read_text()
    assert "SIMULATED" in html and "traces/" in html
    (out / "report.html").unlink()
    again = cli("report", str(out))
    assert again.returncode == 0 and (out / "report.html").is_file()


def test_eval_cli_bad_input(tmp_path: Path) -> None:
    m = manifest(tmp_path)
    assert "unknown grid axis" in one_line_error(
        cli("eval", str(m), "--vlm", "sim", "--grid", "depth=1", "--out", str(tmp_path / "o"))
    )
    assert "--out is required" in one_line_error(cli("eval", str(m), "--vlm", "sim"))
    assert "manifest not found" in one_line_error(
        cli("eval", str(tmp_path / "nope.jsonl"), "--vlm", "sim", "--out", str(tmp_path / "o"))
    )
    first = cli("eval", str(m), "--vlm", "sim", "--out", str(tmp_path / "r"))
    assert first.returncode == 0, first.stderr
    again = cli("eval", str(m), "--vlm", "sim", "--out", str(tmp_path / "r"))
    assert "pass --resume" in one_line_error(again)
    other = cli("eval", str(m), "--vlm", "sim:weak", "--out", str(tmp_path / "r"), "--resume")
    assert "give the same VLM" in one_line_error(other)


def test_resume_after_kill_9_loses_nothing_and_repeats_nothing(tmp_path: Path) -> None:
    m = manifest(tmp_path, n=18)
    out = tmp_path / "ev"
    args = [
        sys.executable, "-m", "pivot_vlm", "eval", str(m), "--vlm", "sim:default",
        "--sim-latency", "0.05", "--grid", "iterations=2", "parallel=1,2", "--seeds", "2",
        "--concurrency", "4", "--out", str(out), "--traces", "0",
    ]  # fmt: skip
    env = {**os.environ, "PIVOT_CACHE": str(tmp_path / "c.sqlite")}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = out / "results.sqlite"
    deadline = time.time() + 60
    done = 0
    while time.time() < deadline and done < 10:
        time.sleep(0.05)
        if db.exists():
            with sqlite3.connect(db) as c:
                try:
                    done = c.execute("SELECT COUNT(*) FROM results").fetchone()[0]
                except sqlite3.OperationalError:
                    done = 0
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(db) as c:
        before = dict(c.execute("SELECT example || config || seed, finished FROM results"))
    total = 18 * 2 * 2
    assert 10 <= len(before) < total  # killed part-way
    resumed = subprocess.run([*args, "--resume"], env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    with sqlite3.connect(db) as c:
        after = dict(c.execute("SELECT example || config || seed, finished FROM results"))
    assert len(after) == total  # nothing lost
    assert all(after[k] == v for k, v in before.items())  # nothing finished was run again


def test_ray_executor_with_a_local_instance_matches_the_local_one(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    from pivot_vlm.datasets import load_dataset
    from pivot_vlm.evaluation.ray_executor import RayExecutor

    m = manifest(tmp_path, n=4)
    grid = expand_grid(["method=pivot,random", "iterations=2"])
    pixels = {}
    for name, executor in (
        ("local", None),
        ("ray", RayExecutor("sim:default", init_kwargs={"num_cpus": 1})),
    ):
        try:
            with ResultStore(tmp_path / f"{name}.sqlite") as store:
                evaluate(
                    load_dataset(str(m)),
                    grid,
                    SpecSource("sim:default"),
                    store,
                    seeds=(0, 1),
                    concurrency=4,
                    total_examples=4,
                    executor=executor,
                )
                assert store.count("ok") == 4 * 2 * 2
                pixels[name] = {
                    (r["example"], r["config"], r["seed"]): r["prediction"]["pixel"]
                    for r in store.rows()
                }
        finally:
            if executor is not None:
                ray.shutdown()
    assert pixels["ray"] == pixels["local"]  # each reply is a function of seed and request


def test_a_reply_without_a_point_is_a_scored_miss_not_an_error(tmp_path: Path) -> None:
    from pivot_vlm.vlm.scripted import ScriptedVLM

    class Shrugs:
        simulated = False

        def for_example(self, example: Example, seed: int, judge: object) -> ScriptedVLM:
            return ScriptedVLM(["I can't see it, sorry."])

    blank = lambda: Image.new("RGB", (100, 100))  # noqa: E731
    ex = [Example("a", "the box", BoxTarget(0, 0, 50, 50), image=blank)]
    with ResultStore(tmp_path / "r.sqlite") as store:
        evaluate(ex, expand_grid(["method=direct,text"]), Shrugs(), store)
        rows = list(store.rows())
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert all(r["metrics"]["accuracy"] == 0.0 for r in rows)


def test_a_prompt_file_in_the_grid_counts_by_its_contents(tmp_path: Path) -> None:
    from pivot_vlm.prompting.templates import get_template

    t = get_template("refcoco")
    path = tmp_path / "mine.json"
    fields = ("name", "preamble", "task", "answer_format", "ranking")
    path.write_text(json.dumps({k: getattr(t, k) for k in fields} | {"name": "mine"}))
    (mine,) = expand_grid([f"prompt={path}"])
    assert mine.pivot_config(0).template().name == "mine"
    before = mine.key
    path.write_text(path.read_text().replace("numbered circles", "numbered dots"))
    (edited,) = expand_grid([f"prompt={path}"])
    assert edited.key != before  # an edited template is not resumed as the old one


def test_reference_action_targets_are_scored_by_cosine(tmp_path: Path) -> None:
    """The offline-manipulation shape: arrows from the bottom centre, a reference (dx, dy)."""
    Image.new("RGB", (320, 240), (120, 140, 160)).save(tmp_path / "a.png")
    rows = [
        {"id": "up-right", "image": "a.png", "instruction": "Move to the cup.",
         "action": [60.0, -90.0], "meta": {"space": "arrow", "origin": "bottom"}},
        {"id": "left", "image": "a.png", "instruction": "Move to the bowl.",
         "action": [-100.0, -20.0], "meta": {"space": "arrow", "origin": "bottom"}},
    ]  # fmt: skip
    m = tmp_path / "m.jsonl"
    m.write_text("".join(json.dumps(r) + "\n" for r in rows))
    from pivot_vlm.datasets import ActionTarget, load_dataset

    examples = list(load_dataset(str(m)))
    assert examples[0].target == ActionTarget((60.0, -90.0))
    with ResultStore(tmp_path / "r.sqlite") as store:
        grid = expand_grid(["method=pivot,random"])
        evaluate(examples, grid, SpecSource("sim:perfect"), store, seeds=(0, 1))
        by = {s.settings["method"]: s for s in summarize(store)}
    assert by["pivot"].metrics["cosine"].mean > 0.95  # aims the way the reference goes
    assert by["pivot"].metrics["cosine"].mean > by["random"].metrics["cosine"].mean + 0.3
    assert "accuracy" not in by["pivot"].metrics  # no region, no tolerance: undefined
