"""The ``pivot-vlm`` application: every command family registered on one Typer app, and the
entry point that turns usage errors into one line on stderr."""

from __future__ import annotations

import functools
import sys
import warnings
from typing import Any

import typer

from pivot_vlm.cli import metavars
from pivot_vlm.cli.arrows import arrows_cmd
from pivot_vlm.cli.common import err
from pivot_vlm.cli.evaluate import benchmark_cmd, eval_cmd
from pivot_vlm.cli.point import point_cmd
from pivot_vlm.cli.run import example_cmd, report_cmd, run_cmd
from pivot_vlm.cli.serve import serve_cmd
from pivot_vlm.cli.signals import terminating_as_interrupt
from pivot_vlm.cli.worlds import offline_cmd, sim_cmd
from pivot_vlm.errors import one_line

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="PIVOT: Prompting with Iterative Visual Optimization for vision-language models.",
)
app.command("run")(run_cmd)
app.command("example")(example_cmd)
app.command("point")(point_cmd)
app.command("report")(report_cmd)
app.command("eval")(eval_cmd)
app.command("benchmark")(benchmark_cmd)
app.command("arrows")(arrows_cmd)
app.command("sim")(sim_cmd)  # MuJoCo is imported only when the command runs
app.command("offline")(offline_cmd)
app.command("serve")(serve_cmd)


def _one_line_warning(message: Warning | str, *_: object, **__: object) -> None:
    """A Python warning as one ``warning:`` line on stderr, with no source line."""
    err.print(f"warning: {one_line(message)}", markup=False)  # type: ignore[arg-type]


@functools.cache
def _command() -> Any:
    """The Click command tree of :data:`app`, built once a process: building it reads every
    command's signature, about 10 ms."""
    return metavars.apply(typer.main.get_command(app))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``pivot-vlm`` script: usage errors, too, are one line on stderr."""
    args = sys.argv[1:] if argv is None else argv
    if not args:
        args = ["--help"]
    with terminating_as_interrupt() as caught, warnings.catch_warnings():
        warnings.showwarning = _one_line_warning
        try:
            code = _command().main(args=args, prog_name="pivot-vlm", standalone_mode=False)
        except typer.Abort:
            err.print("interrupted", markup=False)
            code = 130
        except Exception as exc:
            # Click's usage errors (Typer vendors Click and exports none of its error classes)
            if not (hasattr(exc, "format_message") and hasattr(exc, "exit_code")):
                raise
            ctx = getattr(exc, "ctx", None)
            where = ctx.command_path if ctx is not None else "pivot-vlm"
            err.print(f"error: {exc.format_message()} (see {where} --help)", markup=False)
            code = exc.exit_code
    sys.exit(caught.exit_code(code if isinstance(code, int) else 0))
