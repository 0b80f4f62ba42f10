"""A real ``pivot-vlm serve`` for API tests: uvicorn on 127.0.0.1 on a free port, in a
background thread of the test process (:func:`running`) or as its own process
(:func:`start_process`, for signals and restarts); small images to send."""

from __future__ import annotations

import atexit
import base64
import io
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image

from fakes.cli import environment
from fakes.processes import finish
from pivot_vlm.server.app import ServeSettings, create_app
from pivot_vlm.server.runs import RunManager
from pivot_vlm.server.serving import listen, make_server

FINAL = {"done", "failed", "cancelled", "interrupted"}


def png(width: int = 64, height: int = 48, seed: int = 0) -> bytes:
    """A small textured RGB PNG."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    arr = np.stack([x * 3, y * 4, (x + y) * 2], -1) + rng.integers(0, 40, (height, width, 3))
    buf = io.BytesIO()
    Image.fromarray(arr.clip(0, 255).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def body(**changes: Any) -> dict[str, Any]:
    """A valid request for the simulator on a 64×48 image, with ``changes`` applied."""
    req: dict[str, Any] = {
        "instruction": "the red cup",
        "image": b64(png()),
        "vlm": "sim",
        "truth": {"box": [10, 10, 30, 30]},
        "config": {"iterations": 2, "parallel": 2, "samples": 6},
    }
    req.update(changes)
    return req


@dataclass
class Served:
    """A server running in this process: its ``url``, its ``manager``."""

    url: str
    manager: RunManager
    settings: ServeSettings

    def client(self, **kwargs: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=kwargs.pop("timeout", 20), **kwargs)


@contextmanager
def running(settings: ServeSettings, timeout_s: float = 20.0) -> Iterator[Served]:
    """``settings`` served on 127.0.0.1 (a free port) in a background thread; stopped (runs
    drained for the settings' grace) when the block ends."""
    sock = listen("127.0.0.1", 0)
    app = create_app(settings)
    ready = threading.Event()
    server = make_server(app, settings.grace_s, ready.set)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    if not ready.wait(timeout_s):
        server.should_exit = True
        raise TimeoutError(f"the server did not start in {timeout_s} s")
    port = sock.getsockname()[1]
    try:
        yield Served(f"http://127.0.0.1:{port}", app.state.manager, settings)
    finally:
        server.should_exit = True
        thread.join(timeout_s + settings.grace_s)
        sock.close()


def _poll(
    client: httpx.Client,
    run_id: str,
    done: Callable[[dict[str, Any]], bool],
    late: Callable[[dict[str, Any]], str],
    timeout_s: float,
) -> dict[str, Any]:
    """The run's summary once ``done(summary)``, polled; past ``timeout_s`` a TimeoutError
    says ``late(summary)``."""
    deadline = time.monotonic() + timeout_s
    while True:
        summary = client.get(f"/v1/runs/{run_id}").json()
        if done(summary):
            return summary
        if time.monotonic() > deadline:
            raise TimeoutError(late(summary))
        time.sleep(0.02)


def wait_status(client: httpx.Client, run_id: str, statuses: set[str], timeout_s: float = 20.0):
    """The run's summary once its status is one of ``statuses`` (polled, bounded)."""
    return _poll(
        client, run_id, lambda s: s["status"] in statuses,
        lambda s: f"run {run_id} still {s['status']} after {timeout_s} s", timeout_s,
    )  # fmt: skip


def wait_calls(client: httpx.Client, run_id: str, calls: int, timeout_s: float = 20.0):
    """The run's summary once it has made at least ``calls`` calls."""
    return _poll(
        client, run_id, lambda s: s["calls"] >= calls or s["status"] in FINAL,
        lambda s: f"run {run_id} made {s['calls']} calls in {timeout_s} s", timeout_s,
    )  # fmt: skip


# --- as a process -----------------------------------------------------------------------------


@dataclass
class Process:
    proc: subprocess.Popen[str]
    url: str
    ready_cpu_s: float = 0.0  # CPU time the process had used when it said it was serving

    def stop(self, timeout_s: float = 30.0) -> tuple[int, str]:
        """SIGTERM, then (exit status, the rest of stderr)."""
        self.proc.terminate()
        return self.finish(timeout_s)

    def finish(self, timeout_s: float = 30.0) -> tuple[int, str]:
        """(exit status, the rest of stderr) once it ends; killed after ``timeout_s``."""
        code, _, err = finish(self.proc, timeout_s)
        return code, err


_STARTED: list[subprocess.Popen[str]] = []


@atexit.register
def _kill_leftovers() -> None:
    """A test that failed before stopping its server leaves no process behind the session."""
    for proc in _STARTED:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def start_process(
    data: Path, *args: str, env: dict[str, str] | None = None, timeout_s: float = 30.0
) -> Process:
    """``python -m pivot_vlm serve --no-demo --port 0 --data DATA ARGS`` in its own process;
    returns once it says it is serving. Whatever the test does, it is gone when the session
    ends."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pivot_vlm", "serve", "--no-demo", "--port", "0",
         "--data", str(data), *args],
        env=environment(data.parent, env), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    _STARTED.append(proc)
    assert proc.stderr is not None
    line = _readline(proc, timeout_s)
    if "serving on" not in line:
        proc.kill()
        rest = proc.communicate()[1]
        raise RuntimeError(f"the server did not start: {line}{rest}")
    return Process(proc, line.split()[2], _cpu_s(proc.pid))


def _cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> str:
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(proc.stderr.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not got:
        proc.kill()
        raise TimeoutError(f"the server said nothing in {timeout_s} s")
    return got[0]
