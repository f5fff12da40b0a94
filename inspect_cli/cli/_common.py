"""What every command shares: the app, error handling, the --json output and the rich summary."""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import re
import sys
from collections.abc import Callable, Iterator, Mapping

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
            msg = as_flags(str(err), DEFAULT_FLAGS)
            # emoji=False: a spec like plane:x: must not print as an emoji
            err_console.print(
                f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True, emoji=False
            )
            raise typer.Exit(1) from None
        except (KeyboardInterrupt, Exception) as err:
            # A library that turns Ctrl-C into its own error (open3d's import gives "ImportError:
            # initialization failed" from the KeyboardInterrupt) was still interrupted, not broken.
            if not any(isinstance(e, KeyboardInterrupt) for e in (err, err.__cause__, err.__context__)):
                raise
            err_console.print("interrupted; nothing written", highlight=False)
            raise typer.Exit(INTERRUPTED) from None

    return wrapper


DEFAULT_FLAGS = {
    "force": "--force",
    "threads": "--threads",
    "design": "--design",
    "surface": "--surface",
    "checkpoints": "--checkpoints",
    "section": "--section",
    "method": "--method",
    "ba": "--ba",
    "cell_m": "--cell",
    "frame_step_deg": "--frame-step",
    "rig": "--rig",
    "prior_kind": "--prior-kind",
}
"""Library parameters that are the same flag in every command that has them (a command adds its own map
with ``library_words_as_flags`` where its flags differ, e.g. the prior's ``PriorConfig`` fields)."""

_PARAMETER_WORD = re.compile(r"`(\w+)(?:=([^`]*))?`|\b[A-Z]\w*Config\.(\w+)")
"""How library messages name a parameter: `name`, `name=VALUE` (backquoted), or ``SomeConfig.field``."""


def columns_need_their_file(columns, file, columns_flag: str, file_flag: str) -> None:
    """A ParameterError when a column order (``--control-columns``, ``--checkpoint-columns``) comes without the
    point file it orders."""
    from ..errors import ParameterError

    if columns is not None and file is None:
        raise ParameterError(f"{columns_flag} names the columns of a {file_flag} file: give the file too")


def as_flags(text: str, flags: Mapping[str, str]) -> str:
    """``text`` of the library with each parameter it names written as the flag that sets it.

    The library names its parameters, never flags (it is also called from Python), in one of two notations:
    a backquoted `name` / `name=VALUE` (`force=True` is the bare flag, `surface=NAME` the flag and its
    value), or ``SomeConfig.field``. A parameter without a flag in ``flags`` keeps the library's word (with its
    backquotes, e.g. a parameter with no flag at all), so a command only lists the flags it has and several
    maps can be applied in turn (the command's own, then ``DEFAULT_FLAGS`` in ``cli_errors``).
    """

    def word(m: re.Match) -> str:
        name, value, field = m[1], m[2], m[3]
        if field is not None:
            return flags.get(field, m[0])
        flag = flags.get(name)
        if flag is None:
            return m[0]
        if value is None or value == "True":
            return flag
        return f"{flag} {value}"

    return _PARAMETER_WORD.sub(word, text)


class AsFlags(logging.Filter):
    """Rewords the package's log records with ``as_flags`` (the CLI's handler has one with ``DEFAULT_FLAGS``)."""

    def __init__(self, flags: Mapping[str, str]) -> None:
        super().__init__()
        self.flags = flags

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name.startswith("inspect_cli"):
            record.msg, record.args = as_flags(record.getMessage(), self.flags), None
        return True


@contextlib.contextmanager
def library_words_as_flags(flags: Mapping[str, str]) -> Iterator[None]:
    """Within: the library's errors and log lines name the command's flags (``as_flags``), not its parameters.

    The one place where a command maps parameters to flags: the filter sits on the handlers of the root and
    the package logger (a logger's own filters do not see records its children propagate), the error keeps its type and
    attributes with the message reworded.
    """
    handlers = [*logging.getLogger().handlers, *logging.getLogger("inspect_cli").handlers]
    flt = AsFlags(flags)
    for h in handlers:
        h.filters.insert(0, flt)  # before the handler's DEFAULT_FLAGS filter: the command's own flags win
    try:
        yield
    except InspectError as err:
        err.args = (as_flags(str(err), flags), *err.args[1:])
        raise
    finally:
        for h in handlers:
            h.removeFilter(flt)


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        # National-grid coordinates keep their millimetres; other figures four digits.
        return f"{v:.3f}" if abs(v) >= 1e4 else f"{v:.4g}"
    if isinstance(v, list):
        if all(isinstance(x, int | float) and not isinstance(x, bool) for x in v) and len(v) <= 6:
            return ", ".join(_fmt(x) for x in v)
        if all(isinstance(x, str) for x in v) and len(", ".join(v)) <= 80:
            return ", ".join(v)
        return f"{len(v)} items (--json for all)"
    return str(v)


def summary_rows(summary: dict, prefix: str = "", depth: int = 3) -> list[tuple[str, str]]:
    """``summary`` as (key, readable value) rows: nested mappings become dotted keys, numbers 4 digits."""
    rows: list[tuple[str, str]] = []
    for k, v in summary.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and depth > 1:
            rows += summary_rows(v, key + ".", depth - 1)
        elif isinstance(v, dict):
            rows.append((key, f"{len(v)} entries (--json for all)" if v else "-"))
        elif isinstance(v, list) and v and depth > 1 and all(isinstance(x, dict) and "name" in x for x in v):
            for x in v:
                rest = {a: b for a, b in x.items() if a != "name"}
                rows += summary_rows(rest, f"{key}.{x['name']}.", depth - 1)
        elif isinstance(v, list) and not v:
            rows.append((key, "-"))
        else:
            rows.append((key, _fmt(v)))
    return rows


def emit(summary: dict, as_json: bool, title: str) -> None:
    """Print ``summary`` as one JSON object on stdout with --json, and always a readable table on stderr."""
    summary = to_jsonable(summary)
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
        sys.stdout.flush()
    if log.getEffectiveLevel() > logging.WARNING:
        return
    t = Table(title=title, show_header=False, title_justify="left")
    for k, v in summary_rows(summary):
        t.add_row(k, v)
    err_console.print(t)
