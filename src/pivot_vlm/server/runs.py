"""The server's runs: at most ``max_runs`` running and ``max_queue`` waiting, each run's folder
written as it goes (:mod:`pivot_vlm.server.store`), events for live viewers, cancellation,
a graceful drain on shutdown, and recovery after a restart. With worker processes
(:mod:`pivot_vlm.server.workers`), a run of the simulator executes in one of them and
everything else here stays as it is.

Memory does not grow with the runs served: a finished run keeps only its summary (its image
and events are dropped; the events are read back from ``events.jsonl``), and at most ``keep``
finished runs stay in memory; older ones are read from their folders when asked for.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections import OrderedDict, deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pivot_vlm.errors import PivotError, one_line
from pivot_vlm.judges import outcome
from pivot_vlm.server.errors import APIError
from pivot_vlm.server.requests import RunPlan
from pivot_vlm.server.store import (
    FINISHED,
    RUN_ID,
    EventLog,
    close_interrupted,
    mark_trace,
    new_run_id,
    read_events,
    read_status,
    run_ids,
    write_status,
)
from pivot_vlm.server.vlms import VLMPool
from pivot_vlm.server.workers import WorkerPool, run_plan
from pivot_vlm.usage import Usage

PING_S = 15.0  # an idle event stream sends a comment this often, so proxies keep it open


@dataclass(eq=False)
class Run:
    """One run's state; ``summary()`` is what ``GET /v1/runs/{id}`` answers."""

    id: str
    folder: Path
    created: float
    status: str = "queued"
    instruction: str | None = None
    plan: RunPlan | None = None
    planned_calls: int = 0
    calls: int = 0
    answer: dict[str, Any] | None = None
    usage: dict[str, Any] | None = None
    wall_s: float | None = None
    error: str | None = None
    truth_outcome: dict[str, Any] | None = None
    vlm: str | None = None
    started: float | None = None  # time.monotonic() when it started running
    events: list[dict[str, Any]] = field(default_factory=list)
    log: EventLog | None = None  # events.jsonl while it runs
    cancel_requested: bool = False
    task: asyncio.Task[None] | None = None
    changed: asyncio.Event | None = None
    spent: Usage = field(default_factory=Usage)
    report: bool = True  # False: report.html is written when first asked for, not at the end
    held: bool = False  # it took its slot when it was submitted
    sent: asyncio.Future[Any] | None = None  # its outcome, once handed to a worker
    began: bool = False  # its task has started

    @property
    def finished(self) -> bool:
        return self.status in FINISHED

    def summary(self) -> dict[str, Any]:
        wall = self.wall_s
        if wall is None and self.started is not None and not self.finished:
            wall = round(time.monotonic() - self.started, 6)
        usage = self.usage
        if usage is None and self.calls:
            usage = self.spent.to_dict()
        out: dict[str, Any] = {
            "id": self.id,
            "status": self.status,
            "created": self.created,
            "instruction": self.instruction,
            "vlm": self.vlm,
            "answer": self.answer,
            "calls": self.calls,
            "progress": {"calls": self.calls, "planned": self.planned_calls},
            "usage": usage,
            "wall_s": wall,
            "error": self.error,
            "trace": f"/v1/runs/{self.id}/trace",
            "report": f"/v1/runs/{self.id}/report",
            "events": f"/v1/runs/{self.id}/events",
        }
        if self.truth_outcome is not None:
            out.update(self.truth_outcome)
        return out

    def notify(self) -> None:
        """Wake everyone waiting on this run (a new event or a new status)."""
        if self.changed is not None:
            self.changed.set()
            self.changed = None

    def waiter(self) -> asyncio.Event:
        if self.changed is None:
            self.changed = asyncio.Event()
        return self.changed


def run_from_status(folder: Path, status: dict[str, Any]) -> Run:
    """A finished run as its ``status.json`` describes it."""
    run = Run(folder.name, folder, _number(status.get("created")))
    run.status = status["status"]
    run.answer = status.get("answer") if isinstance(status.get("answer"), dict) else None
    run.usage = status.get("usage") if isinstance(status.get("usage"), dict) else None
    wall = status.get("wall_s")
    run.wall_s = float(wall) if isinstance(wall, int | float) else None
    for name in ("error", "vlm", "instruction"):
        value = status.get(name)
        setattr(run, name, value if isinstance(value, str) else None)
    run.calls = int(_number(status.get("calls")))
    progress = status.get("progress")
    run.planned_calls = int(_number(progress.get("planned"))) if isinstance(progress, dict) else 0
    found = {k: status[k] for k in ("hit", "error_px", "error_w") if k in status}
    run.truth_outcome = found or None
    return run


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else 0.0


def planned_calls(plan: RunPlan) -> int:
    """The VLM calls a run of ``plan`` makes at most."""
    cfg = plan.config
    calls = cfg.iterations * cfg.parallel + (
        1 if cfg.aggregate == "vlm" and cfg.parallel > 1 else 0
    )
    return calls if cfg.max_calls is None else min(calls, cfg.max_calls)


class Slots:
    """At most ``count`` runs running; the others wait for a slot in the order they came.
    Unlike a semaphore's, a free slot can be taken at once, without awaiting (``take``), so
    a run can be handed to a worker inside the request that made it."""

    def __init__(self, count: int) -> None:
        self.free = count
        self._waiting: deque[asyncio.Future[None]] = deque()

    def take(self) -> bool:
        """Take a free slot now, if one is free and nobody waits for one."""
        if self.free > 0 and not self._waiting:
            self.free -= 1
            return True
        return False

    async def wait(self) -> None:
        """Take a slot, waiting for one if need be."""
        if self.take():
            return
        turn: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiting.append(turn)
        try:
            await turn
        except asyncio.CancelledError:
            if turn.done() and not turn.cancelled():  # handed the slot as it was cancelled
                self.give()
            raise

    def give(self) -> None:
        """Give a slot back: to the first run still waiting, else to the free ones."""
        while self._waiting:
            turn = self._waiting.popleft()
            if not turn.done():
                turn.set_result(None)
                return
        self.free += 1


class RunManager:
    """Runs ``max_runs`` at once, ``max_queue`` waiting at most, kept under ``data/runs``."""

    def __init__(
        self,
        data: Path,
        pool: VLMPool,
        *,
        max_runs: int = 4,
        max_queue: int = 64,
        keep: int = 256,
        workers: WorkerPool | None = None,
    ) -> None:
        self.root = Path(data) / "runs"
        self.pool = pool
        self.max_runs = max_runs
        self.max_queue = max_queue
        self.keep = keep
        self.state = "starting"  # then ready, draining, stopped
        self._live: dict[str, Run] = {}  # queued or running
        self._done: OrderedDict[str, Run] = OrderedDict()  # recently finished or read
        self._ids: list[str] = []  # every run's id, oldest first
        self._slots: Slots | None = None
        self._recovering: asyncio.Task[None] | None = None
        self._recover_lock = threading.Lock()
        self.workers = workers  # runs of a per-run VLM go to these processes once they are up
        self._workers_up: asyncio.Task[None] | None = None

    # -- life -------------------------------------------------------------------------------
    async def start(self) -> None:
        """Take runs from now on; earlier runs are listed at once and those left unfinished
        are marked interrupted in the background (reading them does not delay readiness)."""
        self.root.mkdir(parents=True, exist_ok=True)
        self._ids = run_ids(self.root)
        self._slots = Slots(self.max_runs)
        self.state = "ready"
        self._recovering = asyncio.create_task(asyncio.to_thread(self._recover_all))
        if self.workers is not None:
            self._workers_up = asyncio.create_task(self.workers.start())

    def _recover_all(self) -> None:
        for run_id in list(self._ids):
            if self.state == "stopped":
                return
            self._read(run_id)

    def _read(self, run_id: str) -> Run | None:
        """The finished run ``run_id`` from its folder; one left unfinished by an earlier
        server is closed as interrupted first. Thread-safe."""
        folder = self.root / run_id
        with self._recover_lock:
            status = read_status(folder)
            if status is None:
                return None
            if status["status"] not in FINISHED:
                status = close_interrupted(folder, status)
        return run_from_status(folder, status)

    @property
    def live(self) -> list[Run]:
        return list(self._live.values())

    async def drain(self, grace_s: float, force: Callable[[], bool] = lambda: False) -> None:
        """Take no new runs; queued ones end ``interrupted`` unstarted; running ones get
        ``grace_s`` seconds to finish (less once ``force()`` says so), then are cancelled
        with their traces written (``interrupted``)."""
        if self.state in ("draining", "stopped"):
            return
        self.state = "draining"
        for run in self.live:
            if run.status == "queued" and run.task is not None:
                run.task.cancel()
        deadline = time.monotonic() + grace_s
        while True:
            running = [r.task for r in self.live if r.task is not None and not r.task.done()]
            left = deadline - time.monotonic()
            if not running or left <= 0 or force():
                break
            await asyncio.wait(running, timeout=min(left, 0.1))
        for run in self.live:
            if run.task is not None:
                run.task.cancel()
        pending = [r.task for r in self.live if r.task is not None]
        if pending:
            await asyncio.wait(pending)

    async def stop(self) -> None:
        """Drain at once if not drained, then close the shared models."""
        await self.drain(0.0)
        self.state = "stopped"
        if self._recovering is not None:
            await asyncio.wait({self._recovering})
        if self.workers is not None:
            if self._workers_up is not None:
                await asyncio.wait({self._workers_up})
            await self.workers.stop()
        await self.pool.aclose()

    # -- requests ---------------------------------------------------------------------------
    def submit(self, plan: RunPlan, *, report: bool = True) -> Run:
        """Queue ``plan`` as a new run; 429 when the queue is full, 503 when shutting down.
        ``report=False``: its folder gets ``report.html`` when the report is first asked for
        (``GET /v1/runs/{id}/report``), not when it ends."""
        if self.state != "ready" or self._slots is None:
            raise APIError(503, "shutting_down", "the server is shutting down; try another")
        waiting = len(self._live) - self.max_runs  # runs that could not start at once
        if waiting >= self.max_queue:
            raise APIError(
                429, "queue_full", f"{waiting} runs are queued already; try again shortly",
                None, {"Retry-After": "1"},
            )  # fmt: skip
        run_id = new_run_id()
        run = Run(run_id, self.root / run_id, time.time(), plan=plan, vlm=plan.vlm, report=report)
        run.instruction = plan.instruction
        run.planned_calls = planned_calls(plan)
        try:
            run.folder.mkdir(parents=True)
            (run.folder / "request.json").write_text(json.dumps(plan.request, indent=1), "utf-8")
        except OSError as exc:
            raise APIError(
                507, "no_space", f"cannot write the run's folder: {exc.strerror or exc}"
            ) from None
        write_status(run.folder, run.summary())
        self._live[run.id] = run
        self._ids.append(run.id)
        run.held = self._slots.take()
        if run.held:  # to its worker now, not a loop turn later (after every other request of
            # a burst): a burst's runs reach the workers as they come
            with contextlib.suppress(Exception):  # its worker is going: the task tries again
                self._hand_over(run)
        run.task = asyncio.create_task(self._execute(run))
        run.task.add_done_callback(lambda _: self._settle(run))
        return run

    def get(self, run_id: str) -> Run:
        """The run ``run_id``, live or from its folder; 404 if there is none."""
        run = self._live.get(run_id) or self._done.get(run_id)
        if run is None and RUN_ID.match(run_id):
            run = self._read(run_id)
            if run is not None:
                self._remember(run)
        if run is None:
            raise APIError(404, "unknown_run", f"no run {run_id!r} on this server", "id")
        if run.id in self._done:
            self._done.move_to_end(run.id)
        return run

    def recent(self, limit: int) -> list[Run]:
        """The ``limit`` most recent runs, newest first."""
        out = []
        for run_id in reversed(self._ids):
            if len(out) >= limit:
                break
            try:
                out.append(self.get(run_id))
            except APIError:  # a folder deleted by hand
                continue
        return out

    def cancel(self, run_id: str) -> Run:
        """Cancel a queued or running run (its trace is written); a finished one is left."""
        run = self.get(run_id)
        if not run.finished and run.task is not None:
            run.cancel_requested = True
            run.task.cancel()
        return run

    async def wait(self, run: Run) -> Run:
        while not run.finished:
            await run.waiter().wait()
        return run

    async def events(self, run: Run, after: int = 0) -> AsyncIterator[dict[str, Any] | None]:
        """Every event of ``run`` after the first ``after``, then each new one until the
        final one; None now and then while nothing happens (a keep-alive)."""
        sent = max(0, after)
        while True:
            if run.finished:
                past = run.events if run.events else read_events(run.folder)
                for event in past[sent:]:
                    yield event
                return
            while sent < len(run.events):
                yield run.events[sent]
                sent += 1
            if run.finished:
                continue
            try:
                await asyncio.wait_for(run.waiter().wait(), PING_S)
            except TimeoutError:
                yield None

    # -- work -------------------------------------------------------------------------------
    async def _execute(self, run: Run) -> None:
        assert self._slots is not None
        run.began = True
        try:
            if not run.held:
                await self._slots.wait()
                run.held = True
            try:
                await self._go(run)
            finally:
                run.held = False
                self._slots.give()
        except asyncio.CancelledError:
            if run.cancel_requested:
                await asyncio.to_thread(mark_trace, run.folder, "cancelled")
                self._finish(run, "cancelled", "cancelled")
            elif run.status == "queued":
                self._finish(run, "interrupted", "the server stopped before this run started")
            else:
                self._finish(run, "interrupted", "interrupted: the server stopped")
        except PivotError as exc:
            self._finish(run, "failed", one_line(exc))
        except Exception as exc:  # a bug: the run fails, the server goes on
            self._finish(run, "failed", f"{type(exc).__name__}: {one_line(exc)}")

    def _hand_over(self, run: Run) -> None:
        """Send ``run`` to a worker now (``run.sent``), running, if one takes its VLM."""
        plan = run.plan
        assert plan is not None
        if self.workers is not None and self.workers.takes(plan.vlm):
            on_event = self._on_event(run)
            run.sent = self.workers.dispatch(run.id, plan, run.folder, run.report, on_event)
            self._started(run)

    def _started(self, run: Run) -> None:
        run.status = "running"  # on disk it stays "queued" until it ends (one rewrite fewer)
        run.started = time.monotonic()
        run.notify()

    def _on_event(self, run: Run) -> Callable[[dict[str, Any], Usage], None]:
        def on_event(event: dict[str, Any], usage: Usage) -> None:
            run.calls += 1
            run.spent = run.spent + usage
            self._event(run, event)

        return on_event

    async def _go(self, run: Run) -> None:
        plan = run.plan
        assert plan is not None
        if run.sent is None:
            self._hand_over(run)
        if run.sent is not None:
            assert self.workers is not None
            got = await self.workers.outcome(run.id, run.sent)
        else:
            self._started(run)
            vlm = self.pool.get(plan.vlm, plan.judge, plan.config.seed)
            got = await run_plan(run.id, plan, vlm, run.folder, run.report, self._on_event(run))
        action, pixel, usage, wall = got["action"], got["pixel"], got["usage"], got["wall_s"]
        run.answer = {"action": action, "pixel": list(pixel)}
        run.usage = usage.to_dict()
        run.wall_s = round(wall, 6)
        if plan.judge is not None:
            run.truth_outcome = outcome(plan.judge, pixel, plan.image.size)
        self._finish(run, "done", None)

    def _settle(self, run: Run) -> None:
        """A run's task ended: make sure it ended finished (a task cancelled before it ever
        ran never reached its own handler: its slot goes back, and a run already handed to
        a worker is cancelled there, its trace written)."""
        if not run.began:
            if run.held and self._slots is not None:
                run.held = False
                self._slots.give()
            if run.sent is not None and self.workers is not None:
                self.workers.cancel(run.id, forget=True)
        if not run.finished:
            why = "cancelled" if run.cancel_requested else "the server stopped before it started"
            if run.sent is not None and not run.cancel_requested:
                why = "interrupted: the server stopped"
            self._finish(run, "cancelled" if run.cancel_requested else "interrupted", why)
        run.task = None

    def _event(self, run: Run, event: dict[str, Any]) -> None:
        run.events.append(event)
        if run.log is None:
            run.log = EventLog(run.folder)
        run.log.write(event)
        run.notify()

    def _finish(self, run: Run, status: str, error: str | None) -> None:
        if run.finished:
            return
        run.status = status
        run.error = error
        if run.wall_s is None and run.started is not None:
            run.wall_s = round(time.monotonic() - run.started, 6)
        if run.usage is None and run.calls:
            run.usage = run.spent.to_dict()
        run.plan = None  # the image goes; the folder keeps everything
        summary = run.summary()
        self._event(run, {"type": status, **{k: v for k, v in summary.items() if k != "status"}})
        write_status(run.folder, summary)
        if run.log is not None:
            run.log.close()
            if run.log.ok:
                run.events = []  # read back from events.jsonl by late viewers
            run.log = None
        self._live.pop(run.id, None)
        self._remember(run)

    def _remember(self, run: Run) -> None:
        self._done[run.id] = run
        self._done.move_to_end(run.id)
        while len(self._done) > self.keep:
            self._done.popitem(last=False)
