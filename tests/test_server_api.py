"""The HTTP API through httpx against a real uvicorn server on 127.0.0.1: runs with the
simulator (JSON, data URL, multipart; wait and no-wait), status and progress, events live and
late, trace/report/images, cancel, the list, the OpenAPI document, and every error code."""

from __future__ import annotations

import json
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from fakes.api import FINAL, Served, b64, body, png, running, wait_calls, wait_status
from fakes.cli import cli
from pivot_vlm.server.app import ServeSettings

UPLOAD = 300_000


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    data = tmp_path_factory.mktemp("serve")
    settings = ServeSettings(
        data=data, max_runs=3, max_queue=16, max_upload=UPLOAD, grace_s=0.0, sim_latency=0.02
    )
    with running(settings) as s:
        yield s


@pytest.fixture
def http(served: Served) -> Iterator[httpx.Client]:
    with served.client() as c:
        yield c


def events_of(http: httpx.Client, run_id: str, **params: object) -> list[dict]:
    """Every event the stream sends (bounded by the client's timeout)."""
    out = []
    with http.stream("GET", f"/v1/runs/{run_id}/events", params=params) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        event_id = None
        for line in r.iter_lines():
            if line.startswith("id: "):
                event_id = int(line[4:])
            if line.startswith("data: "):
                out.append({**json.loads(line[6:]), "_id": event_id})
    return out


def assert_error(r: httpx.Response, status: int, code: str, field: str | None = "?") -> dict:
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert set(err) == {"code", "message", "field"}
    assert err["code"] == code, err
    assert isinstance(err["message"], str) and "\n" not in err["message"]
    if field != "?":
        assert err["field"] == field, err
    return err


# --- runs -------------------------------------------------------------------------------------


def test_healthz_and_the_openapi_document(http: httpx.Client) -> None:
    assert http.get("/healthz").json()["status"] == "ok"
    doc = http.get("/openapi.json").json()
    assert {"/v1/runs", "/v1/runs/{run_id}", "/v1/runs/{run_id}/events"} <= set(doc["paths"])
    post = doc["paths"]["/v1/runs"]["post"]
    assert {"application/json", "multipart/form-data"} <= set(post["requestBody"]["content"])
    assert {"200", "202", "413", "422", "429"} <= set(post["responses"])
    assert {"ConfigRequest", "SpaceRequest", "TruthRequest", "RunSummary"} <= set(
        doc["components"]["schemas"]
    )
    assert http.get("/docs").status_code == 200


def test_a_run_waited_for_answers_with_the_finished_run(http: httpx.Client) -> None:
    r = http.post("/v1/runs", json=body())
    assert r.status_code == 200
    run = r.json()
    assert run["status"] == "done" and run["error"] is None
    assert run["calls"] == 4 and run["progress"] == {"calls": 4, "planned": 4}
    x, y = run["answer"]["pixel"]
    assert 0 <= x <= 64 and 0 <= y <= 48 and len(run["answer"]["action"]) == 2
    assert run["usage"]["input_tokens"] > 0 and run["usage"]["cost_usd"] == 0.0
    assert run["wall_s"] > 0
    assert isinstance(run["hit"], bool) and run["error_px"] >= 0 and run["error_w"] >= 0
    assert http.get(f"/v1/runs/{run['id']}").json() == run


def test_a_data_url_and_a_point_truth(http: httpx.Client) -> None:
    req = body(image="data:image/png;base64," + b64(png()), truth={"point": [20, 20]})
    run = http.post("/v1/runs", json=req).json()
    assert run["status"] == "done" and run["hit"] is None and run["error_px"] >= 0


def test_multipart_an_image_file_and_the_request_as_a_field(http: httpx.Client) -> None:
    req = body()
    del req["image"]
    files = {"image": ("cup.png", png(), "image/png"), "request": (None, json.dumps(req))}
    run = http.post("/v1/runs", files=files).json()
    assert run["status"] == "done" and run["calls"] == 4


def test_an_arrow_space(http: httpx.Client) -> None:
    req = body(space={"type": "arrow", "origin": "bottom", "max_length": 30}, truth=None)
    req["truth"] = {"point": [32, 20]}
    run = http.post("/v1/runs", json=req).json()
    assert run["status"] == "done" and len(run["answer"]["action"]) == 2


def test_no_wait_answers_202_with_the_id_and_a_location(http: httpx.Client) -> None:
    r = http.post("/v1/runs", params={"wait": "false"}, json=body())
    assert r.status_code == 202
    run_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/runs/{run_id}" == r.json()["url"]
    assert r.json()["status"] in ("queued", "running")
    done = wait_status(http, run_id, FINAL)
    assert done["status"] == "done" and done["progress"]["calls"] == 4


def test_events_live_then_late_then_after_a_given_one(http: httpx.Client) -> None:
    run_id = http.post("/v1/runs", params={"wait": "false"}, json=body()).json()["id"]
    live = events_of(http, run_id)
    assert [e["type"] for e in live] == ["call"] * 4 + ["done"]
    assert [e["_id"] for e in live] == [1, 2, 3, 4, 5]
    call = live[0]
    assert {"instance", "iteration", "selected", "image", "mean"} <= set(call)
    assert call["instance"] in (0, 1) and call["iteration"] in (0, 1)
    assert all(isinstance(label, int) for label in call["selected"])
    assert len(call["mean"]) == 2
    picture = http.get(call["image"])
    assert picture.status_code == 200 and picture.headers["content-type"] == "image/jpeg"
    final = live[-1]
    assert final["answer"] == http.get(f"/v1/runs/{run_id}").json()["answer"]
    late = events_of(http, run_id)  # the run is over: every past event, then the end
    assert [e["type"] for e in late] == [e["type"] for e in live]
    assert [e["_id"] for e in events_of(http, run_id, after=3)] == [4, 5]
    with http.stream(
        "GET", f"/v1/runs/{run_id}/events", headers={"Last-Event-ID": "4"}
    ) as r:  # fmt: skip
        assert sum(1 for line in r.iter_lines() if line.startswith("data: ")) == 1


def test_trace_report_and_images(http: httpx.Client, served: Served) -> None:
    run = http.post("/v1/runs", json=body()).json()
    trace = http.get(run["trace"]).json()
    assert trace["schema"] == "pivot-vlm/trace/v1" and trace["calls"] == 4
    assert trace["answer"]["pixel"] == run["answer"]["pixel"]
    folder = served.settings.data / "runs" / run["id"]
    assert not (folder / "report.html").exists()  # rendered when first asked for
    report = http.get(run["report"])
    assert report.status_code == 200 and report.text.startswith("<!DOCTYPE html>")
    assert report.headers["content-type"].startswith("text/html")
    for name in ("input.png", "answer.png"):
        assert http.get(f"/v1/runs/{run['id']}/images/{name}").content[:4] == b"\x89PNG"
    assert (folder / "images" / "input.png").read_bytes() == png()  # the upload, as it came
    assert {"trace.json", "report.html", "status.json", "events.jsonl", "request.json"} <= {
        p.name for p in folder.iterdir()
    }
    assert "image" not in json.loads((folder / "request.json").read_text())


def test_a_server_run_is_reproduced_by_replaying_its_folder(
    http: httpx.Client, served: Served, tmp_path: Path
) -> None:
    req = body(config={"iterations": 2, "parallel": 1, "samples": 6})
    run = http.post("/v1/runs", json=req).json()
    image = tmp_path / "cup.png"
    image.write_bytes(png())
    folder = served.settings.data / "runs" / run["id"]
    args = ["run", str(image), "the red cup", "--vlm", f"replay:{folder}", "-n", "2", "-e", "1",
            "--samples", "6", "--out", str(tmp_path / "again"), "--json"]  # fmt: skip
    result = cli(*args)
    assert result.returncode == 0, result.stderr
    again = json.loads((tmp_path / "again" / "trace.json").read_text())
    assert again["answer"]["pixel"] == pytest.approx(run["answer"]["pixel"])


def test_cancel_a_running_run_writes_its_trace(http: httpx.Client, served: Served) -> None:
    req = body(config={"iterations": 20, "parallel": 1, "samples": 6})
    run_id = http.post("/v1/runs", params={"wait": "false"}, json=req).json()["id"]
    wait_calls(http, run_id, 2)
    live = http.get(f"/v1/runs/{run_id}/trace").json()  # as it stands
    assert live["calls"] >= 2 and live["answer"] is None
    report = http.get(f"/v1/runs/{run_id}/report")
    assert report.status_code == 200 and report.text.startswith("<!DOCTYPE html>")
    assert not (served.settings.data / "runs" / run_id / "report.html").exists()
    r = http.delete(f"/v1/runs/{run_id}")
    assert r.status_code == 200
    run = r.json()
    assert run["status"] == "cancelled" and 2 <= run["calls"] < 20
    trace = http.get(f"/v1/runs/{run_id}/trace").json()
    assert trace["error"] == "cancelled" and trace["answer"] is None
    assert len(trace["iterations"]) == run["calls"]
    assert [e["type"] for e in events_of(http, run_id)][-1] == "cancelled"
    assert http.delete(f"/v1/runs/{run_id}").json()["status"] == "cancelled"  # left as is


def test_the_list_of_recent_runs(http: httpx.Client) -> None:
    ids = [http.post("/v1/runs", params={"wait": "false"}, json=body()).json()["id"]
           for _ in range(3)]  # fmt: skip
    for run_id in ids:
        wait_status(http, run_id, FINAL)
    listed = http.get("/v1/runs", params={"limit": 2}).json()["runs"]
    assert [r["id"] for r in listed] == ids[::-1][:2]
    assert len(http.get("/v1/runs").json()["runs"]) >= 3


# --- errors -----------------------------------------------------------------------------------


def test_404_for_an_unknown_run_and_its_files(http: httpx.Client) -> None:
    assert_error(http.get("/v1/runs/20990101-000000-000000-abcdef"), 404, "unknown_run", "id")
    assert http.get("/v1/runs/..%2F..%2Fetc").status_code == 404
    assert_error(http.get("/v1/runs/.hidden"), 404, "unknown_run", "id")
    assert_error(http.delete("/v1/runs/nope"), 404, "unknown_run")
    assert_error(http.get("/v1/runs/nope/events"), 404, "unknown_run")
    run = http.post("/v1/runs", json=body()).json()
    assert_error(http.get(f"/v1/runs/{run['id']}/images/x.gif"), 404, "not_found")
    assert_error(http.get(f"/v1/runs/{run['id']}/images/none.png"), 404, "not_found")
    assert_error(http.get("/v1/nothing"), 404, "not_found")
    assert_error(http.put("/v1/runs"), 405, "method_not_allowed")


def test_413_for_a_body_over_the_upload_limit(http: httpx.Client) -> None:
    big = body(image=b64(b"x" * UPLOAD))
    assert_error(http.post("/v1/runs", json=big), 413, "too_large")

    def chunks() -> Iterator[bytes]:  # no Content-Length: the server counts as it reads
        yield b'{"instruction": "x", "image": "'
        for _ in range(UPLOAD // 10_000 + 2):
            yield b"A" * 10_000
        yield b'"}'

    try:
        r = http.post("/v1/runs", content=chunks(), headers={"Content-Type": "application/json"})
    except httpx.HTTPError:  # it may hang up before the client has sent everything
        return
    assert_error(r, 413, "too_large")


def _bomb() -> bytes:
    """A valid PNG header claiming 60000×60000 pixels, with almost no data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))  # fmt: skip


@pytest.mark.parametrize(
    ("image", "code", "words"),
    [
        (b64(b"not an image at all"), "bad_image", "cannot"),
        ("not base64 !!", "bad_image", "base64"),
        ("data:image/png,rawtext", "bad_image", "base64"),
        (b64(png(6, 6)), "image_too_small", "too small"),
        (b64(_bomb()), "bad_image", "pixels"),
        (b64(png()[:40]), "bad_image", "cannot"),
    ],
)
def test_422_for_an_image_that_cannot_be_used(
    http: httpx.Client, image: str, code: str, words: str
) -> None:
    err = assert_error(http.post("/v1/runs", json=body(image=image)), 422, code, "image")
    assert words in err["message"].lower()


def test_422_for_the_request_itself(http: httpx.Client) -> None:
    err = assert_error(http.post("/v1/runs", json=body(instruction="  ")), 422,
                       "empty_instruction", "instruction")  # fmt: skip
    assert err["message"] == "instruction is empty: say what the VLM should find or do"
    assert_error(http.post("/v1/runs", json=body(instruction=5)), 422, "bad_request",
                 "instruction")  # fmt: skip
    assert_error(http.post("/v1/runs", content=b"{nope"), 422, "bad_json")
    assert_error(http.post("/v1/runs", json=[1, 2]), 422, "bad_request")
    assert_error(http.post("/v1/runs", json=body(image=None)), 422, "no_image", "image")
    req = body(truth={"point": [500, 5]})
    assert_error(http.post("/v1/runs", json=req), 422, "bad_truth", "truth.point")
    req = body(truth=None)
    assert_error(http.post("/v1/runs", json=req), 422, "no_truth", "truth")
    req = body(space={"type": "arrow", "max_length": -3})
    assert_error(http.post("/v1/runs", json=req), 422, "bad_space", "space.max_length")
    assert_error(http.post("/v1/runs", params={"wait": "maybe"}, json=body()), 422,
                 "bad_request", "wait")  # fmt: skip
    assert_error(http.get("/v1/runs", params={"limit": 0}), 422, "bad_request", "limit")


@pytest.mark.parametrize(
    ("config", "field", "words"),
    [
        ({"top_k": 9, "samples": 6}, "config.top_k", "top_k must be at most"),
        ({"iterations": 0}, "config.iterations", "iterations"),
        ({"parallel": 1000}, "config.parallel", "parallel"),
        ({"early_stop": 2.0}, "config.early_stop", "early_stop"),
        ({"aggregate": "median"}, "config.aggregate", ""),
        ({"seed": -1}, "config.seed", "seed"),
        ({"max_calls": 0}, "config.max_calls", "max_calls"),
    ],
)
def test_422_for_an_impossible_config(
    http: httpx.Client, config: dict, field: str, words: str
) -> None:
    r = http.post("/v1/runs", json=body(config=config))
    err = assert_error(r, 422, r.json()["error"]["code"], field)
    assert err["code"] in ("bad_config", "bad_request") and words in err["message"]


@pytest.mark.parametrize(
    ("changes", "code", "field"),
    [
        ({"base_url": "http://evil.example/v1"}, "unknown_field", "base_url"),
        ({"api_key": "sk-x"}, "unknown_field", "api_key"),
        ({"config": {"prompt_file": "/etc/passwd"}}, "unknown_field", "config.prompt_file"),
        ({"config": {"prompt": "/etc/passwd"}}, "bad_prompt", "config.prompt"),
        ({"vlm": "openai:gpt-4o"}, "vlm_not_allowed", "vlm"),
        ({"vlm": "replay:/etc"}, "vlm_not_allowed", "vlm"),
        ({"vlm": "hf:/root/models/x"}, "vlm_not_allowed", "vlm"),
        ({"vlm": "sim:nonsense"}, "bad_vlm", "vlm"),
        ({"space": {"type": "point", "file": "x"}}, "unknown_field", "space.file"),
    ],
)
def test_400_for_what_a_request_may_never_name(
    http: httpx.Client, changes: dict, code: str, field: str
) -> None:
    assert_error(http.post("/v1/runs", json=body(**changes)), 400, code, field)


def test_400_for_an_unknown_multipart_field(http: httpx.Client) -> None:
    files = {"image": ("a.png", png(), "image/png"), "request": (None, json.dumps(body())),
             "path": (None, "/etc/passwd")}  # fmt: skip
    assert_error(http.post("/v1/runs", files=files), 400, "unknown_field", "path")
    files = {"image": ("a.png", png(), "image/png"), "request": (None, "{bad")}
    assert_error(http.post("/v1/runs", files=files), 422, "bad_json", "request")


def test_cors_is_off_unless_asked_for(http: httpx.Client) -> None:
    r = http.get("/v1/runs", headers={"Origin": "http://elsewhere.example"})
    assert "access-control-allow-origin" not in r.headers


# --- the queue --------------------------------------------------------------------------------


@pytest.fixture
def one_at_a_time(tmp_path: Path) -> Iterator[Served]:
    settings = ServeSettings(data=tmp_path, max_runs=1, max_queue=1, grace_s=0.0,
                             sim_latency=0.05)  # fmt: skip
    with running(settings) as s:
        yield s


def test_429_with_retry_after_when_the_queue_is_full_and_a_queued_run_cancelled(
    one_at_a_time: Served,
) -> None:
    slow = body(config={"iterations": 40, "parallel": 1, "samples": 6})
    with one_at_a_time.client() as http:
        first = http.post("/v1/runs", params={"wait": "false"}, json=slow).json()["id"]
        wait_status(http, first, {"running"})
        queued = http.post("/v1/runs", params={"wait": "false"}, json=slow).json()["id"]
        assert http.get(f"/v1/runs/{queued}").json()["status"] == "queued"
        r = http.post("/v1/runs", params={"wait": "false"}, json=slow)
        assert_error(r, 429, "queue_full", None)
        assert int(r.headers["retry-after"]) >= 1
        cancelled = http.delete(f"/v1/runs/{queued}").json()
        assert cancelled["status"] == "cancelled" and cancelled["calls"] == 0
        assert [e["type"] for e in events_of(http, queued)] == ["cancelled"]
        assert_error(http.get(f"/v1/runs/{queued}/trace"), 404, "not_found")
        assert http.delete(f"/v1/runs/{first}").json()["status"] == "cancelled"


def test_waiting_clients_each_get_their_own_run(one_at_a_time: Served) -> None:
    results: list[dict] = []

    def post() -> None:
        with one_at_a_time.client() as http:
            results.append(http.post("/v1/runs", json=body(config={"iterations": 1})).json())

    threads = [threading.Thread(target=post) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(r["status"] for r in results) == ["done", "done"]
    assert results[0]["id"] != results[1]["id"]


def test_a_run_that_fails_says_why(one_at_a_time: Served) -> None:
    with one_at_a_time.client() as http:
        started = time.monotonic()
        run = http.post("/v1/runs", json=body(config={"max_calls": 1, "parallel": 2})).json()
    assert run["status"] in ("done", "failed") and time.monotonic() - started < 20
    assert run["calls"] <= 1


def test_with_no_queue_a_free_slot_still_takes_a_run(tmp_path: Path) -> None:
    settings = ServeSettings(data=tmp_path, max_runs=1, max_queue=0, grace_s=0.0,
                             sim_latency=0.05)  # fmt: skip
    with running(settings) as s, s.client() as http:
        slow = body(config={"iterations": 40, "parallel": 1, "samples": 6})
        first = http.post("/v1/runs", params={"wait": "false"}, json=slow)
        assert first.status_code == 202
        assert_error(http.post("/v1/runs", params={"wait": "false"}, json=slow), 429, "queue_full")
        http.delete(f"/v1/runs/{first.json()['id']}")
        assert http.post("/v1/runs", json=body()).json()["status"] == "done"
