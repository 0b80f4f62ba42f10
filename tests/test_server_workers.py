"""Runs in worker processes (``--workers``, or ``PIVOT_SERVE_WORKERS``): the same answers,
events and folders as runs in the server process, cancellation and SIGTERM with traces
written, no process left behind when the server is killed."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import httpx

from fakes.api import FINAL, Process, body, start_process, wait_calls, wait_status
from fakes.cli import cli
from pivot_vlm.server.workers import WORKERS_ENV

SLOW = {"iterations": 80, "parallel": 1, "samples": 6}
TWO = {WORKERS_ENV: "2"}


def _workers(server: Process, timeout_s: float = 20.0) -> list[int]:
    """The server's worker processes once /healthz says both are ready."""
    pid, deadline = server.proc.pid, time.monotonic() + timeout_s
    while httpx.get(f"{server.url}/healthz").json()["workers"]["ready"] < 2:
        assert time.monotonic() < deadline, "the workers did not start"
        time.sleep(0.05)
    return [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_run_in_a_worker_is_the_run_the_server_makes(tmp_path: Path) -> None:
    req = body(config={"iterations": 2, "parallel": 2, "samples": 6, "seed": 3})
    answers = {}
    for name, env in (("in-process", {}), ("worker", TWO)):
        server = start_process(tmp_path / name, "--sim-latency", "0.01", env=env)
        try:
            if env:
                assert len(_workers(server)) == 2
            with httpx.Client(base_url=server.url, timeout=30) as http:
                run = http.post("/v1/runs", json=req).json()
                assert run["status"] == "done" and run["calls"] == 4, run
                with http.stream("GET", f"/v1/runs/{run['id']}/events") as r:
                    events = [json.loads(line[6:]) for line in r.iter_lines()
                              if line.startswith("data: ")]  # fmt: skip
                image = http.get(events[0]["image"])
                assert image.status_code == 200 and image.content[:2] == b"\xff\xd8"
                report = http.get(f"/v1/runs/{run['id']}/report")
                assert report.status_code == 200 and "<!DOCTYPE html>" in report.text
                trace = http.get(f"/v1/runs/{run['id']}/trace").json()
                taken = http.get("/healthz").json()["workers"]["runs"]
                assert taken == (1 if env else 0)
            answers[name] = (run["answer"], run["usage"], [e["type"] for e in events],
                             sorted(c["request_sha256"] for c in trace["iterations"]))  # fmt: skip
        finally:
            code, err = server.stop()
        assert code == 0 and err.strip() == "", err
    assert answers["worker"] == answers["in-process"]


def test_cancel_and_sigterm_reach_the_runs_in_workers(tmp_path: Path) -> None:
    data, scratch = tmp_path / "data", tmp_path / "tmp"
    scratch.mkdir()
    env = {**TWO, "TMPDIR": str(scratch)}
    server = start_process(data, "--sim-latency", "0.05", "--grace", "0.5", env=env)
    kids = _workers(server)
    assert len(kids) == 2
    with httpx.Client(base_url=server.url, timeout=30) as http:
        # each worker made its warm-up run before saying ready, and it left nothing
        assert list(scratch.iterdir()) == [] and http.get("/v1/runs").json()["runs"] == []
        assert not any((data / "runs").iterdir())
        gone = http.post("/v1/runs", params={"wait": "false"}, json=body(config=SLOW)).json()
        cut = http.post("/v1/runs", params={"wait": "false"}, json=body(config=SLOW)).json()
        wait_calls(http, gone["id"], 2)
        wait_calls(http, cut["id"], 2)
        cancelled = http.delete(f"/v1/runs/{gone['id']}").json()
        assert cancelled["status"] == "cancelled" and 2 <= cancelled["calls"] < 80
        trace = http.get(f"/v1/runs/{gone['id']}/trace").json()
        assert trace["error"] == "cancelled" and len(trace["iterations"]) == cancelled["calls"]
        assert wait_status(http, cut["id"], {"running"})["status"] == "running"
    server.proc.send_signal(signal.SIGTERM)
    code, err = server.finish(30)
    assert code == 0 and err.strip() == "", err
    status = json.loads((data / "runs" / cut["id"] / "status.json").read_text())
    assert status["status"] == "interrupted" and 2 <= status["calls"] < 80
    trace = json.loads((data / "runs" / cut["id"] / "trace.json").read_text())
    assert trace["error"] == "interrupted" and len(trace["iterations"]) == status["calls"]
    assert (data / "runs" / cut["id"] / "report.html").is_file()
    assert not any(_alive(k) for k in kids)


def test_killing_the_server_leaves_no_worker_behind(tmp_path: Path) -> None:
    server = start_process(tmp_path / "data", "--sim-latency", "0.05", env=TWO)
    kids = _workers(server)
    assert len(kids) == 2
    with httpx.Client(base_url=server.url, timeout=30) as http:
        run = http.post("/v1/runs", params={"wait": "false"}, json=body(config=SLOW)).json()
        wait_calls(http, run["id"], 2)
    server.proc.kill()
    server.finish(10)
    deadline = time.monotonic() + 10
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(k) for k in kids)
    status = json.loads((tmp_path / "data" / "runs" / run["id"] / "status.json").read_text())
    assert status["status"] not in FINAL  # closed as interrupted by the next server


def test_the_worker_count_is_a_flag_or_the_environment(tmp_path: Path) -> None:
    for args, env, says in (
        (["--workers", "-1"], {}, "--workers must be at least 0, got -1"),
        (["--workers", "65"], {}, "--workers must be at most 64, got 65"),
        ([], {WORKERS_ENV: "two"}, "PIVOT_SERVE_WORKERS"),
    ):
        result = cli("serve", "--no-demo", "--data", str(tmp_path), *args, env=env)
        assert result.returncode == 2, (args, env)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], result.stderr
