"""A real HTTP server on 127.0.0.1 for provider tests, scripted per request.

Each test gives the server a list of replies (or a function of the request); the server
records every request it receives (method, path, headers, JSON body) so tests can check the
request's shape. Faults are replies too: a status with headers, a delay, a malformed or
truncated body, a dropped connection.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass(frozen=True)
class Reply:
    """What the server sends back: ``body`` as JSON (dict/list) or raw bytes/str."""

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    drop: bool = False  # close the connection without answering
    truncate: int | None = None  # send only this many bytes of the body (Content-Length full)


class _Server(ThreadingHTTPServer):
    request_queue_size = 256  # many clients connect at once in concurrency tests

    def handle_error(self, request: Any, client_address: Any) -> None:
        pass  # a client that hung up early (a timeout test) is not a server failure


@dataclass
class Request:
    method: str
    path: str
    headers: dict[str, str]
    body: Any


Script = list[Reply] | Callable[[Request], Reply]


class FakeServer:
    """A scripted HTTP server; ``url`` is its base address, ``requests`` what it received."""

    def __init__(self, script: Script) -> None:
        self.script = script
        self.requests: list[Request] = []
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True  # else headers and body wait 40 ms for an ACK

            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def _handle(self) -> None:
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length) if length else b""
                try:
                    body = json.loads(raw) if raw else None
                except ValueError:
                    body = raw
                req = Request(
                    self.command, self.path, {k.lower(): v for k, v in self.headers.items()}, body
                )
                reply = outer._next(req)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.drop:
                    self.connection.shutdown(socket.SHUT_RDWR)
                    self.close_connection = True
                    return
                data = reply.body
                if isinstance(data, dict | list):
                    data = json.dumps(data).encode()
                elif isinstance(data, str):
                    data = data.encode()
                elif data is None:
                    data = b""
                self.send_response(reply.status)
                self.send_header(
                    "Content-Type", reply.headers.get("Content-Type", "application/json")
                )
                self.send_header("Content-Length", str(len(data)))
                for k, v in reply.headers.items():
                    if k.lower() != "content-type":
                        self.send_header(k, v)
                self.end_headers()
                self.wfile.write(data if reply.truncate is None else data[: reply.truncate])
                if reply.truncate is not None:
                    self.close_connection = True

            do_GET = do_POST = _handle

        self._server = _Server(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        # a short poll: stopping the server waits for the loop to look (0.5 s by default)
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.01}, daemon=True
        )

    def _next(self, req: Request) -> Reply:
        with self._lock:
            self.requests.append(req)
            if callable(self.script):
                return self.script(req)
            if not self.script:
                return Reply(500, {"error": {"message": "fake server: no more scripted replies"}})
            return self.script.pop(0)

    def start(self) -> FakeServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()


@contextmanager
def serve(script: Script) -> Iterator[FakeServer]:
    """A started :class:`FakeServer` for the duration of the block."""
    server = FakeServer(script).start()
    try:
        yield server
    finally:
        server.stop()


def free_port() -> int:
    """A port on 127.0.0.1 nothing listens on now (a server started next may bind it; a
    client sent there finds nobody)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
