"""Help screens that read well: flags show as flags (no ``<bool>``), and values show a
meaningful placeholder (PATH, DIR, N, SPEC, …) instead of Typer's ``<str>``/``<int>``."""

from __future__ import annotations

from typing import Any

# By option name; anything else falls back to its type below.
_BY_NAME = {
    "--out": "DIR", "--data": "DIR", "--cache": "FILE", "--prices": "FILE",
    "--vlm": "SPEC", "--allow-vlm": "PATTERN", "--base-url": "URL", "--host": "HOST",
    "--token": "TOKEN", "--cors": "ORIGIN", "--prompt": "NAME|FILE", "--device": "DEVICE",
    "--space": "point|arrow", "--origin": "center|bottom|X,Y", "--aggregate": "fit|vlm",
    "--image-format": "png|jpeg", "--detail": "low|high|auto", "--init": "uniform|direct",
    "--point-format": "FORMAT", "--layout": "ORDER", "--sim-target": "X,Y",
    "--sim-box": "X0,Y0,X1,Y1", "--grid": "AXIS=V1,V2", "--split": "NAME",
    "--executor": "local|ray", "--dataset": "NAME", "--colors": "C1,C2", "--system": "TEXT",
    "--sim-latency": "SECONDS", "--timeout": "SECONDS", "--grace": "SECONDS",
    "--max-cost": "USD", "--early-stop": "FRACTION", "--max-length": "PX", "--max-side": "PX",
    "--radius": "PX", "--temperature": "T", "--max-upload": "MB", "--max-steps": "N",
    "--agree-stop": "FRACTION", "--zoom-min": "FRACTION", "--init-samples": "N|area",
}  # fmt: skip
_BY_TYPE = {"int": "N", "float": "NUM", "str": "TEXT", "Path": "PATH", "list[str]": "TEXT"}


def apply(command: Any) -> Any:
    """Set every option's and argument's help placeholder on a Click command tree; returns it."""
    for param in getattr(command, "params", ()):
        if getattr(param, "is_flag", False):
            param.metavar = ""
        elif param.param_type_name == "argument":  # its name says it: no <str> beside it
            param.metavar = param.name.upper()
            param.display_type_rich = lambda ctx: None
        elif param.metavar is None:
            long = next((o for o in param.opts if o.startswith("--")), "")
            kind = param.bare_type()
            param.metavar = _BY_NAME.get(long) or _BY_TYPE.get(kind, kind.upper())
    make_help = command.get_help_option

    def help_option(ctx: Any) -> Any:  # --help is made when parsing: a flag too
        option = make_help(ctx)
        if option is not None:
            option.metavar = ""
        return option

    command.get_help_option = help_option
    for sub in getattr(command, "commands", {}).values():
        apply(sub)
    return command
