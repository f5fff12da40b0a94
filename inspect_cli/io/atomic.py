"""Write outputs under a temporary name and rename at the end, so a failure never leaves half a file."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputDataError, ParameterError


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _share(path: Path, is_dir: bool) -> None:
    """mkstemp/mkdtemp create private (0600/0700) entries; give outputs the permissions a plain open() would."""
    mode = (0o777 if is_dir else 0o666) & ~_umask()
    os.chmod(path, mode)
    if is_dir:
        for p in path.rglob("*"):
            if p.stat().st_mode & 0o077 == 0:  # only what mkstemp/mkdtemp made private
                os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~_umask())


def _parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as err:
        raise InputDataError(f"cannot create {path}: a parent of it is a file") from err


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    _parent(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _share(tmp_path, is_dir=False)
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path`` that becomes ``path`` only if the block succeeds."""
    path = Path(path)
    _parent(path)
    if path.exists() and not path.is_dir():
        raise InputDataError(f"output {path} exists and is not a folder")
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        yield tmp
        if path.exists():
            if not force:
                raise ParameterError(f"output folder exists: {path} (pass `force=True` to replace it)")
            shutil.rmtree(path)
        _share(tmp, is_dir=True)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
