"""Runs in worker processes (``--workers``, or ``PIVOT_SERVE_WORKERS``): the same answers,
events and folders as runs in the server process, cancellation and SIGTERM with traces
written, no process left behind when the server is killed."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import httpx
import pytest

from fakes.api import FINAL, Process, body, png, start_process, wait_calls, wait_status
from fakes.cli import cli
from pivot_vlm import SimVLM
from pivot_vlm.server.requests import RunRequest, plan
from pivot_vlm.server.runs import RunManager, Slots
from pivot_vlm.server.vlms import VLMPool
from pivot_vlm.server.workers import HEAD_START, WORKERS_ENV, WorkerPool, run_plan
from pivot_vlm.vlm.spec import ProviderOptions, make_vlm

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


def test_a_new_run_sends_every_first_call_within_its_head_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker reads the next message only after a new run's instances have all sent their
    first calls, so runs arriving together start in turn, the first ones on time."""
    request = RunRequest.model_validate(
        {"instruction": "the cup", "vlm": "sim", "config": {"parallel": 3},
         "truth": {"point": [40, 30]}}
    )  # fmt: skip
    ready = plan(request, png(), default_vlm=None, allow=("sim",), max_cost=None)
    sent: list[int] = []
    complete = SimVLM.complete

    async def counted(self: SimVLM, messages: Any, **options: Any) -> Any:
        sent.append(len(sent))
        return await complete(self, messages, **options)

    monkeypatch.setattr(SimVLM, "complete", counted)

    async def main() -> None:  # the run as a worker makes it (its VLM from the spec)
        vlm = make_vlm(ready.vlm, judge=ready.judge, seed=0, latency_s=0.2)
        run = asyncio.create_task(run_plan("r", ready, vlm, tmp_path, False, lambda e, u: None))
        for _ in range(HEAD_START):
            await asyncio.sleep(0)
        assert len(sent) == 3  # each instance's first call is out, and no more
        run.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await run

    asyncio.run(main())


def test_slots_go_to_the_waiting_runs_in_turn_and_none_is_lost() -> None:
    async def main() -> None:
        slots = Slots(1)
        assert slots.take() and not slots.take()
        got: list[str] = []

        async def wait(name: str) -> None:
            await slots.wait()
            got.append(name)

        first, gone, last = (asyncio.create_task(wait(n)) for n in ("first", "gone", "last"))
        await asyncio.sleep(0)
        gone.cancel()  # a queued run cancelled while it waits gives no slot away
        slots.give()
        await asyncio.sleep(0)
        assert got == ["first"] and not slots.take()
        slots.give()
        await asyncio.gather(first, last, return_exceptions=True)
        assert got == ["first", "last"] and gone.cancelled() and not slots.take()
        slots.give()
        assert slots.take()  # the one slot is back, once

    asyncio.run(main())


def test_a_run_goes_to_its_worker_inside_submit_and_a_cut_one_is_cancelled_there(
    tmp_path: Path,
) -> None:
    """A run of the simulator is handed to its worker by ``submit`` itself, not a loop turn
    later; one whose task is cancelled before it ever runs (a drain in that turn) gives its
    slot back and is cancelled in its worker, which delivers nothing more of it."""
    req = RunRequest.model_validate({k: v for k, v in body(config=SLOW).items() if k != "image"})
    ready = plan(req, png(), default_vlm=None, allow=("sim",), max_cost=None)

    async def main() -> None:
        workers = WorkerPool(1, 0.05)
        manager = RunManager(tmp_path, VLMPool(ProviderOptions()), max_runs=1, workers=workers)
        await manager.start()
        deadline = time.monotonic() + 20
        while workers.ready < 1:
            assert time.monotonic() < deadline, "the worker did not start"
            await asyncio.sleep(0.02)
        cut = manager.submit(ready)
        assert workers.taken == 1 and cut.status == "running"  # handed over already
        assert cut.task is not None
        cut.task.cancel()  # before it ever ran
        await asyncio.sleep(0.3)  # the worker would have sent calls by now
        assert cut.status == "interrupted" and cut.calls == 0
        trace = json.loads((cut.folder / "trace.json").read_text())  # the worker's, cut short
        assert trace["error"] == "interrupted" and trace["calls"] < 80
        done = manager.submit(replace(ready, config=replace(ready.config, iterations=1)))
        assert workers.taken == 2  # the slot came back: this one went at once too
        await manager.wait(done)
        assert done.status == "done", done.error
        await manager.stop()

    asyncio.run(main())
