"""Whatever a run writes stays a usable size: the report of a long run embeds only the last
iteration per instance, and a prompt template cannot expand past its limit."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from pivot_vlm import ConfigError, PivotConfig, PointJudge, SimVLM, run
from pivot_vlm.prompting.templates import MAX_PROMPT_CHARS, get_template
from pivot_vlm.trace.reading import load_trace
from pivot_vlm.trace.report import EMBED_LIMIT, render_report


def test_a_long_runs_report_embeds_only_each_instances_last_iteration(
    photo: Path, tmp_path: Path
) -> None:
    config = PivotConfig(iterations=20, parallel=4)
    assert 20 * 4 > EMBED_LIMIT
    result = run(photo, "x", SimVLM(PointJudge(60, 60), "default"), config=config, out_dir=tmp_path)
    html = result.report_path.read_text()
    embedded = html.count("data:image/jpeg;base64,")
    assert embedded == 4 + 1  # each instance's last iteration and the answer
    assert html.count('class="cell card brief"') == 4 * 19  # the others, linked
    for record in load_trace(tmp_path)["iterations"]:
        assert f'href="{record["image"]}"' in html  # every call's image is one click away
    # the same trace under the limit is shown in full
    full = render_report(load_trace(tmp_path), tmp_path, embed_limit=80)
    assert full.count("data:image/jpeg;base64,") == 80 + 1
    assert len(html) < len(full) / 3


def test_each_calls_image_is_on_disk_not_in_memory(photo: Path, tmp_path: Path) -> None:
    result = run(photo, "x", SimVLM(PointJudge(60, 60)), out_dir=tmp_path)
    assert all(r.image == b"" and (tmp_path / r.image_name).is_file() for r in result.trace.records)
    in_memory = run(photo, "x", SimVLM(PointJudge(60, 60)))  # no folder: kept for the caller
    assert all(r.image[:2] == b"\xff\xd8" for r in in_memory.trace.records)


@pytest.mark.parametrize(
    "text",
    ["{instruction:>300000000}", "{k:>70000}", "{instruction:.99999999999}{labels:^999999}"],
)
def test_a_template_that_expands_past_the_limit_is_refused_before_any_call(text: str) -> None:
    template = replace(get_template("default"), name="huge", task=text)
    with pytest.raises(ConfigError, match="prompt"):
        PivotConfig(prompt=template)
    assert MAX_PROMPT_CHARS == 65536


def test_a_long_instruction_is_refused_with_one_line() -> None:
    with pytest.raises(ConfigError, match="over the 65536-character limit"):
        get_template("default").render("x" * 70_000, k=3, labels=range(1, 11))
