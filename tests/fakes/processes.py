"""``pivot-vlm`` as real background processes, for what only processes show: two commands on
one folder at once, signals, a process killed mid-run."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from fakes.cli import environment


def start(*args: str, cwd: Path) -> subprocess.Popen[str]:
    """``python -m pivot_vlm ARGS`` started in the background in ``cwd`` (no provider set)."""
    return subprocess.Popen(
        [sys.executable, "-m", "pivot_vlm", *args],
        cwd=cwd,
        env=environment(cwd),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(path: Path, timeout_s: float = 60.0) -> None:
    """Until ``path`` exists (a process has got that far), at most ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear in {timeout_s} s")
        time.sleep(0.02)


def finish(p: subprocess.Popen[str], timeout_s: float = 60.0) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) once ``p`` ends; killed after ``timeout_s``."""
    try:
        out, err = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return p.returncode, out, err
