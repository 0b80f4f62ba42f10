"""No secret in any output, end to end: the providers against a real local server with a base
URL holding a password and a ``?key=`` (the requests carry them, nothing shown does), and the
CLI's runs (answered, refused with a 401, nothing listening), whose stdout, stderr and every
file written under ``--out`` and the ``--cache`` file are scanned for the secrets."""

from __future__ import annotations

import asyncio
import base64
import logging
import sqlite3
from contextlib import closing
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest

from fakes.cli import cli, one_line_error
from fakes.servers import Reply, free_port, serve
from pivot_vlm.errors import VLMAuthError, VLMConnectionError
from pivot_vlm.vlm.base import Message, TextPart

# Every secret holds the word SECRET, so a scan for it finds any of them, or a piece of one.
PASSWORD, QUERY_KEY = "pw-SECRET-1a2b", "qk-SECRET-3c4d"
BASIC = base64.b64encode(f"user:{PASSWORD}".encode()).decode()  # what the Basic header carries
MESSAGES = [Message("user", (TextPart("Which label?"),))]


# --- the providers against a real server --------------------------------------------------------

KEYS = {"openai": "sk-test-SECRET-o1", "anthropic": "sk-ant-SECRET-a1", "gemini": "AIzaSECRET-g1"}


def _vlm(name: str, server_url: str) -> Any:
    """Provider ``name`` at the server, through a base URL with a password and a ``?key=``."""
    base = server_url.replace("http://", f"http://user:{PASSWORD}@")
    if name == "openai":
        from pivot_vlm.vlm.openai_compat import OpenAIVLM

        url = f"{base}/v1?key={QUERY_KEY}"
        return OpenAIVLM("gpt-test", base_url=url, api_key=KEYS[name], timeout_s=5)
    if name == "anthropic":
        from pivot_vlm.vlm.anthropic import AnthropicVLM

        url = f"{base}?key={QUERY_KEY}"
        return AnthropicVLM("claude-x", base_url=url, api_key=KEYS[name], timeout_s=5)
    from pivot_vlm.vlm.gemini import GeminiVLM

    url = f"{base}/v1beta?key={QUERY_KEY}"
    return GeminiVLM("gemini-x", base_url=url, api_key=KEYS[name], timeout_s=5)


OK = {
    "openai": {
        "model": "gpt-test",
        "choices": [{"index": 0, "finish_reason": "stop", "message": {"content": "[1]"}}],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1},
    },
    "anthropic": {
        "type": "message",
        "role": "assistant",
        "model": "claude-x",
        "content": [{"type": "text", "text": "[1]"}],
        "stop_reason": "end_turn",
        "usage": {"input_tokens": 1, "output_tokens": 1},
    },
    "gemini": {
        "candidates": [{"content": {"parts": [{"text": "[1]"}], "role": "model"}, "index": 0}],
        "usageMetadata": {"promptTokenCount": 1, "candidatesTokenCount": 1},
    },
}
PATHS = {
    "openai": "/v1/chat/completions",
    "anthropic": "/v1/messages",
    "gemini": "/v1beta/models/gemini-x:generateContent",
}
KEY_HEADERS = {"anthropic": "x-api-key", "gemini": "x-goog-api-key"}


def _complete(vlm: Any) -> Any:
    async def go() -> Any:
        try:
            return await vlm.complete(MESSAGES)
        finally:
            await vlm.aclose()

    return asyncio.run(go())


@pytest.mark.parametrize("name", KEYS)
def test_the_request_carries_the_url_credentials(
    name: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    with serve(lambda req: Reply(200, OK[name])) as srv:
        vlm = _vlm(name, srv.url)
        assert _complete(vlm).text == "[1]"
        (req,) = srv.requests
    where = urlsplit(req.path)
    assert where.path == PATHS[name]  # the query is not spliced into the path
    assert parse_qs(where.query) == {"key": [QUERY_KEY]}
    basic = base64.b64encode(f"user:{PASSWORD}".encode()).decode()
    assert req.headers["authorization"] == f"Basic {basic}"  # the URL's user and password
    if name in KEY_HEADERS:
        assert req.headers[KEY_HEADERS[name]] == KEYS[name]
    assert "SECRET" not in vlm.name
    assert "SECRET" not in caplog.text  # what the SDKs log about the request


@pytest.mark.parametrize("name", KEYS)
def test_errors_never_show_the_url_credentials_or_the_key(
    name: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    key = KEYS[name]
    echo = (
        f"bad credentials: password {PASSWORD}, key {QUERY_KEY}, api key {key}, "
        f"header Bearer {key} given"
    )
    body = {"error": {"message": echo, "code": 401, "status": "UNAUTHENTICATED"}}
    with serve([Reply(401, body)]) as srv:
        with pytest.raises(VLMAuthError) as info:
            _complete(_vlm(name, srv.url))
        assert len(srv.requests) == 1
    text = str(info.value)
    assert "SECRET" not in text and "bad credentials" in text and "given" in text, text
    with pytest.raises(VLMConnectionError) as down:
        _complete(_vlm(name, f"http://127.0.0.1:{free_port()}"))
    assert "SECRET" not in str(down.value), down.value
    assert "SECRET" not in caplog.text


# --- the CLI: every output scanned ---------------------------------------------------------------

CLI = {  # --vlm, the key's variable, the base URL's path
    "openai": ("openai:gpt-4o", "OPENAI_API_KEY", "/v1"),
    "anthropic": ("anthropic:claude-x", "ANTHROPIC_API_KEY", ""),
    "gemini": ("gemini:gemini-x", "GEMINI_API_KEY", "/v1beta"),
}
ANSWER = '{"points": [2, 1]}'


def _answer(name: str) -> dict[str, Any]:
    """The provider's successful body, answering ANSWER."""
    body: Any = {k: v for k, v in OK[name].items()}
    if name == "openai":
        body["choices"] = [{"index": 0, "finish_reason": "stop", "message": {"content": ANSWER}}]
    elif name == "anthropic":
        body["content"] = [{"type": "text", "text": ANSWER}]
    else:
        body["candidates"] = [
            {"content": {"parts": [{"text": ANSWER}], "role": "model"}, "index": 0}
        ]
    return body


def _written(*roots: Path) -> list[Path]:
    return [p for root in roots if root.exists() for p in root.rglob("*") if p.is_file()]


@pytest.mark.parametrize("json_out", [False, True], ids=["text", "json"])
@pytest.mark.parametrize("outcome", ["answers", "refused", "unreachable"])
@pytest.mark.parametrize("name", CLI)
def test_no_secret_in_any_output_of_a_run(
    name: str, outcome: str, json_out: bool, photo: Path, tmp_path: Path
) -> None:
    spec, variable, path = CLI[name]
    key = KEYS[name]
    out, cache = tmp_path / "out", tmp_path / "cache" / "completions.sqlite"
    echo = f"invalid credentials {key} / {PASSWORD} / {QUERY_KEY} (Bearer {key})"
    refused = {"error": {"message": echo, "code": 401, "status": "UNAUTHENTICATED"}}

    def reply(req: object) -> Reply:
        return Reply(200, _answer(name)) if outcome == "answers" else Reply(401, refused)

    with serve(reply) as srv:
        where = srv.url if outcome != "unreachable" else f"http://127.0.0.1:{free_port()}"
        base = where.replace("http://", f"http://user:{PASSWORD}@") + f"{path}?key={QUERY_KEY}"
        args = ["run", str(photo), "Point at the cup.", "--vlm", spec, "--base-url", base]
        args += ["--out", str(out), "--cache", str(cache), "-n", "1", "-e", "2"]
        p = cli(*args, *(["--json"] if json_out else []), env={variable: key})
        requests = list(srv.requests)

    if outcome == "answers":
        assert p.returncode == 0, p.stderr
        with closing(sqlite3.connect(cache)) as db:
            assert db.execute("SELECT COUNT(*) FROM completions").fetchone()[0] >= 1
    else:
        line = one_line_error(p, after_progress=True)
        assert ("HTTP 401" if outcome == "refused" else "cannot reach") in line, line
    if outcome != "unreachable":  # the requests carried every credential
        assert requests and all(r.headers["authorization"] == f"Basic {BASIC}" for r in requests)
        assert all(parse_qs(urlsplit(r.path).query) == {"key": [QUERY_KEY]} for r in requests)
        if name in KEY_HEADERS:
            assert all(r.headers[KEY_HEADERS[name]] == key for r in requests)
    assert (out / "trace.json").is_file() and (out / "report.html").is_file()

    files = _written(out, cache.parent)
    assert any(f.name.startswith("completions.sqlite") for f in files)
    for shown in (p.stdout, p.stderr):
        assert "SECRET" not in shown and BASIC not in shown, shown
    for f in files:
        data = f.read_bytes()
        assert b"SECRET" not in data and BASIC.encode() not in data, f
