"""The web demo at ``/``: a Gradio page in the server's own process and FastAPI app.

``mount_demo`` is awaited by the server after it has started answering (importing Gradio
takes seconds): it imports Gradio off the event loop, builds the page, replaces the
placeholder ``/`` route with the mounted Gradio app and starts Gradio's queue. The page calls
the ``RunManager`` in-process: a run is planned with ``server.requests.plan`` (the API's own
checks), submitted, and followed through ``manager.events(run)``, each call's image filed
in its instance's gallery as soon as it is answered.

Offline: analytics off, system fonts only, no share link, no server-side rendering; the page
requests nothing outside the server. With a server token (``--token``), the whole demo sits
behind Gradio's login (any user name, the token as password), so it is no open door to the
lab's keys; without one, the server is loopback-only unless ``--insecure``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import importlib
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pivot_vlm.server.app import ServeSettings
from pivot_vlm.server.errors import APIError
from pivot_vlm.server.runs import Run, RunManager
from pivot_vlm.vlm.spec import is_simulated
from pivot_vlm.web import views
from pivot_vlm.web.follow import Follower
from pivot_vlm.web.plans import (
    EXAMPLE_NAMES,
    LIMITS,
    MAX_PARALLEL,
    Form,
    Source,
    example,
    make_plan,
    vlm_choices,
)

TITLE = "pivot-vlm: PIVOT demo"
LOGIN_MESSAGE = "This server has a token: log in with any user name and the token as password."
INTRO = """# PIVOT: iterative visual prompting
Numbered candidates are drawn on the image; the VLM picks the best; a Gaussian is refit to
its picks, and again. Upload an image or pick an example, say what to find, and **Run**:
each instance's iterations appear as they are answered (the chosen labels ringed in green),
then the answer (green) beside the truth (yellow)."""


async def mount_demo(app: Any, manager: RunManager, settings: ServeSettings) -> None:
    """Mount the demo on ``app`` at ``/`` (the server's ``DemoMounter``)."""
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"  # read when gradio is imported
    gr = await asyncio.to_thread(importlib.import_module, "gradio")
    blocks = build(gr, manager, settings)
    blocks.queue(default_concurrency_limit=8)
    gr.mount_gradio_app(
        app,
        blocks,
        path="/",
        theme=gr.themes.Default(font=["system-ui", "sans-serif"], font_mono=["monospace"]),
        footer_links=[],
        run_history=False,
        auth=login(settings.token),
        auth_message=LOGIN_MESSAGE if settings.token else None,
        max_file_size=settings.max_upload,
        ssr_mode=False,
        pwa=False,
        mcp_server=False,
        show_error=True,
    )  # appended after the API's routes, so /v1, /healthz and /docs keep theirs
    app.router.routes[:] = [r for r in app.router.routes if getattr(r, "path", None) != "/"]
    await _start(app)  # the placeholder page (the route "/") is gone: "/" is the demo now


def login(token: str | None) -> Callable[[str, str], bool] | None:
    """Gradio's login check for a server with ``token``: any user name, the token as the
    password (compared in constant time); None (no login) without a token."""
    if token is None:
        return None
    expected = token.encode()

    def check(username: str, password: str) -> bool:
        return hmac.compare_digest(str(password).encode(), expected)

    return check


async def _start(app: Any) -> None:
    """Run the mounted Gradio app's start-up (its queue, its cache sweeper): Gradio hooks it
    into the parent's lifespan, which has run already. A task holds it until the loop ends
    (uvicorn cancels leftover tasks at exit, which closes it)."""
    gradio_app = next(r.app for r in app.router.routes if getattr(r, "path", None) == "")
    started = asyncio.Event()

    async def hold() -> None:
        async with gradio_app.router.lifespan_context(gradio_app):
            blocks = gradio_app.get_blocks()
            blocks.run_startup_events()
            await blocks.run_extra_startup_events()
            started.set()
            await asyncio.Event().wait()

    task = asyncio.create_task(hold())
    app.state.demo_task = task  # kept: a task nobody references may be collected
    waiter = asyncio.create_task(started.wait())
    await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
    if not started.is_set():
        waiter.cancel()
        task.result()  # raises why it stopped


def build(gr: Any, manager: RunManager, settings: ServeSettings) -> Any:
    """The page: the form on the left, the image on the right, the answer and one gallery
    per instance below."""
    choices, open_ = vlm_choices(settings)
    default_vlm = choices[0] if choices else None
    with gr.Blocks(title=TITLE, analytics_enabled=False, delete_cache=(1800, 7200)) as blocks:
        gr.Markdown(INTRO)
        banner = gr.Markdown(_banner(default_vlm, settings), elem_id="vlm-banner")
        with gr.Row():
            with gr.Column(scale=3):
                image = gr.Image(
                    type="filepath", image_mode=None, sources=["upload"], interactive=True,
                    label="Image: click to set the truth", elem_id="image",
                )  # fmt: skip
                truth_md = gr.Markdown(views.truth_text(None), elem_id="truth")
                with gr.Row():
                    picker = gr.Dropdown(
                        list(EXAMPLE_NAMES), value=None, label="Or pick an example",
                        elem_id="example",
                    )  # fmt: skip
                    unset = gr.Button("Clear the truth", size="sm")
            with gr.Column(scale=2):
                instruction = gr.Textbox(
                    label="Instruction", placeholder="Point at the red mug.", elem_id="instruction"
                )
                vlm = gr.Dropdown(
                    choices, value=default_vlm, label="VLM", allow_custom_value=open_,
                    elem_id="vlm",
                    info="the server's allowed VLMs" + (" (or type another)" if open_ else ""),
                )  # fmt: skip
                with gr.Row():
                    space = gr.Radio(["point", "arrow"], value="point", label="Space")
                    origin = gr.Radio(
                        ["center", "bottom"], value="center", label="Arrows from", visible=False
                    )
                iterations = _slider(gr, "iterations", 3, "Iterations")
                parallel = _slider(gr, "parallel", 3, "Parallel instances")
                samples = _slider(gr, "samples", 10, "Samples per iteration")
                seed = gr.Number(0, precision=0, minimum=0, label="Seed")
                with gr.Row():
                    go = gr.Button("Run", variant="primary", elem_id="run")
                    stop = gr.Button("Stop", elem_id="stop")
        status = gr.Markdown("", elem_id="status")
        with gr.Row():
            answer_image = gr.Image(
                label="Answer", interactive=False, elem_id="answer-image", format="png"
            )
            with gr.Column():
                answer_md = gr.Markdown("", elem_id="answer")
                files = gr.File(
                    label="Report and trace", file_count="multiple", interactive=False,
                    elem_id="files",
                )  # fmt: skip
        galleries = [
            gr.Gallery(
                label=f"Instance {i + 1}",
                columns=5,
                height="auto",
                visible=i < 3,
                elem_id=f"instance-{i + 1}",
                object_fit="contain",
            )  # fmt: skip
            for i in range(MAX_PARALLEL)
        ]
        source = gr.State(None)
        truth = gr.State(None)
        run_id = gr.State(None)

        def on_upload(path: str | None) -> tuple[Any, ...]:
            # the status is left alone: this may be answered after a quick Run's own message
            try:
                src = Source.from_path(path) if path else None
                return src, None, views.truth_text(None), gr.skip()
            except Exception as exc:
                return None, None, views.truth_text(None), _error(exc)

        image.upload(on_upload, image, [source, truth, truth_md, status])
        image.clear(lambda: (None, None, views.truth_text(None)), None, [source, truth, truth_md])

        def on_click(
            src: Source | None, now: dict | None, shown: str | None, evt: Any
        ) -> tuple[Any, ...]:
            try:
                src = _ensure(src, shown)
                if src is None:
                    raise APIError(422, "no_image", "Upload an image first.")
                new = views.click(now, evt.index, src.image.size)
                drawn = views.with_truth(src.image, new)
                return src, drawn, new, views.truth_text(new), ""
            except Exception as exc:
                return src, gr.skip(), now, gr.skip(), _error(exc)

        on_click.__annotations__ = {"evt": gr.SelectData}  # how Gradio knows to pass it
        image.select(on_click, [source, truth, image], [source, image, truth, truth_md, status])

        def on_unset(src: Source | None) -> tuple[Any, ...]:
            shown = gr.skip() if src is None else src.image
            return shown, None, views.truth_text(None)

        unset.click(on_unset, source, [image, truth, truth_md])

        def on_pick(name: str) -> tuple[Any, ...]:
            if not name:
                return (gr.skip(),) * 8
            try:
                ex = example(name)
            except Exception as exc:
                return (*(gr.skip(),) * 7, _error(exc))
            return (
                ex.source, ex.truth, views.with_truth(ex.source.image, ex.truth),
                views.truth_text(ex.truth), ex.instruction, ex.space,
                gr.update(value=ex.origin, visible=ex.space == "arrow"),
                f"Example **{name}**: {ex.credit}.",
            )  # fmt: skip

        picker.change(
            on_pick, picker,
            [source, truth, image, truth_md, instruction, space, origin, status],
        )  # fmt: skip
        space.change(lambda s: gr.update(visible=s == "arrow"), space, origin)
        vlm.change(lambda v: _banner(v, settings), vlm, banner)

        outputs = [status, answer_image, answer_md, files, run_id, *galleries]
        form = [source, image, truth, instruction, vlm, space, origin, iterations, parallel,
                samples, seed]  # fmt: skip

        async def on_run(src, shown, now, text, spec, kind, where, n, e, m, s):  # type: ignore[no-untyped-def]
            values = Form(text or "", spec, kind, where, n or 0, e or 0, m or 0, s or 0)
            try:
                src = _ensure(src, shown)
            except Exception as exc:
                yield (_error(exc), *(gr.skip(),) * (len(outputs) - 1))
                return
            async for update in follow(gr, manager, settings, values, src, now):
                yield tuple(update.get(c, gr.skip()) for c in range(len(outputs)))

        go.click(on_run, form, outputs, concurrency_limit=None)

        def on_stop(current: str | None) -> None:
            if current:
                with contextlib.suppress(Exception):
                    manager.cancel(current)

        stop.click(on_stop, run_id, None)
    return blocks


def _ensure(source: Source | None, shown: str | None) -> Source | None:
    """The run's image: the one the page holds, or (when its upload event has not been
    handled yet, a user being quicker than the queue) the file the image component shows,
    which is then the upload itself: only after a click does it show a drawn copy."""
    if source is not None or not shown:
        return source
    return Source.from_path(shown)


def _slider(gr: Any, name: str, value: int, label: str) -> Any:
    low, high = LIMITS[name]
    return gr.Slider(low, high, value=value, step=1, label=label, elem_id=name)


def _banner(spec: str | None, settings: ServeSettings) -> str:
    if is_simulated(spec):
        return (
            f"**SIMULATED**: `{spec}` is not a model. It answers from the ground truth you "
            "set by clicking on the image (an example brings its own), with a calibrated "
            "error, so nothing is called and nothing is billed."
        )
    cap = "" if settings.max_cost is None else f" (at most ${settings.max_cost:g} a run)"
    return f"`{spec}` is a real model: each call is billed to this server's key{cap}."


def _error(exc: BaseException) -> str:
    return f"**Error:** {views.sentence(exc)}"


# Output slots of the run handler, in the order of ``outputs`` above
STATUS, ANSWER_IMAGE, ANSWER, FILES, RUN_ID, GALLERY = range(6)


async def follow(
    gr: Any,
    manager: RunManager,
    settings: ServeSettings,
    form: Form,
    source: Source | None,
    truth: dict | None,
) -> Any:
    """Plan, submit and follow one run, yielding ``{slot: value}`` updates for the page."""
    try:
        ready = make_plan(form, source, truth, settings)
        manager.pool.check(ready.vlm)
        run = manager.submit(ready)
    except Exception as exc:
        yield {STATUS: _error(exc)}
        return
    sim = is_simulated(ready.vlm)
    e = ready.config.parallel
    work = Path(tempfile.mkdtemp(prefix="pivot-demo-"))
    follower = Follower(run.folder, work, e)
    yield {
        STATUS: _progress(run, sim), ANSWER_IMAGE: None, ANSWER: "", FILES: None, RUN_ID: run.id,
        **{GALLERY + i: gr.update(value=[], visible=i < e) for i in range(MAX_PARALLEL)},
    }  # fmt: skip
    try:
        async for event in manager.events(run):
            if not event or event.get("type") != "call":
                continue  # a keep-alive, or the final event (the run is finished then)
            changed = await asyncio.to_thread(follower.add, event)
            update: dict[int, Any] = {STATUS: _progress(run, sim)}
            if changed is not None:
                update[GALLERY + changed] = list(follower.galleries[changed])
            yield update
        summary = run.summary()
        final: dict[int, Any] = {
            STATUS: "",
            ANSWER: views.answer_text(summary, simulated=sim, links=settings.token is None),
            FILES: _copies(run, work) or None,
        }
        answer = summary.get("answer")
        if summary["status"] == "done" and answer:
            final[ANSWER_IMAGE] = await asyncio.to_thread(
                views.answer_image, ready.image, ready.space, answer["action"], ready.truth
            )
        yield final
    except Exception as exc:  # the page says what went wrong; the server goes on
        yield {STATUS: _error(exc)}
    finally:
        if not run.finished:  # the page went away or the run broke: stop spending
            with contextlib.suppress(Exception):
                manager.cancel(run.id)
        shutil.rmtree(work, ignore_errors=True)


def _progress(run: Run, sim: bool) -> str:
    return views.progress_text(run.status, run.calls, run.planned_calls, run.vlm or "", sim)


def _copies(run: Run, work: Path) -> list[str]:
    """The run's report and trace, copied for the page's downloads (they outlive the run's
    folder being written to, and Gradio serves only files it was handed)."""
    out = []
    for name in ("report.html", "trace.json"):
        with contextlib.suppress(OSError):
            out.append(str(shutil.copy(run.folder / name, work / name)))
    return out
