"""``pivot-vlm serve``: the HTTP API and the web demo in one process (the ``serve`` extra)."""

from __future__ import annotations

import asyncio
import ipaddress
import os
from pathlib import Path
from typing import Annotated, Any

import typer

from pivot_vlm.cli.common import LatencyOpt, VlmOpt, cli_errors, err
from pivot_vlm.cli.providers import ProviderFlags, provider_flags
from pivot_vlm.errors import ConfigError


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@provider_flags
def serve_cmd(
    host: Annotated[str, typer.Option("--host", help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="Port to listen on.")] = 8000,
    data: Annotated[
        str, typer.Option("--data", help="Folder where runs are kept.")
    ] = "pivot-serve",
    vlm: VlmOpt = None,
    allow_vlm: Annotated[
        list[str] | None,
        typer.Option(
            "--allow-vlm",
            help="VLM specs requests may name (fnmatch patterns, repeatable; "
            "default: --vlm and sim*).",
            show_default=False,
        ),
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(
            "--token",
            help="Bearer token every /v1 request must carry (or PIVOT_SERVE_TOKEN).",
            show_default=False,
        ),
    ] = None,
    insecure: Annotated[
        bool, typer.Option("--insecure", help="Allow a non-loopback address without a token.")
    ] = False,
    max_runs: Annotated[int, typer.Option("--max-runs", help="Runs running at once.")] = 4,
    max_queue: Annotated[int, typer.Option("--max-queue", help="Runs waiting at most.")] = 64,
    max_upload: Annotated[
        int, typer.Option("--max-upload", help="Largest request body, in MB.")
    ] = 20,
    grace: Annotated[
        float, typer.Option("--grace", help="Seconds running runs get to finish on SIGTERM.")
    ] = 10.0,
    concurrency: Annotated[
        int, typer.Option("--concurrency", help="Most requests in flight to each provider.")
    ] = 8,
    max_cost: Annotated[
        float | None,
        typer.Option("--max-cost", help="Most a run may spend (USD).", show_default=False),
    ] = None,
    sim_latency: LatencyOpt = None,
    cors: Annotated[
        list[str] | None,
        typer.Option(
            "--cors", help="An origin allowed to call the API from a browser.", show_default=False
        ),
    ] = None,  # fmt: skip
    demo: Annotated[bool, typer.Option("--demo/--no-demo", help="Serve the web demo at /.")] = True,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            envvar="PIVOT_SERVE_WORKERS",
            help="Worker processes for runs of the simulated VLM, so a server uses more than "
            "one core (0: every run in the server process).",
        ),
    ] = 0,
    *,
    provider: ProviderFlags,
) -> None:
    """Serve PIVOT over HTTP: a JSON API under /v1 for robots and programs, the web demo at /."""
    with cli_errors():
        try:
            from pivot_vlm.server.app import ServeSettings, create_app
            from pivot_vlm.server.serving import listen, make_server
            from pivot_vlm.server.workers import MAX_WORKERS
        except ImportError:
            raise ConfigError(
                "serving needs the serve extra: pip install 'pivot-vlm[serve]'"
            ) from None
        token = token or os.environ.get("PIVOT_SERVE_TOKEN") or None
        if token is not None and (token != token.strip() or any(c.isspace() for c in token)):
            raise ConfigError("--token must not hold spaces: give one word of letters and digits")
        vlm = vlm or os.environ.get("PIVOT_VLM") or None
        if not _loopback(host) and token is None and not insecure:
            raise ConfigError(
                f"--host {host} is reachable from other machines: give --token (or set "
                "PIVOT_SERVE_TOKEN), or --insecure to serve it without one"
            )
        for flag, value, low in (("--port", port, 0), ("--max-runs", max_runs, 1),
                                 ("--max-queue", max_queue, 0), ("--max-upload", max_upload, 1),
                                 ("--concurrency", concurrency, 1),
                                 ("--workers", workers, 0)):  # fmt: skip
            if value < low:
                raise ConfigError(f"{flag} must be at least {low}, got {value}")
        if workers > MAX_WORKERS:
            raise ConfigError(f"--workers must be at most {MAX_WORKERS}, got {workers}")
        if port > 65535:
            raise ConfigError(f"--port must be at most 65535, got {port}")
        if not 0 <= grace <= 3600:
            raise ConfigError(f"--grace must be from 0 to 3600 seconds, got {grace:g}")
        settings = ServeSettings(
            data=Path(data), vlm=vlm, allow_vlm=tuple(allow_vlm or ()), token=token,
            max_runs=max_runs, max_queue=max_queue, max_upload=max_upload * 1024 * 1024,
            grace_s=grace, provider=provider.options(concurrency), max_cost=max_cost,
            sim_latency=sim_latency, cors=tuple(cors or ()), demo=demo, workers=workers,
        )  # fmt: skip
        sock = listen(host, port)
        try:
            app = create_app(settings, _load_demo if demo else None)
        except BaseException:
            sock.close()
            raise
        where = sock.getsockname()
        shown = f"[{host}]" if ":" in host else host

        def ready() -> None:
            err.print(f"serving on http://{shown}:{where[1]} (API /v1, docs /docs)", markup=False)

        server = make_server(app, grace, ready)
        server.run(sockets=[sock])
        if not server.started:
            raise ConfigError("the server did not start (see the message above)")


async def _load_demo(app: Any, manager: Any, settings: Any) -> None:
    """The web demo, imported off the event loop once the API answers (Gradio is slow to
    import), then mounted."""
    mount = await asyncio.to_thread(_import_demo)
    await mount(app, manager, settings)


def _import_demo() -> Any:
    from pivot_vlm.web.demo import mount_demo

    return mount_demo
