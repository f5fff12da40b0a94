"""CSV tables of a site: the survey's frames.csv and the LiDAR scan index (docs/formats.md)."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .atomic import atomic_path

JOINT_COLUMNS = ("swing_deg", "boom_deg", "stick_deg", "bucket_deg")
FRAME_COLUMNS = ("frame", "timestamp_s", *JOINT_COLUMNS, "left_image", "right_image")
SCAN_COLUMNS = ("scan", "timestamp_s", "sensor", "file", *JOINT_COLUMNS)


@dataclass(frozen=True)
class Table:
    """Columns of one CSV file; numbers as float64 arrays, text as lists of str."""

    path: Path
    columns: dict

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


def read_frames(path: str | os.PathLike) -> Table:
    t = _strictly_increasing(read_table(path, FRAME_COLUMNS, text=("left_image", "right_image")), "frame")
    for c in ("left_image", "right_image"):
        if len(set(t[c])) != len(t):
            raise InputDataError(f"{t.path}: column '{c}' lists the same image twice")
    return t


def read_scans(path: str | os.PathLike) -> Table:
    return read_table(path, SCAN_COLUMNS, text=("sensor", "file"))
