"""survey/gnss.csv: the machine's GNSS fixes in site coordinates (docs/formats.md, "gnss.csv").

One row per fix of the cabin's dual-antenna receiver: ``timestamp_s`` (the survey's clock),
``easting, northing, height`` of the primary antenna's phase centre in the site CRS's units,
``heading_deg`` (grid azimuth of the antenna baseline, clockwise from grid north; empty for a
single antenna), ``fix`` and the 1-sigma of each value (``sigma_easting, sigma_northing,
sigma_height``, ``sigma_heading_deg``).

``fix`` is a word (``rtk_fixed``, ``rtk_float``, ``dgps``, ``sbas``, ``single``, ``none``) or a
ROS ``NavSatStatus`` code (-1 none, 0 single, 1 sbas, 2 gbas). ROS cannot tell RTK fixed from float
or DGPS: its GBAS fix is taken as RTK-class, and the stated sigmas decide its weight.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .atomic import atomic_path
from .tables import read_table

GNSS_COLUMNS = (
    "timestamp_s",
    "easting",
    "northing",
    "height",
    "heading_deg",
    "fix",
    "sigma_easting",
    "sigma_northing",
    "sigma_height",
    "sigma_heading_deg",
)
FIX_WORDS = ("rtk_fixed", "rtk_float", "dgps", "gbas", "sbas", "single", "none")
RTK_CLASS = ("rtk_fixed", "gbas")
"""Fixes a placement is computed from; the others are counted and left out."""
_ROS_STATUS = {"-1": "none", "0": "single", "1": "sbas", "2": "gbas"}


@dataclass(frozen=True)
class GnssFixes:
    """The fixes of gnss.csv, one entry per row, site CRS units (heading in degrees)."""

    path: Path
    t_s: np.ndarray
    enh: np.ndarray
    """(N, 3) easting, northing, height."""
    heading_deg: np.ndarray
    """(N,) grid azimuth of the baseline; NaN where the receiver gave none."""
    fix: tuple[str, ...]
    sigma_enh: np.ndarray
    """(N, 3) 1-sigma of easting, northing, height."""
    sigma_heading_deg: np.ndarray
    """(N,) NaN where there is no heading."""

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def rtk(self) -> np.ndarray:
        """Mask of the RTK-class fixes."""
        return np.isin(np.asarray(self.fix), RTK_CLASS)

    def subset(self, m: np.ndarray) -> GnssFixes:
        return GnssFixes(
            self.path,
            self.t_s[m],
            self.enh[m],
            self.heading_deg[m],
            tuple(np.asarray(self.fix)[m].tolist()),
            self.sigma_enh[m],
            self.sigma_heading_deg[m],
        )


def read_gnss(path: str | os.PathLike) -> GnssFixes:
    """Read and check gnss.csv; a NaN, a negative sigma, an unknown fix or time going back is an InputDataError."""
    # Coordinates may be empty only where the receiver had no fix (a recorder logs those too).
    t = read_table(path, ("timestamp_s", "fix"), text=("fix",))
    path = Path(path)
    n = len(t)
    if n == 0:
        raise InputDataError(f"{path}: no fixes listed")
    missing = [c for c in GNSS_COLUMNS[:4] + GNSS_COLUMNS[6:9] if c not in t.columns]
    if missing:
        raise InputDataError(
            f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(GNSS_COLUMNS)})"
        )
    fix = tuple(_ROS_STATUS.get(f.strip(), f.strip().lower()) for f in t["fix"])
    unknown = sorted(set(fix) - set(FIX_WORDS))
    if unknown:
        raise InputDataError(f"{path}: column 'fix' has {unknown}; expected one of {', '.join(FIX_WORDS)}")
    if np.any(np.diff(t["timestamp_s"]) <= 0):
        line = int(np.flatnonzero(np.diff(t["timestamp_s"]) <= 0)[0]) + 3
        raise InputDataError(
            f"{path}: timestamp_s must increase from row to row (line {line} repeats or goes back)"
        )
    cols = ("easting", "northing", "height", "sigma_easting", "sigma_northing", "sigma_height")
    for c in cols:
        if isinstance(t[c], list):
            raise InputDataError(f"{path}: column '{c}' must be numeric")
    has_fix = np.array([f != "none" for f in fix])
    bad = has_fix & ~np.all(np.isfinite(np.stack([t[c] for c in cols], axis=1)), axis=1)
    if bad.any():
        c = next(c for c in cols if not np.isfinite(t[c][int(np.flatnonzero(bad)[0])]))
        raise InputDataError(
            f"{path}: column '{c}' has an empty, NaN or infinite value in a row with a fix (first at row {int(np.flatnonzero(bad)[0]) + 1})"
        )
    sig = np.stack([t["sigma_easting"], t["sigma_northing"], t["sigma_height"]], axis=1)
    if np.any(sig[has_fix] <= 0):
        row = int(np.flatnonzero(has_fix & np.any(sig <= 0, axis=1))[0]) + 1
        raise InputDataError(f"{path}: sigmas must be > 0 (row {row})")

    def optional(c: str) -> np.ndarray:
        v = t.columns.get(c)
        if v is None:
            return np.full(n, np.nan)
        if isinstance(v, list):
            raise InputDataError(f"{path}: column '{c}' must be numeric or empty")
        return np.asarray(v, np.float64)

    heading, s_heading = optional("heading_deg"), optional("sigma_heading_deg")
    bad = np.isfinite(heading) & ~(np.isfinite(s_heading) & (s_heading > 0))
    if bad.any():
        raise InputDataError(
            f"{path}: a heading needs sigma_heading_deg > 0 (line {int(np.flatnonzero(bad)[0]) + 2})"
        )
    enh = np.stack([t["easting"], t["northing"], t["height"]], axis=1)
    return GnssFixes(path, np.asarray(t["timestamp_s"]), enh, heading, fix, sig, s_heading)


def write_gnss(path: str | os.PathLike, fixes: GnssFixes) -> Path:
    """Write gnss.csv; coordinates with 4 decimals (0.1 mm, also at northing 6,580,000), angles with 6."""
    path = Path(path)

    def f(v: float, d: int) -> str:
        return "" if not np.isfinite(v) else f"{v:.{d}f}"

    with atomic_path(path) as tmp:
        with open(tmp, "w") as out:
            out.write(",".join(GNSS_COLUMNS) + "\n")
            for i in range(len(fixes)):
                e, n, h = fixes.enh[i]
                se, sn, sh = fixes.sigma_enh[i]
                row = [
                    f(fixes.t_s[i], 6),
                    f(e, 4),
                    f(n, 4),
                    f(h, 4),
                    f(fixes.heading_deg[i], 6),
                    fixes.fix[i],
                ]
                row += [f(se, 4), f(sn, 4), f(sh, 4), f(fixes.sigma_heading_deg[i], 6)]
                out.write(",".join(row) + "\n")
    return path
