"""A real provider end to end through the CLI: a local OpenAI-protocol server, the cache,
costs, and key hygiene in every file a run writes."""

from __future__ import annotations

import json
from pathlib import Path

from fakes.cli import cli, one_line_error
from fakes.servers import Reply, serve

KEY = "sk-test-SECRET-7f3a9"


def chat(text: str) -> Reply:
    return Reply(
        200,
        {
            "id": "c1",
            "object": "chat.completion",
            "created": 0,
            "model": "gpt-4o-2024-08-06",
            "choices": [
                {
                    "index": 0,
                    "finish_reason": "stop",
                    "message": {"role": "assistant", "content": text},
                }
            ],
            "usage": {"prompt_tokens": 1000, "completion_tokens": 20, "total_tokens": 1020},
        },
    )


def files_under(*roots: Path) -> list[Path]:
    return [
        p for root in roots for p in ([root] if root.is_file() else root.rglob("*")) if p.is_file()
    ]


def test_openai_protocol_run_is_costed_cached_and_keeps_the_key_secret(
    photo: Path, tmp_path: Path
) -> None:
    out, cache = tmp_path / "out", tmp_path / "cache.sqlite"
    with serve(lambda req: chat('Label 2 fits.\n{"points": [2, 1]}')) as server:
        args = [
            "run",
            str(photo),
            "Point at the cup.",
            "--vlm",
            "openai:gpt-4o",
            "--base-url",
            f"{server.url}/v1",
            "--cache",
            str(cache),
            "--json",
            "-n",
            "2",
            "-e",
            "2",
        ]
        first = cli(*args, "--out", str(out), env={"OPENAI_API_KEY": KEY})
        assert first.returncode == 0, first.stderr
        data = json.loads(first.stdout)
        assert data["calls"] == 4 and not data["vlm"]["simulated"]
        # 4 calls × (1000 in, 20 out) at gpt-4o's list price of $2.50 / $10 per million tokens
        assert abs(data["usage"]["cost_usd"] - 4 * (1000 * 2.5 + 20 * 10) / 1e6) < 1e-9
        assert len(server.requests) == 4
        assert all(r.headers["authorization"] == f"Bearer {KEY}" for r in server.requests)

        again = cli(*args, "--out", str(tmp_path / "again"), env={"OPENAI_API_KEY": KEY})
        assert again.returncode == 0, again.stderr
        assert len(server.requests) == 4  # every call came from the cache
        assert json.loads(again.stdout)["usage"]["cost_usd"] == 0
        trace = json.loads((tmp_path / "again" / "trace.json").read_text())
        assert all(it["cached"] for it in trace["iterations"])

    written = files_under(out, tmp_path / "again", tmp_path / "cache.sqlite")
    written += list(tmp_path.glob("cache.sqlite*"))
    assert len(written) > 5
    for path in written:
        assert KEY.encode() not in path.read_bytes(), path
    assert KEY not in first.stderr + first.stdout + again.stderr + again.stdout


def test_rejected_key_fails_fast_with_one_line(photo: Path, tmp_path: Path) -> None:
    body = {
        "error": {"message": f"Incorrect API key provided: {KEY}", "type": "invalid_request_error"}
    }
    with serve(lambda req: Reply(401, body)) as server:
        p = cli(
            "run",
            str(photo),
            "x",
            "--vlm",
            "openai:gpt-4o",
            "--base-url",
            f"{server.url}/v1",
            "--out",
            str(tmp_path / "o"),
            "-n",
            "1",
            "-e",
            "2",
            env={"OPENAI_API_KEY": KEY},
        )
        # at most one request per instance, none sent twice: a 401 is not retried (the
        # second instance's request may not have left when the first 401 stops the run)
        bodies = [json.dumps(r.body, sort_keys=True) for r in server.requests]
        assert 1 <= len(bodies) <= 2 and len(set(bodies)) == len(bodies)
    line = one_line_error(p, after_progress=True)  # the run stops at the first 401
    assert "HTTP 401" in line and "Incorrect API key" in line and KEY not in p.stderr
    for path in files_under(tmp_path / "o"):
        assert KEY.encode() not in path.read_bytes(), path


def test_rate_limits_are_retried_after_the_servers_delay(photo: Path, tmp_path: Path) -> None:
    replies = [
        Reply(429, {"error": {"message": "slow down"}}, {"Retry-After": "0.2"}),
        Reply(500, {"error": {"message": "oops"}}),
    ]

    def script(req: object) -> Reply:
        return replies.pop(0) if replies else chat('{"points": [1]}')

    with serve(script) as server:
        p = cli(
            "run",
            str(photo),
            "x",
            "--vlm",
            "vllm:qwen",
            "--base-url",
            f"{server.url}/v1",
            "--out",
            str(tmp_path / "o"),
            "-n",
            "1",
            "-e",
            "1",
            "--json",
        )
        assert p.returncode == 0, p.stderr
        assert len(server.requests) == 3 and "warning" not in p.stderr


def test_price_overrides_and_a_cost_budget(photo: Path, tmp_path: Path) -> None:
    prices = tmp_path / "prices.toml"
    prices.write_text('["vllm:qwen"]\ninput = 1000.0\noutput = 0.0\n')  # $1 per 1000-token call
    with serve(lambda req: chat('{"points": [1]}')) as server:
        p = cli(
            "run",
            str(photo),
            "x",
            "--vlm",
            "vllm:qwen",
            "--base-url",
            f"{server.url}/v1",
            "--prices",
            str(prices),
            "--max-cost",
            "2.5",
            "-n",
            "5",
            "-e",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--json",
        )
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["calls"] == 3 and data["usage"]["cost_usd"] == 3.0  # the 3rd started under $2.5
    trace = json.loads((tmp_path / "o" / "trace.json").read_text())
    assert trace["answer"]["instances"][0]["stop"] == "max_cost"


def test_cache_is_on_by_default_for_real_models_and_can_be_bypassed(
    photo: Path, tmp_path: Path
) -> None:
    cache = tmp_path / "default.sqlite"
    with serve(lambda req: chat('{"points": [1]}')) as server:
        args = [
            "run",
            str(photo),
            "x",
            "--vlm",
            "vllm:qwen",
            "--base-url",
            f"{server.url}/v1",
            "-n",
            "1",
            "-e",
            "1",
            "--json",
        ]
        env = {"PIVOT_CACHE": str(cache)}
        for _ in range(2):
            assert cli(*args, "--out", str(tmp_path / "a"), env=env).returncode == 0
        assert len(server.requests) == 1 and cache.is_file()
        assert cli(*args, "--no-cache", "--out", str(tmp_path / "b"), env=env).returncode == 0
        assert len(server.requests) == 2


def test_direct_pointing_baseline_through_a_real_server(tmp_path: Path) -> None:
    """`pivot-vlm point`: Qwen2.5-VL answers in pixels of the image it was sent (downscaled
    to --max-side), and the CLI maps them back to the original."""
    from PIL import Image

    big = tmp_path / "big.png"
    Image.new("RGB", (2000, 1000), (90, 120, 150)).save(big)
    out = tmp_path / "direct"
    with serve(lambda req: chat('[{"point_2d": [400, 100], "label": "mug"}]')) as s:
        p = cli(
            "point",
            str(big),
            "the mug",
            "--vlm",
            "openai:qwen2.5-vl-7b",
            "--base-url",
            f"{s.url}/v1",
            "--point-format",
            "qwen2.5-vl",
            "--max-side",
            "1000",
            "--out",
            str(out),
            "--json",
            env={"OPENAI_API_KEY": KEY},
        )
        (request,) = s.requests
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["pixel"] == [800.0, 200.0]  # sent at 1000×500: twice the reply's pixels
    assert summary["usage"]["input_tokens"] == 1000 and not summary["vlm"]["simulated"]
    content = request.body["messages"][-1]["content"]
    assert any(part.get("type") == "image_url" for part in content)
    assert json.loads((out / "direct.json").read_text())["response"].startswith('[{"point_2d"')
    assert Image.open(out / "direct.png").size == (2000, 1000)
    assert all(KEY not in f.read_text(errors="ignore") for f in files_under(out))


def test_direct_pointing_without_a_point_fails_cleanly(photo: Path, tmp_path: Path) -> None:
    with serve(lambda req: chat("I cannot see a mug here.")) as s:
        p = cli(
            "point",
            str(photo),
            "the mug",
            "--vlm",
            "openai:gpt-4o",
            "--base-url",
            f"{s.url}/v1",
            "--out",
            str(tmp_path / "d"),
            env={"OPENAI_API_KEY": KEY},
        )
    assert "no gemini point found in the reply: I cannot see a mug here." in one_line_error(p)
    assert json.loads((tmp_path / "d" / "direct.json").read_text())["pixel"] is None


def test_nothing_listening_fails_in_seconds_with_one_line(photo: Path, tmp_path: Path) -> None:
    import socket
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.perf_counter()
    p = cli(
        "run", str(photo), "x", "--vlm", "vllm:some-model", "--base-url",
        f"http://127.0.0.1:{port}/v1", "--out", str(tmp_path / "o"),
    )  # fmt: skip
    assert time.perf_counter() - start < 20  # no minutes of backoff for a server not running
    assert "cannot reach" in one_line_error(p, after_progress=True)
    assert json.loads((tmp_path / "o" / "trace.json").read_text())["error"]
