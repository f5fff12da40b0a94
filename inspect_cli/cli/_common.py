"""What every command shares: the app, error handling, the --json output and the rich summary."""

from __future__ import annotations

import functools
import json
import logging
import sys
from collections.abc import Callable

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from ..errors import InspectError
from ..jsonutil import to_jsonable

app = typer.Typer(
    name="inspect",
    help="Post-excavation landscape inspection from the excavator's own stereo camera and LiDARs.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
err_console = Console(stderr=True)
log = logging.getLogger("inspect_cli")


INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT), as shells report it."""


def cli_errors(fn: Callable) -> Callable:
    """Turn an InspectError into one red line on stderr and exit code 1, Ctrl-C into one line and exit 130.

    Anything else is a bug and keeps its traceback. Every output is written under a temporary name and
    renamed when whole (io/atomic.py), so an interrupted command has written nothing.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InspectError as err:
            # Escaped: messages quote things like [fu, fv, pu, pv] that rich would take for markup.
            err_console.print(f"[bold red]error:[/] {escape(str(err))}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            err_console.print("interrupted; nothing written", highlight=False)
            raise typer.Exit(INTERRUPTED) from None

    return wrapper


def emit(summary: dict, as_json: bool, title: str) -> None:
    """Print ``summary`` as one JSON object on stdout with --json, and always a short table on stderr."""
    summary = to_jsonable(summary)
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
        sys.stdout.flush()
    if log.getEffectiveLevel() > logging.WARNING:
        return
    t = Table(title=title, show_header=False, title_justify="left")
    for k, v in summary.items():
        if isinstance(v, dict | list):
            s = json.dumps(v)
            v = s if len(s) < 100 else s[:97] + "..."
        elif isinstance(v, float):
            v = f"{v:.6g}"
        t.add_row(str(k), str(v))
    err_console.print(t)
