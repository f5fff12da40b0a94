"""Entry point: `inspect` and its sub-commands (each module registers its commands on the shared app)."""

from __future__ import annotations

import logging
import os
import sys

# The solvers make many small BLAS calls, for which OpenBLAS's threads cost more than they give: bundle
# adjustment step one took 6.1 s with two threads against 1.8 s with one (docs/benchmarks/ba.md). Set before
# numpy is imported; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import typer
from rich.logging import RichHandler

from .. import __version__, progress
from . import calibrate as _calibrate  # noqa: E402,F401
from . import design as _design  # noqa: E402,F401
from . import ingest as _ingest  # noqa: E402,F401
from . import merge as _merge  # noqa: E402,F401
from . import prior as _prior  # noqa: E402,F401
from . import report as _report  # noqa: E402,F401
from . import run as _run  # noqa: E402,F401

# Command modules: importing one registers its commands (heavy libraries are imported inside them).
from . import simulate as _simulate  # noqa: E402,F401
from . import survey as _survey  # noqa: E402,F401
from ._common import DEFAULT_FLAGS, AsFlags, app


class _Repeats(logging.Filter):
    """Let the first warning of each message template through and count the rest (one line, not six).

    Only warnings and errors: progress lines (info) share templates like ``"%s ..."`` on purpose."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: dict[tuple[str, str], list] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.name, str(record.msg))
        if key in self.seen:
            self.seen[key][1] += 1
            return False
        self.seen[key] = [record, 0]
        return True

    def report(self) -> None:
        """Log one line per repeated message with its count (the lines themselves pass: the table is cleared)."""
        repeated = [(r, n) for r, n in self.seen.values() if n]
        self.seen.clear()
        for record, more in repeated:
            first = record.getMessage().splitlines()[0]
            first = first if len(first) < 120 else first[:117] + "..."
            logging.getLogger("inspect_cli").log(record.levelno, "%d more like: %s", more, first)


_repeats = _Repeats()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"inspect {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: bool = typer.Option(False, "-v", "--verbose", help="Debug logging on stderr."),
    quiet: bool = typer.Option(
        False, "-q", "--quiet", help="Only errors on stderr; no progress bars or summaries."
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """Post-excavation landscape inspection: simulate -> calibrate -> prior -> survey -> report."""
    level = logging.DEBUG if verbose else logging.ERROR if quiet else logging.INFO
    logger = logging.getLogger("inspect_cli")
    handler = RichHandler(console=progress.stderr, show_path=False, show_time=False)
    _repeats.seen.clear()  # one command's repeats (in-process callers run several)
    handler.addFilter(_repeats)
    handler.addFilter(AsFlags(DEFAULT_FLAGS))
    logger.handlers[:] = [handler]
    logger.setLevel(level)
    logger.propagate = False
    progress.enable(not quiet)


def main() -> None:
    """The ``inspect`` command: run, then leave without Python's teardown of the loaded libraries.

    Unloading numpy, cv2, scipy, rasterio, laspy, rich and the rest took ~0.2 s after every command
    (measured: 0.98 s against 0.76 s for their import alone and exit). Every output is written and
    closed (atomically renamed) before a command returns, so the process flushes its streams and
    logs and exits at once. An exception that is not the command's own exit keeps the usual path.
    """
    try:
        app()
        code = 0
    except SystemExit as e:
        code = e.code
    except KeyboardInterrupt:  # between commands' own handling (cli_errors), e.g. while parsing
        print("interrupted; nothing written", file=sys.stderr)
        code = 130
    _repeats.report()
    if not isinstance(code, int):  # typer/click give ints; a message string means failure
        if code is not None:
            print(code, file=sys.stderr)
        code = 0 if code is None else 1
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):  # a reader that left early (`| head`), a closed stream
            pass
    os._exit(code)


if __name__ == "__main__":
    main()
