"""A real browser for the web demo's test: Debian's ``chromium`` driven by selenium through
``chromium-driver``, headless, offline (selenium-manager never asked to download anything),
with Chrome's performance log on so a test can list every URL the page requested."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from fakes.cli import environment
from fakes.servers import free_port

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")

FLAGS = (
    "--headless=new",
    "--no-sandbox",  # CI runs as root
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--window-size=1280,1400",  # the page fits; a larger one costs Chromium more to paint
)


def missing() -> str | None:
    """Why no browser can run here, or None."""
    for path, package in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not path.exists():
            return f"{path} is not installed (apt-get install {package}; .ci/run does)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (the dev extra has it)"
    return None


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless Chromium with a fresh profile, quit and removed afterwards."""
    os.environ["SE_OFFLINE"] = "1"  # selenium-manager: never download a driver or browser
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="pivot-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    try:
        driver.set_page_load_timeout(60)
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def requested_urls(driver: Any) -> list[str]:
    """Every URL a web page asked for since the log was last read (pages, scripts, styles,
    fonts, images, XHR/fetch, event streams, web sockets). The browser's own pages
    (``chrome://``, such as the new-tab page it opens at start) are not web pages and are
    left out; whatever a page of the server requests, anywhere, is in."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        params = message.get("params", {})
        if message.get("method") == "Network.requestWillBeSent":
            if urlsplit(params.get("documentURL", "")).scheme == "chrome":
                continue
            urls.append(params["request"]["url"])
        elif message.get("method") == "Network.webSocketCreated":
            urls.append(params["url"])
    return urls


def outside(urls: list[str], host: str = "127.0.0.1") -> list[str]:
    """The URLs that would leave ``host`` (data: and blob: URLs stay in the page)."""
    out = []
    for url in urls:
        parts = urlsplit(url)
        if parts.scheme in ("data", "blob"):
            continue
        if parts.hostname != host:
            out.append(url)
    return out


@contextmanager
def demo_server(data: Path, *args: str, ready_s: float = 120.0) -> Iterator[str]:
    """``pivot-vlm serve`` as a real process on 127.0.0.1 (its runs in ``data``), once its
    /healthz says the demo is ready; yields its base URL and stops it afterwards."""
    port = free_port()
    env = environment(data)
    log = (data / "server.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "pivot_vlm", "serve", "--data", str(data / "serve"),
         "--port", str(port), *args],
        stdout=log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + ready_s
        state = "not answering"
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                break
            try:
                with urllib.request.urlopen(f"{url}/healthz", timeout=2) as r:
                    state = json.load(r).get("demo", "?")
            except OSError:
                state = "not answering"
            if state == "ready" or state.startswith("failed"):
                break
            time.sleep(0.1)
        if state != "ready":
            log.flush()
            tail = (data / "server.log").read_text(errors="replace")[-2000:]
            raise AssertionError(f"the demo is {state} after {ready_s:g} s; the server:\n{tail}")
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
