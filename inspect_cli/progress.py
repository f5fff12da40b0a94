"""Progress bars for long work, on stderr, shown only when the CLI turns them on."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")

stderr = Console(stderr=True)
_enabled = False


def enable(on: bool = True) -> None:
    global _enabled
    _enabled = on


def track(it: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate with a rich progress bar on stderr when enabled (library code calls this, never rich directly)."""
    # A bar redrawn into a log file or a pipe is noise (and rich leaves blank lines there): terminals only.
    if not _enabled or not stderr.is_terminal:
        yield from it
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=True,
    ) as p:
        task = p.add_task(
            description, total=total if total is not None else (len(it) if hasattr(it, "__len__") else None)
        )
        for x in it:
            yield x
            p.advance(task)


@contextmanager
def stage(description: str) -> Iterator[None]:
    """A bar with the elapsed time over one step of unknown length (a solve, a report), on stderr when
    enabled and a terminal, like :func:`track`; nothing otherwise."""
    if not _enabled or not stderr.is_terminal:
        yield
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
    ) as p:
        task = p.add_task(description, total=None)
        yield
        p.update(task, total=1, completed=1)
