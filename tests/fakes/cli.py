"""The ``pivot-vlm`` command line as tests drive it.

:func:`cli` runs ``pivot_vlm.cli.main(argv)`` in this process, as a user's shell would run the
command: no provider configured in the environment, a fresh working folder, the completion
cache inside it, stdout and stderr captured apart and the exit status kept. It answers a
:class:`subprocess.CompletedProcess`, so a test reads it exactly as it would read a real
process. :func:`cli_process` is the real process (``python -m pivot_vlm``), for the few tests
that are about the process itself: the entry point, what reaches the terminal, signals.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

# No provider is configured in a test's environment.
HIDDEN_ENV = (
    "PIVOT_VLM",
    "PIVOT_DEBUG",
    "OPENAI_API_KEY",
    "OPENAI_BASE_URL",
    "ANTHROPIC_API_KEY",
    "GEMINI_API_KEY",
    "GOOGLE_API_KEY",
    "OLLAMA_HOST",
    "VLLM_BASE_URL",
)


def environment(cwd: Path, env: dict[str, str] | None = None) -> dict[str, str]:
    """A test's process environment: no provider configured, the completion cache in
    ``cwd``, then ``env``."""
    full = {k: v for k, v in os.environ.items() if k not in HIDDEN_ENV}
    full["PIVOT_CACHE"] = str(cwd / "cache.sqlite")  # never the user's cache
    full.update(env or {})
    return full


@contextlib.contextmanager
def _folder(cwd: Path | None) -> Iterator[Path]:
    """``cwd``, or a fresh folder removed afterwards: a command never writes into the repo,
    and a test run leaves no folder behind."""
    if cwd is not None:
        yield cwd
        return
    with tempfile.TemporaryDirectory(prefix="pivot-cli-", ignore_cleanup_errors=True) as tmp:
        yield Path(tmp)


def cli(
    *args: str, env: dict[str, str] | None = None, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """``pivot-vlm ARGS`` in this process: its exit status, stdout and stderr."""
    from pivot_vlm.cli import main

    saved_env, saved_cwd = dict(os.environ), os.getcwd()
    out, err = io.StringIO(), io.StringIO()
    with _folder(cwd) as folder:
        os.environ.clear()
        os.environ.update(environment(folder, env))
        os.chdir(folder)
        try:
            with redirect_stdout(out), redirect_stderr(err):
                try:
                    main(list(args))
                    code: object = 0
                except SystemExit as exc:
                    code = exc.code
        finally:
            os.chdir(saved_cwd)
            os.environ.clear()
            os.environ.update(saved_env)
    if code is None:
        code = 0
    elif not isinstance(code, int):  # sys.exit("message"): printed, status 1
        err.write(f"{code}\n")
        code = 1
    return subprocess.CompletedProcess(["pivot-vlm", *args], code, out.getvalue(), err.getvalue())


def cli_process(
    *args: str,
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
    command: tuple[str, ...] | None = None,
) -> subprocess.CompletedProcess[str]:
    """``pivot-vlm ARGS`` as a real process (``python -m pivot_vlm`` unless ``command``)."""
    with _folder(cwd) as folder:
        return subprocess.run(
            [*(command or (sys.executable, "-m", "pivot_vlm")), *args],
            capture_output=True,
            text=True,
            env=environment(folder, env),
            cwd=folder,
            timeout=120,
        )


def one_line_error(p: subprocess.CompletedProcess[str], after_progress: bool = False) -> str:
    """The single ``error:`` line of a failed command; bad input fails before any progress."""
    assert p.returncode != 0, p.stdout
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert [ln for ln in lines if ln.startswith("error: ")] == lines[-1:], p.stderr
    assert after_progress or len(lines) == 1, p.stderr
    return lines[-1]
