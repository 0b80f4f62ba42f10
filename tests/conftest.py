"""Shared fixtures: small real images written to disk, and one local HTTP server for the
session (tests/fakes/servers.py), scripted afresh by each test that asks for it."""

from __future__ import annotations

import gc
import io
import os
import re
import ssl
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fakes.servers import FakeServer, serve

# The suite starts many Python processes (the CLI, servers, workers): where the environment
# says PYTHONDONTWRITEBYTECODE, each would compile the package afresh. Let them share
# __pycache__ (git ignores it), as an ordinary checkout does.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

# No test makes a TLS connection, yet every provider's SDK client builds a TLS context when it
# is made, hundreds in all. From the system's one-file CA bundle that takes 22 ms, from its
# hashed CA folder 0.3 ms. Where the folder holds the system's certificates and no other
# bundle or folder was chosen (a bundle in that folder is the system's, as on Debian), the
# suite trusts them from the folder.
_FOLDER = os.path.realpath(ssl.get_default_verify_paths().openssl_capath)
_BUNDLE, _DIR = os.environ.get("SSL_CERT_FILE"), os.environ.get("SSL_CERT_DIR")
if (
    os.path.isdir(_FOLDER)
    and any(re.fullmatch(r"[0-9a-f]{8}\.\d+", name) for name in os.listdir(_FOLDER))
    and (_BUNDLE is None or os.path.dirname(os.path.realpath(_BUNDLE)) == _FOLDER)
    and (_DIR is None or os.path.realpath(_DIR) == _FOLDER)
):
    os.environ.pop("SSL_CERT_FILE", None)
    os.environ["SSL_CERT_DIR"] = _FOLDER


@pytest.fixture(scope="session")
def _photo_png() -> bytes:
    """The bytes of ``photo``, encoded once per worker (encoding it takes ~10 ms)."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:240, 0:320]
    arr = np.stack([x % 256, y % 256, (x + y) % 256], -1) * 0.6 + rng.integers(0, 80, (240, 320, 3))
    buf = io.BytesIO()
    Image.fromarray(arr.clip(0, 255).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture
def photo(tmp_path: Path, _photo_png: bytes) -> Path:
    """A 320×240 textured RGB PNG."""
    path = tmp_path / "photo.png"
    path.write_bytes(_photo_png)
    return path


@pytest.fixture(scope="session")
def _http_server() -> Iterator[FakeServer]:
    with serve([]) as srv:
        yield srv


@pytest.fixture
def server(_http_server: FakeServer) -> Iterator[Callable[..., FakeServer]]:
    """``server(*replies)`` or ``server(function_of_request)``: the session's HTTP server,
    its request log cleared, scripted afresh for this test."""

    def script(*replies: object) -> FakeServer:
        _http_server.requests.clear()
        if len(replies) == 1 and callable(replies[0]):
            _http_server.script = replies[0]  # type: ignore[assignment]
        else:
            _http_server.script = list(replies)  # type: ignore[arg-type]
        return _http_server

    yield script
    _http_server.script = []


# Test modules that import the same slow-to-import libraries (torch and transformers, the
# Anthropic and Gemini SDKs: 4-5 s of CPU together) run in one pytest-xdist worker, which then
# imports them once (--dist loadgroup). Every other module is a group of its own.
SHARED_WORKER = frozenset(
    {
        "test_anthropic.py",
        "test_context_providers.py",
        "test_gemini.py",
        "test_hf_datasets.py",
        "test_hf_local.py",
        "test_provider_contract.py",
        "test_secrets.py",
        "test_secrets_e2e.py",
    }
)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: one worker more than the cores this process may use, as about a third of
    the suite's time is spent waiting on the processes, servers and browser it starts
    (PYTEST_XDIST_AUTO_NUM_WORKERS, when set, decides instead; ``-n logical`` is xdist's)."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS") or config.option.numprocesses != "auto":
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) + 1


@pytest.hookimpl(tryfirst=True)  # marked before any plugin reads the marks
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        group = "sdks" if item.path.name in SHARED_WORKER else item.path.as_posix()
        item.add_marker(pytest.mark.xdist_group(group))


def pytest_collection_finish(session: pytest.Session) -> None:
    """What collection imported lives to the end: keep it out of every later garbage
    collection (each full one otherwise walks torch's, gradio's and ray's objects)."""
    gc.freeze()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Collect once, then freeze what is left: pytest's (≥ 8.4) closing check for unraisable
    exceptions collects five times more, and each would walk the whole heap again. Garbage
    is still collected, with that check listening, by the collection here."""
    gc.collect()
    gc.freeze()
