"""A Python client for ``pivot-vlm serve`` (needs only httpx: ``pip install 'pivot-vlm[serve]'``).

    from pivot_vlm.client import Client

    with Client("http://127.0.0.1:8000", token=None) as client:
        result = client.run("cup.jpg", "the red cup", vlm="openai:gpt-4o", iterations=3)
        print(result.status, result.pixel)

``run`` waits for the finished run; ``submit`` returns its id at once, ``events(id)`` follows
it call by call (Server-Sent Events), ``get(id)`` reads it, ``cancel(id)`` stops it. An image
is a path, the bytes of an encoded image, a PIL image or a numpy array (sent as PNG). A
refusal raises :class:`APIError` (status, code, message, field); a run that fails is a result
whose ``status`` says so. :class:`AsyncClient` is the same for asyncio.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import AsyncIterator, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import httpx
except ImportError:  # pragma: no cover - depends on the environment
    raise ImportError(
        "pivot_vlm.client needs httpx: pip install 'pivot-vlm[serve]' (or pip install httpx)"
    ) from None

from pivot_vlm.errors import PivotError

FINAL = frozenset({"done", "failed", "cancelled", "interrupted"})
ImageInput = str | os.PathLike[str] | bytes | Any  # also PIL.Image.Image and numpy.ndarray


class APIError(PivotError):
    """The server refused a request (``status`` 4xx/5xx, its ``code``, ``message`` and the
    ``field`` at fault), or could not be reached (``status`` None, code ``unreachable`` or
    ``timeout``). Its text is one line."""

    def __init__(
        self, status: int | None, code: str, message: str, field: str | None = None
    ) -> None:
        self.status = status
        self.code = code
        self.message = " ".join(str(message).split())
        self.field = field
        where = f" ({field})" if field else ""
        head = f"HTTP {status} " if status is not None else ""
        super().__init__(f"{head}{code}{where}: {self.message}")


@dataclass(frozen=True)
class RunResult:
    """A run as the server reports it. ``pixel``/``action`` are None until it is ``done``;
    ``hit``/``error_px``/``error_w`` are set when the request gave a truth."""

    id: str
    status: str
    action: tuple[float, ...] | None
    pixel: tuple[float, float] | None
    calls: int
    planned_calls: int
    input_tokens: int
    output_tokens: int
    cost_usd: float | None
    wall_s: float | None
    error: str | None
    vlm: str | None
    hit: bool | None = None
    error_px: float | None = None
    error_w: float | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == "done"

    @property
    def finished(self) -> bool:
        return self.status in FINAL

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunResult:
        answer = data.get("answer") or {}
        usage = data.get("usage") or {}
        progress = data.get("progress") or {}
        pixel = answer.get("pixel")
        action = answer.get("action")
        return cls(
            id=str(data.get("id", "")),
            status=str(data.get("status", "")),
            action=None if action is None else tuple(float(v) for v in action),
            pixel=None if pixel is None else (float(pixel[0]), float(pixel[1])),
            calls=int(data.get("calls") or 0),
            planned_calls=int(progress.get("planned") or 0),
            input_tokens=int(usage.get("input_tokens") or 0),
            output_tokens=int(usage.get("output_tokens") or 0),
            cost_usd=usage.get("cost_usd"),
            wall_s=data.get("wall_s"),
            error=data.get("error"),
            vlm=data.get("vlm"),
            hit=data.get("hit"),
            error_px=data.get("error_px"),
            error_w=data.get("error_w"),
            raw=dict(data),
        )


def encode_image(image: ImageInput) -> tuple[bytes, str]:
    """The bytes to upload for ``image`` and their file name: a path's or bytes' own
    encoding, a PIL image or a numpy array as PNG."""
    if isinstance(image, bytes | bytearray | memoryview):
        return bytes(image), "image"
    if isinstance(image, str | os.PathLike):
        path = Path(image)
        try:
            return path.read_bytes(), path.name
        except OSError as exc:
            raise PivotError(f"cannot read image {path}: {exc.strerror or exc}") from None
    from PIL import Image

    if not isinstance(image, Image.Image):
        image = _from_array(image)
    buf = io.BytesIO()
    image.save(buf, format="PNG", compress_level=1)
    return buf.getvalue(), "image.png"


def _from_array(array: Any) -> Any:
    import numpy as np
    from PIL import Image

    if not isinstance(array, np.ndarray):
        raise TypeError(
            f"image must be a path, bytes, a PIL image or a numpy array, not {type(array).__name__}"
        )
    a = array[..., 0] if array.ndim == 3 and array.shape[2] == 1 else array
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ValueError(f"a numpy image is H×W, H×W×3 or H×W×4, got shape {array.shape}")
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    elif np.issubdtype(a.dtype, np.floating):
        a = (np.clip(np.nan_to_num(a), 0.0, 1.0) * 255).round().astype(np.uint8)
    elif a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    return Image.fromarray(np.ascontiguousarray(a))


def run_request(
    instruction: str,
    *,
    vlm: str | None = None,
    space: str | Mapping[str, Any] | None = None,
    truth: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON part of a run request (everything but the image)."""
    req: dict[str, Any] = {"instruction": instruction}
    if vlm is not None:
        req["vlm"] = vlm
    if space is not None:
        req["space"] = {"type": space} if isinstance(space, str) else dict(space)
    if truth is not None:
        req["truth"] = {k: list(v) for k, v in truth.items()}
    if config:
        req["config"] = dict(config)
    return req


def _files(image: ImageInput, request: Mapping[str, Any]) -> dict[str, Any]:
    data, name = encode_image(image)
    return {
        "image": (name, data, "application/octet-stream"),
        "request": (None, json.dumps(request), "application/json"),
    }


def _raise_for(response: httpx.Response) -> None:
    if response.status_code < 400:
        return
    try:
        err = response.json()["error"]
        code, message, where = str(err["code"]), str(err["message"]), err.get("field")
    except (ValueError, KeyError, TypeError):
        code, message, where = "http_error", response.text[:200] or response.reason_phrase, None
    raise APIError(response.status_code, code, message, where)


def _failure(exc: httpx.HTTPError, url: str) -> APIError:
    if isinstance(exc, httpx.TimeoutException):
        return APIError(None, "timeout", f"{url} did not answer in time ({type(exc).__name__})")
    return APIError(None, "unreachable", f"cannot reach {url}: {type(exc).__name__}: {exc}")


class SSEParser:
    """Server-Sent Events from lines of text: each complete event's JSON data."""

    def __init__(self) -> None:
        self._data: list[str] = []

    def feed(self, line: str) -> dict[str, Any] | None:
        if line == "":
            if not self._data:
                return None
            text, self._data = "\n".join(self._data), []
            try:
                event = json.loads(text)
            except ValueError:
                return None
            return event if isinstance(event, dict) else None
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        if name == "data":
            self._data.append(value[1:] if value.startswith(" ") else value)
        return None


def _events(lines: Iterable[str]) -> Iterator[dict[str, Any]]:
    parser = SSEParser()
    for line in lines:
        event = parser.feed(line.rstrip("\r"))
        if event is not None:
            yield event
            if event.get("type") in FINAL:
                return


class _Base:
    def __init__(self, url: str, token: str | None, timeout: float) -> None:
        self.url = url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.timeout = httpx.Timeout(timeout)
        self.waiting = httpx.Timeout(timeout, read=None)  # a run takes as long as it takes

    def _upload(
        self, image: ImageInput, instruction: str, config: Mapping[str, Any]
    ) -> dict[str, Any]:
        """The multipart body of a run: the image and its request (``config``'s ``vlm``,
        ``space`` and ``truth``, the rest the run's settings)."""
        own = {k: config[k] for k in ("vlm", "space", "truth") if k in config}
        settings = {k: v for k, v in config.items() if k not in own}
        return _files(image, run_request(instruction, config=settings, **own))


class Client(_Base):
    """A synchronous client of ``url`` (``token``: the server's bearer token; ``timeout``:
    seconds for each request; a run waited on may take longer)."""

    def __init__(self, url: str, token: str | None = None, timeout: float = 60.0) -> None:
        super().__init__(url, token, timeout)
        self.http = httpx.Client(base_url=self.url, headers=self.headers, timeout=self.timeout)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def _call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self.http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise _failure(exc, self.url) from None
        _raise_for(response)
        return response

    def run(self, image: ImageInput, instruction: str, **config: Any) -> RunResult:
        """Run PIVOT and wait for the result. ``config``: ``vlm``, ``space`` ("point",
        "arrow" or {"type", "origin", "max_length"}), ``truth`` ({"point": [x, y]} or
        {"box": [...]}) and the run's settings (iterations, samples, init_samples, parallel,
        aggregate, top_k, seed, prompt, early_stop, max_calls)."""
        response = self._call(
            "POST", "/v1/runs", params={"wait": "true"},
            files=self._upload(image, instruction, config),
            timeout=self.waiting,
        )  # fmt: skip
        return RunResult.from_json(response.json())

    def submit(self, image: ImageInput, instruction: str, **config: Any) -> str:
        """Start a run (as :meth:`run` takes it) and return its id at once."""
        response = self._call("POST", "/v1/runs", params={"wait": "false"},
                              files=self._upload(image, instruction, config))  # fmt: skip
        return str(response.json()["id"])

    def get(self, run_id: str) -> RunResult:
        return RunResult.from_json(self._call("GET", f"/v1/runs/{run_id}").json())

    def cancel(self, run_id: str) -> RunResult:
        """Cancel a queued or running run; its result once it has stopped."""
        response = self._call("DELETE", f"/v1/runs/{run_id}", timeout=self.waiting)
        return RunResult.from_json(response.json())

    def list_runs(self, limit: int = 20) -> list[RunResult]:
        """The most recent runs, newest first."""
        runs = self._call("GET", "/v1/runs", params={"limit": limit}).json()["runs"]
        return [RunResult.from_json(r) for r in runs]

    def events(self, run_id: str, after: int = 0) -> Iterator[dict[str, Any]]:
        """The run's events, past ones first: ``{"type": "call", ...}`` per finished call,
        then the final one (its ``type`` is the final status), after which it ends."""
        try:
            with self.http.stream(
                "GET", f"/v1/runs/{run_id}/events", params={"after": after},
                timeout=self.waiting,
            ) as response:  # fmt: skip
                if response.status_code >= 400:
                    response.read()
                    _raise_for(response)
                yield from _events(response.iter_lines())
        except httpx.HTTPError as exc:
            raise _failure(exc, self.url) from None

    def wait(self, run_id: str) -> RunResult:
        """The run once it has finished."""
        for _ in self.events(run_id):
            pass
        return self.get(run_id)

    def trace(self, run_id: str) -> dict[str, Any]:
        return self._call("GET", f"/v1/runs/{run_id}/trace").json()

    def image(self, run_id: str, name: str) -> bytes:
        return self._call("GET", f"/v1/runs/{run_id}/images/{name}").content

    def health(self) -> dict[str, Any]:
        try:
            response = self.http.get("/healthz")
        except httpx.HTTPError as exc:
            raise _failure(exc, self.url) from None
        return response.json()


class AsyncClient(_Base):
    """:class:`Client` for asyncio: the same methods, awaited (``events`` is async)."""

    def __init__(self, url: str, token: str | None = None, timeout: float = 60.0) -> None:
        super().__init__(url, token, timeout)
        self.http = httpx.AsyncClient(base_url=self.url, headers=self.headers, timeout=self.timeout)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self.http.aclose()

    async def _call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = await self.http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise _failure(exc, self.url) from None
        _raise_for(response)
        return response

    async def run(self, image: ImageInput, instruction: str, **config: Any) -> RunResult:
        response = await self._call(
            "POST", "/v1/runs", params={"wait": "true"},
            files=self._upload(image, instruction, config),
            timeout=self.waiting,
        )  # fmt: skip
        return RunResult.from_json(response.json())

    async def submit(self, image: ImageInput, instruction: str, **config: Any) -> str:
        response = await self._call("POST", "/v1/runs", params={"wait": "false"},
                                    files=self._upload(image, instruction, config))  # fmt: skip
        return str(response.json()["id"])

    async def get(self, run_id: str) -> RunResult:
        return RunResult.from_json((await self._call("GET", f"/v1/runs/{run_id}")).json())

    async def cancel(self, run_id: str) -> RunResult:
        response = await self._call("DELETE", f"/v1/runs/{run_id}", timeout=self.waiting)
        return RunResult.from_json(response.json())

    async def events(self, run_id: str, after: int = 0) -> AsyncIterator[dict[str, Any]]:
        parser = SSEParser()
        try:
            async with self.http.stream(
                "GET", f"/v1/runs/{run_id}/events", params={"after": after},
                timeout=self.waiting,
            ) as response:  # fmt: skip
                if response.status_code >= 400:
                    await response.aread()
                    _raise_for(response)
                async for line in response.aiter_lines():
                    event = parser.feed(line.rstrip("\r"))
                    if event is not None:
                        yield event
                        if event.get("type") in FINAL:
                            return
        except httpx.HTTPError as exc:
            raise _failure(exc, self.url) from None
