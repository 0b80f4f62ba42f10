"""Shared fixtures: small real images written to disk, and one local HTTP server for the
session (tests/fakes/servers.py), scripted afresh by each test that asks for it."""

from __future__ import annotations

import gc
import os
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
# is made, hundreds in all. From the system's CA folder that takes 0.3 ms, from its one-file
# bundle (SSL_CERT_FILE, or certifi's) 22 ms: trust the same certificates, from the folder.
_CA_FOLDER = ssl.get_default_verify_paths().capath
if _CA_FOLDER and os.path.isdir(_CA_FOLDER):
    os.environ.pop("SSL_CERT_FILE", None)
    os.environ["SSL_CERT_DIR"] = _CA_FOLDER


@pytest.fixture
def photo(tmp_path: Path) -> Path:
    """A 320×240 textured RGB PNG."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:240, 0:320]
    arr = np.stack([x % 256, y % 256, (x + y) % 256], -1) * 0.6 + rng.integers(0, 80, (240, 320, 3))
    path = tmp_path / "photo.png"
    Image.fromarray(arr.clip(0, 255).astype(np.uint8)).save(path)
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
# imports them once. Every other module is a group of its own, as with --dist loadscope.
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
    """``-n auto``: one worker more than this process may use cores, as about a third of the
    suite's time is spent waiting on the processes, servers and browser it starts
    (PYTEST_XDIST_AUTO_NUM_WORKERS, when set, decides instead)."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) + 1


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        group = "sdks" if item.path.name in SHARED_WORKER else item.path.as_posix()
        item.add_marker(pytest.mark.xdist_group(group))


def pytest_collection_finish(session: pytest.Session) -> None:
    """What collection imported lives to the end: keep it out of every later garbage
    collection (each full one otherwise walks torch's, gradio's and ray's objects)."""
    gc.freeze()


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Collect once, then freeze what is left: pytest's closing check for unraisable
    exceptions collects five times more, and each would walk the whole heap again. Garbage
    is still collected, with that check listening, by the collection here."""
    gc.collect()
    gc.freeze()
