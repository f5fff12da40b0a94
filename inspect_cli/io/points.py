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
        "p",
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

DESCRIPTION_NAMES = ("d", "desc", "description", "code", "feature", "note", "remark")
"""Header words of a column that is not read (a header line of a file read by its column order may have them)."""

COLUMN_LETTERS = {"P": "name", "E": "x", "N": "y", "Z": "z", "S": "sigma", "D": None}
"""Letters of a column order (``columns``): P point name, E easting (x), N northing (y), Z height, S sigma (m),
D description (not read)."""

SIGMA_UNITS = {
    "": 1.0,
    "m": 1.0,
    "metre": 1.0,
    "meter": 1.0,
    "metres": 1.0,
    "meters": 1.0,
    "cm": 0.01,
    "mm": 0.001,
}
"""A sigma column's unit in brackets (``sigma (cm)``) -> metres per unit; another unit is refused."""


@dataclass(frozen=True)
class PointTable:
    """Points as read from a point file."""

    path: Path
    """The file."""
    xyz: np.ndarray
    """(N, 3) float64: x (easting), y (northing), z, in the file's units."""
    names: tuple[str, ...] | None
    """(N,) the point names, None without a name column."""
    sigma_m: np.ndarray | None
    """(N,) the sigma column in metres (its unit in brackets converted; NaN where empty), None without one."""
    read_as: dict
    """Each column read -> the file's header word for it, or its position (``column 2``) without a header."""
    sha256: str
    """Of the file's bytes."""

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def row_names(self) -> tuple[str, ...]:
        """``names``, or the row numbers 1..N for a file without a name column."""
        return self.names if self.names is not None else tuple(str(i + 1) for i in range(len(self)))


def _word(h: str) -> str:
    h = re.sub(r"\(.*?\)|\[.*?\]", "", h.strip().lower())
    return re.sub(r"[\s_\-.]", "", h)


def _unit(h: str) -> str:
    m = re.search(r"[(\[]\s*([^)\]]*?)\s*[)\]]", h)
    return m.group(1).lower() if m else ""


def _key(h: str) -> str | None:
    """The column a header word names (``COLUMN_NAMES``), ``-`` for a description, None for neither."""
    w = _word(h)
    if w in DESCRIPTION_NAMES:
        return "-"
    return next((k for k, names in COLUMN_NAMES.items() if w in names), None)


def _number(v: str, decimal_comma: bool) -> float:
    v = v.strip()
    if decimal_comma:
        v = v.replace(",", ".")
    return float(v) if v else float("nan")


def _is_number(v: str, decimal_comma: bool = True) -> bool:
    try:
        _number(v, decimal_comma)
    except ValueError:
        return False
    return bool(v.strip())


def _text(raw: bytes) -> str:
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        return raw.decode("utf-16")  # Excel's "Unicode text"
    for codec in ("utf-8-sig", "cp1252"):  # cp1252: an older Windows controller's export
        try:
            return raw.decode(codec)
        except UnicodeDecodeError:
            continue
    return raw.decode("latin-1")


def _rows(path: Path, what: str) -> tuple[list[list[str]], list[int], str]:
    """The file's rows split into fields, each row's line number, and the delimiter."""
    # Lines end at \r\n, \r or \n only (str.splitlines would also break at a description's U+0085 or U+2028).
    lines = re.split(r"\r\n|\r|\n", _text(path.read_bytes()))
    kept = [(k + 1, ln) for k, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not kept:
        raise InputDataError(
            f"{what} {path}: empty file (expected points: a header such as x,y,z and one row each)"
        )
    numbers, lines = [k for k, _ in kept], [ln for _, ln in kept]
    # The delimiter is the first of these that the first line holds (a semicolon file's commas are decimal
    # commas, a tab file's spaces are inside names); every line must hold it. Without one, runs of spaces.
    delim = next((d for d in (";", "\t", ",") if d in lines[0]), " ")
    if delim == " ":
        return [ln.split() for ln in lines], numbers, delim
    lacking = next((n for n, ln in zip(numbers, lines, strict=True) if delim not in ln), None)
    if lacking is not None:
        raise InputDataError(
            f"{what} {path}: line {lacking} has no {delim!r}, the delimiter of the first line"
        )
    return [[c.strip() for c in r] for r in csv.reader(lines, delimiter=delim)], numbers, delim


def read_points(path: str | Path, columns: str | None = None, what: str = "points") -> PointTable:
    """Read a point file: a header naming x, y, z (``COLUMN_NAMES``), or no header and ``columns``.

    Parameters
    ----------
    path : the file.
    columns : the column order of a file without a header, one letter a column (``COLUMN_LETTERS``), e.g.
        ``PNEZD``. A first line whose fields are header words (``COLUMN_NAMES``, ``DESCRIPTION_NAMES``) is
        skipped as a header, and refused when its words name other columns than the order does.
    what : what the points are, for messages (``control points``, ``checkpoints``).

    Raises
    ------
    InputDataError
        A missing or empty file; no header and no ``columns``; a header without x, y or z, or with two
        columns for one; a bad ``columns``, or one its header contradicts; a sigma in a unit other than
        m, cm, mm; a line without the delimiter or with too few fields; an empty, non-numeric or infinite
        coordinate (its line named).
    """
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"{what} {path}: file not found")
    rows, line_no, delim = _rows(path, what)
    # A comma inside a field is a decimal comma where it is not the delimiter (a European controller's export).
    decimal_comma = delim != ","
    first = rows[0]
    units: dict[str, str] = {}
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
        # A header line of a file read by its order: every field a header word, none a number.
        keys = [_key(h) for h in first]
        header = all(k is not None for k in keys) and not any(_is_number(v) for v in first)
        if header:
            named = {k: i for i, k in enumerate(keys) if k not in (None, "-")}
            clash = [k for k in ("x", "y", "z", "name") if k in named and k in at and named[k] != at[k]]
            if clash:
                raise InputDataError(
                    f"{what} {path}: its header ({','.join(first)}) puts {', '.join(clash)} elsewhere than the "
                    f"column order {columns!r} does: leave the order out to read the header, or mend it"
                )
            units = {k: _unit(first[i]) for k, i in at.items() if i < len(first)}
        read_as = {k: f"column {i + 1}" for k, i in at.items()}
        body, lines = (rows[1:], line_no[1:]) if header else (rows, line_no)
    else:
        # Three numbers in the first line make it a point: a header's words are not numbers.
        if sum(_is_number(v, decimal_comma) for v in first) >= 3:
            raise InputDataError(
                f"{what} {path}: no header row (its first line is numbers): name the columns, e.g. x,y,z[,name,"
                "sigma] as a header, or give the column order (PNEZD, PENZD, ...)"
            )
        keys = [_key(h) for h in first]
        at, read_as = {}, {}
        for key in COLUMN_NAMES:
            hit = [i for i, k in enumerate(keys) if k == key]
            if len(hit) > 1:
                raise InputDataError(
                    f"{what} {path}: columns {', '.join(repr(first[i]) for i in hit)} could each be {key!r}: keep one"
                )
            if hit:
                at[key], read_as[key], units[key] = hit[0], first[hit[0]], _unit(first[hit[0]])
        missing = [k for k in ("x", "y", "z") if k not in at]
        if missing:
            raise InputDataError(
                f"{what} {path}: no column for {', '.join(missing)} (header is: {','.join(first)}); "
                "name them x, y, z or easting, northing, elevation (docs/formats.md, 'Point files')"
            )
        body, lines = rows[1:], line_no[1:]
    if not body:
        raise InputDataError(f"{what} {path}: no points after the header")
    if units.get("sigma", "") not in SIGMA_UNITS:
        raise InputDataError(
            f"{what} {path}: the sigma column's unit {units['sigma']!r}: give it in m, cm or mm"
        )
    width = max(at.values()) + 1
    short = [n for n, r in zip(lines, body, strict=True) if len(r) < width]
    if short:
        raise InputDataError(f"{what} {path}: line {short[0]} has fewer than {width} fields")

    def numbers(key: str, required: bool) -> np.ndarray:
        vals = [r[at[key]] for r in body]
        try:
            out = np.array([_number(v, decimal_comma) for v in vals], dtype=np.float64)
        except ValueError:
            k = next(k for k, v in enumerate(vals) if v.strip() and not _is_number(v, decimal_comma))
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
    sigma = numbers("sigma", False) * SIGMA_UNITS[units.get("sigma", "")] if "sigma" in at else None
    return PointTable(path, xyz, names, sigma, read_as, hashlib.sha256(path.read_bytes()).hexdigest())
