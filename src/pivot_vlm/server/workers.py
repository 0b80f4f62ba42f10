"""Runs executed in worker processes, so a server uses more than one core.

One event loop runs a whole PIVOT run's CPU work (sampling, drawing, encoding, the run's
folder) on one core; on a machine with more, ``workers`` processes take the runs whose VLM is
made per run (the simulator: nothing is shared between its runs) while the server process
keeps the API, the queue, the events, the status files and every run with a shared provider
client (its limiter and cache stay in one place). A worker is ``python -m
pivot_vlm.server.workers``: it reads runs and cancellations on its stdin and writes each
call's event and each run's end on its stdout, in length-prefixed pickle frames (the
channel's two ends are this server and the worker it started, nothing else). It writes the
run's folder itself, exactly as a run in the server process would. When its stdin closes it
exits at once, writing nothing more (the server stopped, or was killed: what a crash leaves
is what the live trace already holds).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import pickle
import signal
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pivot_vlm.errors import PivotError, one_line
from pivot_vlm.trace.records import CallRecord
from pivot_vlm.vlm.spec import is_simulated, make_vlm

_HEAD = struct.Struct("!I")
WORKERS_ENV = "PIVOT_SERVE_WORKERS"  # what ``pivot-vlm serve --workers`` defaults to
MAX_WORKERS = 64
CANCEL_WAIT_S = 60.0  # how long a cancelled run's worker gets to write its trace
# Turns of its event loop a worker gives a new run before it reads the next message: enough
# for the run's set-up and its instances' first steps, up to their first VLM calls. Runs that
# arrive together then start one after another, first come first served, rather than all
# advancing a step at a time and all sending their first calls late (in a burst of 64 runs
# on two cores, the 53rd to finish came 0.06-0.1 s sooner, for an ideal run of 1.5 s).
HEAD_START = 3


def _frame(message: Any) -> bytes:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEAD.pack(len(data)) + data


async def _receive(reader: asyncio.StreamReader) -> Any | None:
    """The next message, or None at the end of the stream."""
    try:
        head = await reader.readexactly(_HEAD.size)
        data = await reader.readexactly(_HEAD.unpack(head)[0])
    except (asyncio.IncompleteReadError, ConnectionError):
        return None
    return pickle.loads(data)  # noqa: S301 - written by the worker this server started


class WorkerRunError(PivotError):
    """A run in a worker failed; the message is the run's error as the server reports it."""


EventSink = Callable[[dict[str, Any], Any], None]  # (a call's event, its usage)


@dataclass(eq=False)
class _Worker:
    proc: asyncio.subprocess.Process
    ready: bool = False
    runs: dict[str, tuple[asyncio.Future[Any], EventSink]] = field(default_factory=dict)
    listener: asyncio.Task[None] | None = None

    @property
    def alive(self) -> bool:
        return self.ready and self.proc.returncode is None


class WorkerPool:
    """``count`` worker processes, started in the background; ``takes(spec)`` says whether a
    run of that VLM goes to one (only once one has said it is ready)."""

    def __init__(self, count: int, sim_latency: float | None) -> None:
        self.count = max(0, int(count))
        self.sim_latency = sim_latency
        self.taken = 0  # runs handed to a worker
        self._workers: list[_Worker] = []

    @property
    def ready(self) -> int:
        """Workers up and taking runs."""
        return sum(1 for w in self._workers if w.alive)

    async def start(self) -> None:
        for _ in range(self.count):
            try:
                proc = await asyncio.create_subprocess_exec(
                    sys.executable, "-m", "pivot_vlm.server.workers",
                    stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
                    start_new_session=True,  # Ctrl-C reaches the server, which stops its runs
                )  # fmt: skip
            except OSError:
                return  # the runs stay in the server process
            worker = _Worker(proc)
            worker.listener = asyncio.create_task(self._listen(worker))
            self._workers.append(worker)

    def takes(self, spec: str) -> bool:
        return is_simulated(spec) and any(w.alive for w in self._workers)

    def dispatch(
        self, run_id: str, plan: Any, folder: Path, report: bool, on_event: EventSink
    ) -> asyncio.Future[Any]:
        """Send ``plan`` to the least busy worker now; the future of its outcome (for
        :meth:`outcome`)."""
        worker = min((w for w in self._workers if w.alive), key=lambda w: len(w.runs))
        done: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        assert worker.proc.stdin is not None
        worker.proc.stdin.write(
            _frame(("run", run_id, plan, str(folder), report, self.sim_latency))
        )
        worker.runs[run_id] = (done, on_event)
        self.taken += 1
        return done

    def cancel(self, run_id: str, *, forget: bool = False) -> None:
        """Ask the worker running ``run_id`` to cancel it (its trace is written); ``forget``:
        and deliver nothing more of it, neither events nor its outcome."""
        for worker in self._workers:
            if run_id in worker.runs and worker.proc.returncode is None:
                assert worker.proc.stdin is not None
                with contextlib.suppress(Exception):
                    worker.proc.stdin.write(_frame(("cancel", run_id)))
            if forget:
                worker.runs.pop(run_id, None)

    async def outcome(self, run_id: str, done: asyncio.Future[Any]) -> dict[str, Any]:
        """The answer, usage and wall time of the run :meth:`dispatch` sent. Cancelled, it
        cancels the run there and waits (``CANCEL_WAIT_S`` at most) for the worker to have
        written the trace before the cancellation goes on."""
        try:
            outcome = await asyncio.shield(done)
        except asyncio.CancelledError:
            if not done.done():
                self.cancel(run_id)
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(asyncio.shield(done), CANCEL_WAIT_S)
            raise
        kind, value = outcome
        if kind == "done":
            return value
        if kind == "cancelled":  # the worker's run was cut without being asked: it stopped
            raise WorkerRunError("interrupted: the worker process running it stopped")
        raise WorkerRunError(value)

    async def _listen(self, worker: _Worker) -> None:
        assert worker.proc.stdout is not None
        while (message := await _receive(worker.proc.stdout)) is not None:
            kind = message[0]
            if kind == "ready":
                worker.ready = True
                continue
            entry = worker.runs.get(message[1])
            if entry is None:
                continue
            done, on_event = entry
            if kind == "call":
                on_event(message[2], message[3])
            elif kind == "end":
                del worker.runs[message[1]]
                if not done.done():
                    done.set_result(message[2])
        worker.ready = False  # it stopped: its runs fail, later runs go elsewhere
        for done, _ in worker.runs.values():
            if not done.done():
                done.set_result(("error", "the worker process running this run stopped"))
        worker.runs.clear()

    async def stop(self) -> None:
        """Close every worker's stdin (it exits) and wait for it, killing one that lingers."""
        for worker in self._workers:
            if worker.proc.stdin is not None:
                worker.proc.stdin.close()
        for worker in self._workers:
            try:
                await asyncio.wait_for(worker.proc.wait(), 5.0)
            except TimeoutError:
                worker.proc.kill()
                await worker.proc.wait()
            if worker.listener is not None:
                with contextlib.suppress(BaseException):
                    await worker.listener
        self._workers.clear()


def call_event(run_id: str, r: CallRecord) -> dict[str, Any]:
    """The event of one finished call: which instance and iteration, the labels selected,
    the annotated image's URL and the refitted mean."""
    mean = None if r.distribution is None else r.distribution.get("mean")
    return {
        "type": "call",
        "stage": r.stage,
        "instance": r.instance,
        "iteration": r.index,
        "selected": list(r.selected),
        "image": f"/v1/runs/{run_id}/images/{Path(r.image_name).name}",
        "mean": None if mean is None else [float(v) for v in mean],
        "error": r.error,
        "latency_s": round(r.latency_s, 6),
        "cached": r.cached,
    }


# --- the worker process -------------------------------------------------------------------------


async def run_plan(
    run_id: str,
    plan: Any,
    vlm: Any,
    folder: Path,
    report: bool,
    on_event: Callable[[dict[str, Any], Any], None],
) -> dict[str, Any]:
    """Run ``plan`` with ``vlm`` into ``folder`` as every server run is made, in the server's
    process or a worker's: ``on_event(event, usage)`` after each call; returns its action,
    pixel, usage and wall time."""
    from pivot_vlm.engine.runner import arun

    result = await arun(
        plan.source, plan.instruction, vlm, plan.space, plan.config, out_dir=folder,
        on_call=lambda r: on_event(call_event(run_id, r), r.usage),
        ground_truth=plan.truth, live_trace=True, report=report,
    )  # fmt: skip
    return {
        "action": [float(v) for v in result.action],
        "pixel": (float(result.pixel[0]), float(result.pixel[1])),
        "usage": result.usage,
        "wall_s": result.wall_s,
    }


async def _run(
    run_id: str,
    plan: Any,
    folder: str,
    report: bool,
    sim_latency: float | None,
    send: Callable[[Any], None],
) -> None:
    def on_event(event: dict[str, Any], usage: Any) -> None:
        send(("call", run_id, event, usage))

    try:
        vlm = make_vlm(plan.vlm, judge=plan.judge, seed=plan.config.seed, latency_s=sim_latency)
        got = await run_plan(run_id, plan, vlm, Path(folder), report, on_event)
        outcome: tuple[str, Any] = ("done", got)
    except asyncio.CancelledError:
        outcome = ("cancelled", None)
    except PivotError as exc:
        outcome = ("error", one_line(exc))
    except Exception as exc:  # a bug: the run fails, the worker goes on
        outcome = ("error", f"{type(exc).__name__}: {one_line(exc)}")
    send(("end", run_id, outcome))


async def warm_up() -> None:
    """One small run of the simulator into a scratch folder, made as the server makes a run:
    a worker does it before it says it is ready, so that what only a process's first run
    costs (imports, the font, the encoders' set-up) is not paid by the first runs it is
    given, which in a burst every run behind them would wait for."""
    import io
    import tempfile

    from PIL import Image

    from pivot_vlm.server.requests import RunRequest, plan

    png = io.BytesIO()
    Image.linear_gradient("L").resize((96, 72)).convert("RGB").save(png, format="PNG")
    request = RunRequest.model_validate(
        {"instruction": "warm-up", "vlm": "sim", "truth": {"point": [40.0, 30.0]}}
    )
    ready = plan(request, png.getvalue(), default_vlm=None, allow=("sim",), max_cost=None)
    vlm = make_vlm(ready.vlm, judge=ready.judge, seed=0, latency_s=0.0)
    with tempfile.TemporaryDirectory(prefix="pivot-warm-up-") as folder:
        await run_plan("warm-up", ready, vlm, Path(folder), False, lambda event, usage: None)


async def _serve(channel: int) -> None:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    transport, protocol = await loop.connect_write_pipe(
        asyncio.streams.FlowControlMixin, os.fdopen(channel, "wb", buffering=0)
    )
    writer = asyncio.StreamWriter(transport, protocol, None, loop)
    tasks: dict[str, asyncio.Task[None]] = {}

    def send(message: Any) -> None:
        writer.write(_frame(message))

    try:
        await warm_up()
    except Exception as exc:  # it still takes runs; its first ones are only slower
        print(f"pivot-vlm serve: a worker's warm-up run failed: {one_line(exc)}", file=sys.stderr)
    send(("ready",))
    while (message := await _receive(reader)) is not None:
        if message[0] == "run":
            _, run_id, plan, folder, report, latency = message
            task = asyncio.create_task(_run(run_id, plan, folder, report, latency, send))
            tasks[run_id] = task
            task.add_done_callback(lambda _, run_id=run_id: tasks.pop(run_id, None))
            for _ in range(HEAD_START):
                await asyncio.sleep(0)
        elif message[0] == "cancel" and (task := tasks.get(message[1])) is not None:
            task.cancel()
    os._exit(0)  # the server is gone: nothing more is written


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server stops the runs
    channel = os.dup(1)  # the frames go to the server on the original stdout
    os.dup2(2, 1)  # anything else printed goes to stderr, not into the channel
    asyncio.run(_serve(channel))


if __name__ == "__main__":
    main()
