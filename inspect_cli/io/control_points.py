"""Control-point CSVs: points measured on the ground (rover, total station) for ``inspect survey --control``.

Format: docs/formats.md, "Control points". What the survey does with them: inspect_cli/control.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ControlPointError, InputDataError

MIN_POINTS = 3
"""Fewer control points on the surveyed area than this cannot fix an offset and a tilt."""
MAX_SIGMA_M = 0.5
"""A stated sigma above this is taken for a unit slip (2 for 2 cm), as the report's tolerances are: a point
that loose could not correct a placement of a few centimetres anyway."""


@dataclass(frozen=True)
class ControlPoints:
    """Control points as read from their CSV (docs/formats.md, "Control points")."""

    path: Path
    """The CSV file."""
    xyz: np.ndarray
    """(N, 3) float64 in the survey's output frame: site coordinates (the CRS's units) or the vehicle frame (m)."""
    names: tuple[str, ...]
    """(N,) the ``name`` column, else the row numbers 1..N."""
    sigma_m: np.ndarray
    """(N,) vertical 1-sigma of each point, metres (the ``sigma`` column, else ``default_sigma_m``)."""
    sha256: str
    """Of the file's bytes."""

    def __len__(self) -> int:
        return len(self.names)


def read_control(
    path: str | Path, default_sigma_m: float = 0.01, columns: str | None = None
) -> ControlPoints:
    """Read a control-point file (:func:`io.points.read_points`: a header naming x, y, z or easting,
    northing, elevation, optional name and sigma in metres; or no header and the column order ``columns``).

    Raises
    ------
    ControlPointError
        Missing file or column, an empty, NaN or non-numeric value, a duplicate name, a sigma that is
        not positive, fewer than three points.
    """
    from .points import read_points

    path = Path(path)
    try:
        t = read_points(path, columns, "control points")
    except InputDataError as err:
        raise ControlPointError(str(err)) from err
    n = len(t)
    names = t.row_names
    if any(not s for s in names):
        raise ControlPointError(f"control points {path}: a row has an empty name")
    if len(set(names)) != n:
        dup = sorted(s for s in set(names) if names.count(s) > 1)
        raise ControlPointError(f"control points {path}: duplicate name(s) {', '.join(dup)}")
    if t.sigma_m is not None:
        s = np.where(np.isnan(t.sigma_m), default_sigma_m, t.sigma_m)  # an empty cell takes the default
        bad = ~np.isfinite(s) | (s <= 0)
        if bad.any():
            raise ControlPointError(
                f"control points {path}: sigma must be a positive number of metres "
                f"(point {names[int(np.flatnonzero(bad)[0])]})"
            )
        big = s > MAX_SIGMA_M
        if big.any():
            raise ControlPointError(
                f"control points {path}: sigma {s[big][0]:g} m (point {names[int(np.flatnonzero(big)[0])]}) is "
                f"more than {MAX_SIGMA_M:g} m, likely another unit: give it in metres, or name the unit in the "
                "header (sigma (cm), sigma (mm))"
            )
    else:
        s = np.full(n, float(default_sigma_m))
    if n < MIN_POINTS:
        raise ControlPointError(
            f"control points {path}: {n} point(s); at least {MIN_POINTS} are needed for an offset and a tilt"
        )
    return ControlPoints(path, t.xyz, names, np.asarray(s, np.float64), t.sha256)
