"""CSV tables of a site: the survey's frames.csv and the LiDAR scan index (docs/formats.md)."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .atomic import atomic_path

JOINT_COLUMNS = ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")


def image_column(camera: str) -> str:
    """frames.csv's column of ``camera``'s images: ``image_<camera>``."""
    return f"image_{camera}"


OLD_IMAGE_COLUMNS = {"left": "left_image", "right": "right_image"}
"""The image columns of frames.csv before they followed the rig's camera names (still read)."""


def frame_columns(cameras: tuple[str, ...] = ("left", "right")) -> tuple[str, ...]:
    """frames.csv's header for a rig whose stereo pair is ``cameras``."""
    return ("frame", "timestamp_s", *JOINT_COLUMNS, *(image_column(c) for c in cameras))


FRAME_COLUMNS = frame_columns()
"""frames.csv's header for the stereo pair ``left``, ``right``."""
SCAN_COLUMNS = ("scan", "timestamp_s", "sensor", "file", *JOINT_COLUMNS)


@dataclass(frozen=True)
class Table:
    """Columns of one CSV file; numbers as float64 arrays, text as lists of str."""

    path: Path
    columns: dict
    file_columns: dict = field(default_factory=dict)
    """Column name -> the file's name for it, where the file uses an old one (``image_left`` -> ``left_image``)."""

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def __getitem__(self, k: str):
        return self.columns[k]


def write_table(path: str | os.PathLike, header: tuple[str, ...], rows: list[list]) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for r in rows:
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
    return path


def read_table(path: str | os.PathLike, required: tuple[str, ...], text: tuple[str, ...] = ()) -> Table:
    """Read a CSV with a header row; every ``required`` column must be there and numeric unless in ``text``."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"table not found: {path}")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise InputDataError(f"{path}: empty file (expected a header row: {','.join(required)})")
    head = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in head]
    if missing:
        raise InputDataError(f"{path}: missing column(s) {', '.join(missing)} (header is: {','.join(head)})")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    cols: dict = {}
    for c in head:
        i = head.index(c)
        vals = [r[i].strip() if i < len(r) else "" for r in body]
        if c in text:
            cols[c] = vals
            continue
        try:
            cols[c] = np.array([float(v) if v != "" else np.nan for v in vals], dtype=np.float64)
        except ValueError as err:
            if c in required:
                raise InputDataError(f"{path}: column '{c}' must be numeric ({err})") from err
            cols[c] = vals
    for c in required:
        if c not in text and not np.isfinite(cols[c]).all():
            bad = int(np.flatnonzero(~np.isfinite(cols[c]))[0]) + 2
            raise InputDataError(
                f"{path}: column '{c}' has an empty, NaN or infinite value (first at line {bad})"
            )
    return Table(path, cols)


def _strictly_increasing(t: Table, index: str, time: str = "timestamp_s") -> Table:
    for c in (index, time):
        bad = np.flatnonzero(np.diff(t[c]) <= 0)
        if bad.size:
            raise InputDataError(
                f"{t.path}: column '{c}' must increase strictly from row to row (line {int(bad[0]) + 3} repeats or goes back)"
            )
    return t


def read_frames(path: str | os.PathLike, cameras: tuple[str, ...] = ("left", "right")) -> Table:
    """Read frames.csv with an image column ``image_<camera>`` for each of ``cameras``.

    The old columns ``left_image`` / ``right_image`` are read as ``image_left`` / ``image_right``; the
    table holds both names of each, so that callers of either keep working.
    """
    path = Path(path)
    head = _header(path)
    cols = {c: image_column(c) for c in cameras}
    for c, col in cols.items():
        if col not in head and OLD_IMAGE_COLUMNS.get(c) in head:
            cols[c] = OLD_IMAGE_COLUMNS[c]
    missing = [col for c, col in cols.items() if col not in head]
    if missing:
        old = [OLD_IMAGE_COLUMNS[c] for c in cameras if image_column(c) in missing and c in OLD_IMAGE_COLUMNS]
        also = f" (or the old {', '.join(old)})" if old else ""
        raise InputDataError(
            f"{path}: missing column(s) {', '.join(missing)}{also} (header is: {','.join(head)})"
        )
    required = (*frame_columns(()), *cols.values())
    t = _strictly_increasing(read_table(path, required, text=tuple(cols.values())), "frame")
    for col in cols.values():
        if len(set(t[col])) != len(t):
            raise InputDataError(f"{t.path}: column '{col}' lists the same image twice")
    columns = dict(t.columns)
    for c, col in cols.items():
        columns[image_column(c)] = columns[col]
        if c in OLD_IMAGE_COLUMNS:
            columns[OLD_IMAGE_COLUMNS[c]] = columns[col]
    return Table(t.path, columns, {image_column(c): col for c, col in cols.items()})


def _header(path: Path) -> list[str]:
    if not path.is_file():
        raise InputDataError(f"table not found: {path}")
    with open(path, newline="") as f:
        first = next(csv.reader(f), None)
    if not first:
        raise InputDataError(f"{path}: empty file (expected a header row: {','.join(FRAME_COLUMNS)})")
    return [h.strip() for h in first]


def read_scans(path: str | os.PathLike) -> Table:
    return read_table(path, SCAN_COLUMNS, text=("sensor", "file"))
