"""Point files a site engineer hands over: control points and checkpoints (docs/formats.md, "Point files").

A rover or a total station exports points as delimited text, and no two exports agree on the header:
``x, y, z``, ``Easting, Northing, Elevation``, ``Point, E, N, H``, or none at all (Civil 3D's and Trimble's
``PNEZD`` / ``PENZD`` exports). The file is read as it comes: the delimiter (semicolon, tab, comma or spaces)
is the first that every line holds (``csv`` splits the fields, quotes included), a byte-order mark is
dropped, lines starting ``#`` are skipped, a decimal comma is read where the delimiter is not a comma, and
header names are matched against the usual words for each column (``COLUMN_NAMES``). A file without a header
needs its column order (``columns``, e.g. ``PNEZD``): which of two numbers is the northing cannot be told
from the numbers.
"""

from __future__ import annotations

import csv
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError

COLUMN_NAMES = {
    "name": (
        "name",
        "point",
        "pt",
        "id",
        "pointid",
        "ptid",
        "pointname",
        "pointnumber",
        "number",
        "pnt",
        "no",
    ),
    "x": ("x", "e", "east", "easting", "eastings"),
    "y": ("y", "n", "north", "northing", "northings"),
    "z": ("z", "h", "height", "elevation", "elev", "el", "alt", "altitude", "orthometricheight"),
    "sigma": ("sigma", "sigmaz", "sigmam", "sdz", "stdz", "verticalsigma"),
}
"""Header words (lower case, without spaces, ``_``, ``-``, ``.`` and a unit in brackets) read as each column."""

COLUMN_LETTERS = {"P": "name", "E": "x", "N": "y", "Z": "z", "S": "sigma", "D": None}
"""Letters of a column order (``columns``): P point name, E easting (x), N northing (y), Z height, S sigma (m),
D description (not read)."""


@dataclass(frozen=True)
class PointTable:
    """Points as read from a point file."""

    path: Path
    """The file."""
    xyz: np.ndarray
    """(N, 3) float64: x (easting), y (northing), z, in the file's units."""
    names: tuple[str, ...] | None
    """(N,) the point names, None without a name column."""
    sigma: np.ndarray | None
    """(N,) the sigma column (NaN where empty), None without one."""
    read_as: dict
    """Each column read -> the file's header word for it, or its position (``column 2``) without a header."""
    sha256: str
    """Of the file's bytes."""

    def __len__(self) -> int:
        return len(self.xyz)


def _word(h: str) -> str:
    h = re.sub(r"\(.*?\)|\[.*?\]", "", h.strip().lower())
    return re.sub(r"[\s_\-.]", "", h)


def _number(v: str, decimal_comma: bool) -> float:
    v = v.strip()
    if decimal_comma:
        v = v.replace(",", ".")
    return float(v) if v else float("nan")


def _rows(path: Path) -> tuple[list[list[str]], list[int], str]:
    """The file's rows split into fields, each row's line number, and the delimiter."""
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # a surveyor's export from an older controller
    kept = [
        (k + 1, ln)
        for k, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not kept:
        raise InputDataError(f"{path}: empty file (expected points: a header such as x,y,z and one row each)")
    numbers, lines = [k for k, _ in kept], [ln for _, ln in kept]
    # The delimiter is the first of these that every line holds: a semicolon file's commas are decimal
    # commas, a tab file's spaces are inside names; else the fields are split at runs of spaces.
    delim = next((d for d in (";", "\t", ",") if all(d in ln for ln in lines)), " ")
    if delim == " ":
        return [ln.split() for ln in lines], numbers, delim
    return [[c.strip() for c in r] for r in csv.reader(lines, delimiter=delim)], numbers, delim


def _is_number(v: str) -> bool:
    try:
        float(v.replace(",", "."))
    except ValueError:
        return False
    return True


def read_points(path: str | Path, columns: str | None = None, what: str = "points") -> PointTable:
    """Read a point file: a header naming x, y, z (``COLUMN_NAMES``), or no header and ``columns``.

    Parameters
    ----------
    path : the file.
    columns : the column order of a file without a header, one letter a column (``COLUMN_LETTERS``), e.g.
        ``PNEZD``; a header row, if the file has one all the same, is skipped.
    what : what the points are, for messages (``control points``, ``checkpoints``).

    Raises
    ------
    InputDataError
        A missing or empty file; no header and no ``columns``; a header without x, y or z, or with two
        columns for one; a bad ``columns``; an empty, non-numeric or infinite coordinate (its line named).
    """
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"{what} {path}: file not found")
    rows, line_no, delim = _rows(path)
    first = rows[0]
    if columns is not None:
        order = columns.strip().upper()
        bad = sorted(set(order) - set(COLUMN_LETTERS))
        if not order or bad or any(order.count(k) > 1 for k in "PENZS"):
            raise InputDataError(
                f"{what} {path}: column order {columns!r}: one letter a column from P (name), E (easting, x), "
                "N (northing, y), Z (height), S (sigma, m), D (description), each at most once, e.g. PNEZD"
            )
        if not {"E", "N", "Z"} <= set(order):
            raise InputDataError(f"{what} {path}: column order {columns!r} needs E, N and Z")
        at = {COLUMN_LETTERS[k]: i for i, k in enumerate(order) if COLUMN_LETTERS[k]}
        # A header row in a file read by position: its coordinates are words, not numbers.
        header = not all(_is_number(first[i]) for i in (at["x"], at["y"], at["z"]) if i < len(first))
        read_as = {k: f"column {i + 1}" for k, i in at.items()}
        body, lines = (rows[1:], line_no[1:]) if header else (rows, line_no)
    else:
        # Three numbers in the first line make it a point: a header's words are not numbers.
        if sum(_is_number(v) for v in first if v) >= 3:
            raise InputDataError(
                f"{what} {path}: no header row (its first line is numbers): name the columns, e.g. x,y,z[,name,"
                "sigma] as a header, or give the column order (PNEZD, PENZD, ...)"
            )
        words = [_word(h) for h in first]
        at, read_as = {}, {}
        for key, names in COLUMN_NAMES.items():
            hit = [i for i, w in enumerate(words) if w in names]
            if len(hit) > 1:
                raise InputDataError(
                    f"{what} {path}: columns {', '.join(repr(first[i]) for i in hit)} could each be {key!r}: keep one"
                )
            if hit:
                at[key], read_as[key] = hit[0], first[hit[0]]
        missing = [k for k in ("x", "y", "z") if k not in at]
        if missing:
            raise InputDataError(
                f"{what} {path}: no column for {', '.join(missing)} (header is: {','.join(first)}); "
                "name them x, y, z or easting, northing, elevation (docs/formats.md, 'Point files')"
            )
        body, lines = rows[1:], line_no[1:]
    if not body:
        raise InputDataError(f"{what} {path}: no points after the header")
    # A comma inside a field is a decimal comma where it is not the delimiter (a European controller's export).
    decimal_comma = delim != ","
    width = max(at.values()) + 1
    short = [n for n, r in zip(lines, body, strict=True) if len(r) < width]
    if short:
        raise InputDataError(f"{what} {path}: line {short[0]} has fewer than {width} columns")

    def numbers(key: str, required: bool) -> np.ndarray:
        vals = [r[at[key]] for r in body]
        try:
            out = np.array([_number(v, decimal_comma) for v in vals], dtype=np.float64)
        except ValueError:
            k = next(k for k, v in enumerate(vals) if not _is_number(v) and v.strip())
            raise InputDataError(
                f"{what} {path}: {read_as[key]!s} ({key}) must be numeric: {vals[k]!r} at line {lines[k]}"
            ) from None
        if required and not np.isfinite(out).all():
            k = int(np.flatnonzero(~np.isfinite(out))[0])
            raise InputDataError(
                f"{what} {path}: {read_as[key]!s} ({key}) has an empty, NaN or infinite value at line {lines[k]}"
            )
        return out

    xyz = np.c_[numbers("x", True), numbers("y", True), numbers("z", True)]
    names = tuple(r[at["name"]] for r in body) if "name" in at else None
    sigma = numbers("sigma", False) if "sigma" in at else None
    return PointTable(path, xyz, names, sigma, read_as, hashlib.sha256(path.read_bytes()).hexdigest())
