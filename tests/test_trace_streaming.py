"""A run writing a folder keeps its calls on disk: trace.json is written and read one call at a
time, yet it is the same file, the same report, and ``result.trace`` still lists every call."""

from __future__ import annotations

import asyncio
import copy
import io
import json
import pickle
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pivot_vlm import PivotConfig, PivotError, PivotResult, PointJudge, SimVLM, Usage, run
from pivot_vlm.engine.runner import arun
from pivot_vlm.trace import reading, spool
from pivot_vlm.trace.call import CallRecord
from pivot_vlm.trace.reading import TraceScan, load_trace, scan_trace
from pivot_vlm.trace.records import trace_text
from pivot_vlm.trace.report import render_report, write_report
from pivot_vlm.trace.schema import CALL_LISTS
from pivot_vlm.trace.spool import CallList

# all three call lists used: a direct guess first, then the iterations, then the aggregation
CONFIG = PivotConfig(iterations=3, parallel=3, init="direct", aggregate="vlm", seed=4)


def _run(photo: Path, out: Path | None, config: PivotConfig = CONFIG) -> PivotResult:
    return run(photo, "x", SimVLM(PointJudge(60, 60), seed=1), config=config, out_dir=out)


def test_the_streamed_trace_json_is_what_json_dumps_of_to_dict_gives(
    photo: Path, tmp_path: Path
) -> None:
    result = _run(photo, tmp_path)
    trace = result.trace
    assert all(isinstance(getattr(trace, k), CallList) for k in CALL_LISTS)
    assert [len(trace.init_calls), len(trace.aggregation_calls)] == [1, 1]
    text = (tmp_path / "trace.json").read_text(encoding="utf-8")
    assert text == trace_text(trace.to_dict())
    assert load_trace(tmp_path) == json.loads(text)
    lines = [json.loads(t.rstrip(",")) for t in text.splitlines() if t.startswith("  {")]
    assert lines == [c for k in CALL_LISTS for c in json.loads(text)[k]]  # a call a line
    assert len(lines) == trace.calls == 11
    trace.write_json(tmp_path, compact=True)  # the live form: one line
    assert (tmp_path / "trace.json").read_text() == json.dumps(trace.to_dict())
    in_memory = _run(photo, None).trace  # no folder: plain lists, the same writer
    assert isinstance(in_memory.iterations, list)
    written = in_memory.write(tmp_path / "copy").read_text()
    assert written == trace_text(in_memory.to_dict())


def test_result_trace_lists_every_call_as_a_run_without_a_folder_would(
    photo: Path, tmp_path: Path
) -> None:
    on_disk, in_memory = _run(photo, tmp_path).trace, _run(photo, None).trace
    assert on_disk.calls == in_memory.calls == 1 + 9 + 1
    assert len(on_disk.records) == on_disk.calls and on_disk.records[0].stage == "init"
    assert on_disk.records[-1].stage == "aggregate" and on_disk.records[-11].stage == "init"

    def call(r: CallRecord) -> tuple[str, int, int]:
        return (r.stage, -1 if r.instance is None else r.instance, r.index)

    # the same calls, matched by stage, instance and index (the order they come back may vary)
    pairs = zip(sorted(on_disk.records, key=call), sorted(in_memory.records, key=call), strict=True)
    for a, b in pairs:
        assert a.marks == b.marks  # exact, not as rounded in trace.json
        assert np.array_equal(a.actions, b.actions) and a.distribution == b.distribution
        for name in ("prompt", "response", "selected", "usage", "instance", "index", "view"):
            assert getattr(a, name) == getattr(b, name)
        assert (a.best, a.answer, a.stage, a.shortfall) == (b.best, b.answer, b.stage, b.shortfall)
        assert a.image == b"" and a.image_file == b.image_name  # the image is a file
    assert on_disk.usage == in_memory.usage
    its = on_disk.iterations
    indexes = [r.index for r in its]
    assert [r.index for r in its[-3:]] == [r.index for r in list(its)[-3:]] == indexes[-3:]
    assert [r.index for r in its[1:7:2]] == indexes[1:7:2]
    first, *_ = its
    assert first.request_sha256 == its[0].request_sha256 == its[-9].request_sha256
    with pytest.raises(IndexError):
        its[9]
    assert on_disk.aggregation_calls != [] and on_disk.iterations[9:] == []
    assert len(on_disk.init_calls + on_disk.iterations) == 10
    for copied in (copy.deepcopy(its), pickle.loads(pickle.dumps(its))):
        assert isinstance(copied, list) and [r.response for r in copied] == [
            r.response for r in its
        ]


def test_kept_json_reads_back_as_each_records_dict_whatever_befell_it(
    photo: Path, tmp_path: Path
) -> None:
    records = list(_run(photo, None).trace.iterations)
    calls = CallList(spool.Spool(tmp_path))
    for r in records[:3]:
        calls.append(r)  # before any JSON is kept
    calls.keep_json()
    calls.append(records[3])
    assert [json.loads(t) for t in calls.texts()] == [r.to_dict() for r in records[:4]]
    calls.keep_json(False)
    calls.append(records[4])
    calls.keep_json()
    assert [json.loads(t) for t in calls.texts()] == [r.to_dict() for r in records[:5]]
    assert calls._json is not None
    calls._json.close()  # the kept JSON's file fails, as a full disk would make it
    with pytest.raises(ValueError):
        calls.append(records[5])
    calls.append(records[6])
    expected = [r.to_dict() for r in records[:7]]  # the failed one's record is in
    assert [json.loads(t) for t in calls.texts()] == expected  # from the records: no JSON kept now
    out = io.BytesIO()
    calls.write_compact(out)  # keeps it again, from every record, in order
    assert (
        json.loads(b"[" + out.getvalue() + b"]")
        == expected
        == [json.loads(t) for t in calls.texts()]
    )


def test_the_calls_stay_readable_when_the_folder_is_gone(photo: Path, tmp_path: Path) -> None:
    result = _run(photo, tmp_path / "gone")
    shutil.rmtree(tmp_path / "gone")
    assert sorted(r.index for r in result.trace.iterations) == [0, 0, 0, 1, 1, 1, 2, 2, 2]


def test_a_live_trace_is_valid_and_complete_after_every_call(photo: Path, tmp_path: Path) -> None:
    seen: list[str] = []

    def check(record: CallRecord) -> None:
        seen.append(record.request_sha256)
        data = load_trace(tmp_path)  # after each call: a whole, valid trace.json with it
        calls = [c for k in ("init_calls", "iterations", "aggregation_calls") for c in data[k]]
        assert data["calls"] == len(calls) >= len(seen)  # a later call may be in already
        assert set(seen) <= {c["request_sha256"] for c in calls}
        assert data["usage"]["input_tokens"] == sum(c["usage"]["input_tokens"] for c in calls)

    vlm = SimVLM(PointJudge(60, 60), seed=1)
    result = asyncio.run(
        arun(photo, "x", vlm, config=CONFIG, out_dir=tmp_path, on_call=check, live_trace=True)
    )
    assert len(seen) == result.calls == 11
    assert (tmp_path / "trace.json").read_text() == trace_text(result.trace.to_dict())


def test_the_report_of_a_long_run_read_call_by_call_is_the_whole_files(
    photo: Path, tmp_path: Path
) -> None:
    config = PivotConfig(iterations=13, parallel=4, aggregate="vlm")  # > EMBED_LIMIT
    result = _run(photo, tmp_path, config)
    html = result.report_path.read_text(encoding="utf-8")
    assert html == render_report(load_trace(tmp_path), tmp_path)
    assert html.count('class="cell card brief"') == 4 * 12
    assert write_report(tmp_path).read_text(encoding="utf-8") == html


def test_scanning_a_trace_reads_its_fields_and_calls_as_load_trace_does(
    photo: Path, tmp_path: Path
) -> None:
    _run(photo, tmp_path)
    data = load_trace(tmp_path)
    with scan_trace(tmp_path) as scan:
        assert scan.fields == {k: v for k, v in data.items() if k not in CALL_LISTS}
        assert scan.counts == {k: len(data[k]) for k in CALL_LISTS}
        assert list(scan.calls()) == [(k, c) for k in CALL_LISTS for c in data[k]]
        assert list(scan.calls()) == [(k, c) for k in CALL_LISTS for c in data[k]]  # again


@pytest.mark.parametrize(
    "text",
    [
        "",
        "{",
        '{"schema": "pivot-vlm/trace/v1",}',
        '{"schema": "pivot-vlm/trace/v1"} {}',
        '{"schema": "other"}',
        '{"schema": "pivot-vlm/trace/v1", "iterations": [{"index": "0"}]}',
        '{"schema": "pivot-vlm/trace/v1", "iterations": [1]}',
        '{"schema": "pivot-vlm/trace/v1", "calls": "many"}',
        '{"schema": "pivot-vlm/trace/v1", "iterations": 5}',
        "[1, 2]",
    ],
)
def test_a_bad_trace_fails_to_scan_with_load_traces_error(tmp_path: Path, text: str) -> None:
    (tmp_path / "trace.json").write_text(text)
    with pytest.raises(PivotError) as loading:
        load_trace(tmp_path)
    with pytest.raises(PivotError) as scanning:
        scan_trace(tmp_path)
    assert str(scanning.value) == str(loading.value)


def test_a_repeated_field_is_read_as_json_loads_reads_it(tmp_path: Path) -> None:
    (tmp_path / "trace.json").write_text(
        '{"schema": "pivot-vlm/trace/v1", "iterations": [{"index": 0}], "calls": 1,'
        ' "iterations": [{"index": 1}, {"index": 2}], "calls": 2}'
    )
    with scan_trace(tmp_path) as scan:
        assert scan.fields["calls"] == 2 and scan.counts["iterations"] == 2
        assert [c["index"] for _, c in scan.calls()] == [1, 2]


class _Trickle(io.StringIO):
    """A file that gives at most ``n`` characters a read: every value crosses a boundary."""

    def __init__(self, text: str, n: int) -> None:
        super().__init__(text)
        self.n = n

    def read(self, size: int | None = -1) -> str:
        return super().read(self.n if size is None or size < 0 else min(size, self.n))


@pytest.mark.parametrize("n", [1, 2, 5, 1 << 16])
def test_values_split_across_reads_are_read_whole(n: int) -> None:
    doc = {
        "wall_s": 12.5,
        "iterations": [{"x": -1.25e-7, "y": [1, 22, 333]}, {"s": 'é"\\\n'}],
        "calls": 123456,
        "init_calls": [],
        "answer": None,
        "flag": True,
        "nan": float("nan"),
    }
    for indent in (None, 1):
        text = json.dumps(doc, indent=indent)
        events = list(reading._JSONStream(_Trickle(text, n)).events())
        fields = {k: v for kind, k, v in events if kind == "field"}
        calls = [v for kind, _, v in events if kind == "call"]
        assert calls == doc["iterations"] and fields["calls"] == 123456
        assert fields["wall_s"] == 12.5 and fields["flag"] is True and np.isnan(fields["nan"])


def test_old_traces_give_their_descriptors_back_and_keep_their_calls(
    photo: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(spool, "_OPEN_SPOOLS", 2)
    config = PivotConfig(iterations=2, parallel=2)
    results = [_run(photo, tmp_path / str(i), config) for i in range(4)]
    spools = [r.trace.iterations._spool for r in results]  # type: ignore[attr-defined]
    assert [s.closed for s in spools] == [True, True, False, False]
    for r in results:  # the closed ones were read into memory first
        assert sorted(c.index for c in r.trace.iterations) == [0, 0, 1, 1]
        assert r.trace.usage == sum((c.usage for c in r.trace.records), start=Usage())


def test_a_trace_written_elsewhere_takes_its_calls_and_images_along(
    photo: Path, tmp_path: Path
) -> None:
    result = _run(photo, tmp_path / "a")
    path = result.trace.write(tmp_path / "b")
    data = load_trace(path)
    assert data["calls"] == 11 and data == load_trace(tmp_path / "a")
    for part in CALL_LISTS:
        assert all((tmp_path / "b" / c["image"]).is_file() for c in data[part])


def test_a_report_that_cannot_be_finished_leaves_the_old_one(
    photo: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result = _run(photo, tmp_path)
    before = result.report_path.read_bytes()

    def broken(self: TraceScan) -> Iterator[tuple[str, dict[str, Any]]]:
        raise PivotError("cannot read trace: changed under us")
        yield

    monkeypatch.setattr(TraceScan, "calls", broken)
    with pytest.raises(PivotError, match="changed under us"):
        write_report(tmp_path)
    assert result.report_path.read_bytes() == before and not list(tmp_path.glob("*.tmp"))
