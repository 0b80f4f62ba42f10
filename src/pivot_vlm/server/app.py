"""The HTTP API (FastAPI): runs under ``/v1``, ``/healthz``, the OpenAPI schema at
``/openapi.json`` (docs at ``/docs``), and the web demo at ``/`` once it has loaded.

Every refusal is ``{"error": {"code", "message", "field"}}`` with a 4xx status, decided before
any VLM call; nothing a client sends yields a 500.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse
from PIL import Image
from starlette.exceptions import HTTPException

from pivot_vlm.errors import ConfigError
from pivot_vlm.server.docs import RUN_RESPONSES, openapi_schema, request_body
from pivot_vlm.server.errors import APIError
from pivot_vlm.server.guard import BearerGuard
from pivot_vlm.server.requests import RunPlan, RunRequest, plan
from pivot_vlm.server.runs import Run, RunManager
from pivot_vlm.server.store import RUN_ID, ensure_report, live_report
from pivot_vlm.server.uploads import field_name, read_run_request
from pivot_vlm.server.vlms import VLMPool
from pivot_vlm.server.workers import WorkerPool
from pivot_vlm.trace.folder import probe_writable
from pivot_vlm.vlm.spec import ProviderOptions

_IMAGE_NAME = re.compile(r"^[\w.-]{1,100}\.(?:png|jpg)$")


@dataclass(frozen=True)
class ServeSettings:
    """How the server runs; ``allow_vlm`` are fnmatch patterns of the specs requests may name
    (default: the default ``vlm`` and ``sim*``); ``max_cost`` caps each run's spend."""

    data: Path = Path("pivot-serve")
    vlm: str | None = None
    allow_vlm: tuple[str, ...] = ()
    token: str | None = None
    max_runs: int = 4
    max_queue: int = 64
    max_upload: int = 20 * 1024 * 1024
    grace_s: float = 10.0
    provider: ProviderOptions = field(default_factory=ProviderOptions)
    max_cost: float | None = None
    sim_latency: float | None = None
    cors: tuple[str, ...] = ()
    demo: bool = True
    # worker processes for the runs of a per-run VLM (the simulator); 0: every run in the
    # server process (``pivot-vlm serve --workers``)
    workers: int = 0

    @property
    def allowed(self) -> tuple[str, ...]:
        if self.allow_vlm:
            return self.allow_vlm
        return tuple(p for p in (self.vlm, "sim", "sim:*") if p)

    def plan(self, req: RunRequest, image: bytes | Image.Image) -> RunPlan:
        """``req`` checked against this server's VLMs and spending cap (:func:`plan`), as
        the API and the demo both check a run."""
        return plan(req, image, default_vlm=self.vlm, allow=self.allowed, max_cost=self.max_cost)


DemoMounter = Callable[[FastAPI, RunManager, ServeSettings], Awaitable[None]]


def create_app(settings: ServeSettings, mount_demo: DemoMounter | None = None) -> FastAPI:
    """The app; ``mount_demo`` (the web demo, loaded after the API answers) is optional.
    ``app.state.manager`` is its :class:`RunManager`."""
    check_data(settings.data)
    pool = VLMPool(settings.provider, settings.sim_latency)
    if settings.vlm:
        pool.check(settings.vlm)  # a default model that cannot be made fails at start
    manager = RunManager(settings.data, pool, max_runs=settings.max_runs,
                         max_queue=settings.max_queue,
                         workers=WorkerPool(settings.workers, settings.sim_latency)
                         if settings.workers > 0 else None)  # fmt: skip
    demo = {"state": "off" if mount_demo is None or not settings.demo else "loading"}

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await manager.start()
        loader = None
        if demo["state"] == "loading" and mount_demo is not None:

            async def load() -> None:
                try:
                    await mount_demo(app, manager, settings)
                    demo["state"] = "ready"
                except Exception as exc:  # the API still serves
                    demo["state"] = f"failed: {type(exc).__name__}: {exc}"

            loader = asyncio.create_task(load())
        try:
            yield
        finally:
            if loader is not None:
                loader.cancel()
                with contextlib.suppress(BaseException):
                    await loader
            await manager.drain(settings.grace_s)
            await manager.stop()

    app = FastAPI(
        title="pivot-vlm",
        summary="PIVOT: iterative visual prompting for continuous answers from any VLM",
        version="1",
        lifespan=lifespan,
    )
    app.state.manager = manager
    app.state.settings = settings
    if settings.token is not None:
        app.add_middleware(BearerGuard, token=settings.token)
    if settings.cors:  # outermost: preflights and refusals carry the CORS headers too
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors),
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Last-Event-ID"],
            expose_headers=["Location", "Retry-After"],
        )

    @app.exception_handler(APIError)
    async def api_error(_: Request, exc: APIError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def bad_params(_: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = field_name(tuple(first.get("loc", ()))[1:])
        message = " ".join(str(first.get("msg", "invalid")).split())[:200]
        return error_response(APIError(422, "bad_request", f"{where}: {message}", where))

    @app.exception_handler(HTTPException)
    async def http_error(_: Request, exc: HTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return error_response(APIError(exc.status_code, code, " ".join(str(exc.detail).split())))

    @app.exception_handler(Exception)
    async def bug(_: Request, exc: Exception) -> JSONResponse:  # never a traceback to a client
        body = {"error": {"code": "internal", "message": type(exc).__name__, "field": None}}
        return JSONResponse(body, 500)

    @app.get("/healthz")
    async def healthz() -> JSONResponse:
        """``ok`` once the API answers (``stopping`` while it drains, with 503); runs running
        and queued; the web demo's state; the worker processes ready and the runs they took."""
        live = manager.live
        ok = manager.state == "ready"
        workers = manager.workers
        body = {
            "status": "ok" if ok else "stopping" if manager.state != "starting" else "starting",
            "running": sum(1 for r in live if r.status == "running"),
            "queued": sum(1 for r in live if r.status == "queued"),
            "demo": demo["state"],
            "workers": {
                "ready": 0 if workers is None else workers.ready,
                "runs": 0 if workers is None else workers.taken,
            },  # fmt: skip
        }
        return JSONResponse(body, 200 if ok else 503)

    @app.post(
        "/v1/runs",
        status_code=200,
        openapi_extra={"requestBody": request_body()},
        responses=RUN_RESPONSES,
    )
    async def create_run(request: Request, wait: bool = True) -> Response:
        """Start a run from a JSON body or multipart (``image`` file + ``request`` JSON);
        ``wait=true`` answers with the finished run, ``wait=false`` with 202 and its id."""
        req, image = await read_run_request(request, settings.max_upload)

        try:  # a large image is decoded off the event loop
            if len(image) > 262_144:
                ready = await asyncio.to_thread(settings.plan, req, image)
            else:
                ready = settings.plan(req, image)
            pool.check(ready.vlm)
        except ConfigError as exc:
            why = " ".join(str(exc).split())
            raise APIError(
                400, "bad_vlm", f"this server cannot use that vlm: {why}", "vlm"
            ) from None
        run = manager.submit(ready, report=False)  # rendered when first asked for
        if not wait:
            body = {"id": run.id, "status": run.status, "url": f"/v1/runs/{run.id}"}
            return JSONResponse(body, 202, {"Location": f"/v1/runs/{run.id}"})
        await manager.wait(run)
        return JSONResponse(run.summary())

    @app.get("/v1/runs")
    async def list_runs(limit: int = 20) -> JSONResponse:
        """The most recent runs, newest first (``limit`` from 1 to 1000)."""
        if not 1 <= limit <= 1000:
            raise APIError(422, "bad_request", "limit must be from 1 to 1000", "limit")
        return JSONResponse({"runs": [r.summary() for r in manager.recent(limit)]})

    @app.get("/v1/runs/{run_id}", responses=RUN_RESPONSES)
    async def get_run(run_id: str) -> JSONResponse:
        """A run's status, answer, calls, usage and, with a truth, ``hit`` and ``error_px``."""
        return JSONResponse(_run(manager, run_id).summary())

    @app.delete("/v1/runs/{run_id}", responses=RUN_RESPONSES)
    async def cancel_run(run_id: str) -> JSONResponse:
        """Cancel a queued or running run; it ends ``cancelled`` with its trace written (a
        finished run is left as it is)."""
        run = manager.cancel(_run(manager, run_id).id)
        await manager.wait(run)
        return JSONResponse(run.summary())

    @app.get("/v1/runs/{run_id}/events")
    async def events(run_id: str, request: Request, after: int = 0) -> StreamingResponse:
        """Server-Sent Events: ``call`` for each finished call, then one named by the final
        status; a late client first gets the past events. Each has an ``id`` (its number);
        ``Last-Event-ID`` or ``?after=N`` skips the first N."""
        run = _run(manager, run_id)
        last = request.headers.get("last-event-id", "").strip()
        start = int(last) if last.isdigit() and len(last) < 10 else max(0, after)

        async def stream() -> AsyncIterator[bytes]:
            number = start
            async for event in manager.events(run, start):
                if event is None:
                    yield b": keep-alive\n\n"
                    continue
                number += 1
                data = json.dumps(event, separators=(",", ":"))
                yield f"id: {number}\nevent: {event['type']}\ndata: {data}\n\n".encode()

        headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
        return StreamingResponse(stream(), media_type="text/event-stream", headers=headers)

    @app.get("/v1/runs/{run_id}/trace")
    async def trace(run_id: str) -> Response:
        """The run's trace.json (the CLI's schema; ``--vlm replay:DIR`` reproduces it); while
        it runs, the trace as it stands."""
        path = _run(manager, run_id).folder / "trace.json"
        try:  # read whole: a running run's trace is replaced after every call
            data = await asyncio.to_thread(path.read_bytes)
        except OSError:
            raise APIError(404, "not_found", "trace.json is not written yet", None) from None
        return Response(data, media_type="application/json")

    @app.get("/v1/runs/{run_id}/report")
    async def report(run_id: str) -> Response:
        """The run's self-contained report.html (the CLI's); while it runs, the report of its
        calls so far."""
        run = _run(manager, run_id)
        folder = run.folder
        if not run.finished:
            text = await asyncio.to_thread(live_report, folder)
            if text is None:
                raise APIError(404, "not_found", "the run has no call yet", None)
            return HTMLResponse(text)
        path = await asyncio.to_thread(ensure_report, folder)
        return _file(path or folder / "report.html", "text/html")

    @app.get("/v1/runs/{run_id}/images/{name}")
    async def image(run_id: str, name: str) -> FileResponse:
        """An image of the run: each call's annotated image, ``input.png``, ``answer.png``."""
        if not _IMAGE_NAME.match(name):
            raise APIError(404, "not_found", "no such image", "name")
        kind = "image/jpeg" if name.endswith(".jpg") else "image/png"
        return _file(_run(manager, run_id).folder / "images" / name, kind)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = openapi_schema(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

    @app.get("/", include_in_schema=False)
    async def home() -> HTMLResponse:
        """Until the demo has loaded (it replaces this page): a page that says so."""
        return HTMLResponse(_LOADING.format(state=demo["state"]))

    return app


def check_data(data: Path) -> None:
    """Fail now (ConfigError) if runs cannot be kept under ``data``."""
    try:
        probe_writable(Path(data) / "runs")
    except OSError as exc:
        raise ConfigError(f"cannot keep runs in --data {data}: {exc.strerror or exc}") from None


def error_response(exc: APIError) -> JSONResponse:
    """The API's error body with the error's status (and headers, e.g. Retry-After)."""
    return JSONResponse(exc.body(), exc.status, exc.headers)


def _run(manager: RunManager, run_id: str) -> Run:
    if not RUN_ID.match(run_id):
        raise APIError(404, "unknown_run", "no such run", "id")
    return manager.get(run_id)


def _file(path: Path, media_type: str) -> FileResponse:
    if not path.is_file():
        raise APIError(404, "not_found", f"{path.name} is not written yet", None)
    return FileResponse(path, media_type=media_type)


_LOADING = """<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">
<meta http-equiv="refresh" content="2"><title>pivot-vlm</title></head>
<body style="font-family:system-ui,sans-serif;margin:40px"><h1>pivot-vlm</h1>
<p>The web demo is {state}. The API is ready: <a href="/docs">/docs</a>.</p></body></html>"""
