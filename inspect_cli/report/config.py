"""Options and result of the report stage."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

#: Codes of the ``class`` band of deviation.tif (NaN = outside the design).
CLASS_NO_DATA = 0
"""Inside the design, but the survey has no elevation there (never filled in)."""
CLASS_WITHIN = 1
"""Deviation within tolerance, also after allowing for the survey's uncertainty."""
CLASS_ABOVE = 2
"""As-built above design + upper tolerance: cut remaining."""
CLASS_BELOW = 3
"""As-built below design + lower tolerance: over-dug."""
CLASS_UNCERTAIN = 4
"""A tolerance limit lies within ``confidence_z`` sigma of the deviation: the survey cannot tell."""
CLASS_NAMES = {
    CLASS_NO_DATA: "no data",
    CLASS_WITHIN: "within",
    CLASS_ABOVE: "above (cut remaining)",
    CLASS_BELOW: "below (over-dug)",
    CLASS_UNCERTAIN: "uncertain",
}


@dataclass(frozen=True)
class ReportConfig:
    """How as-built is compared with design; every field is recorded in summary.json."""

    tolerance_m: tuple[float, float] = (-0.03, 0.03)
    """Lower (negative, over-dug side) and upper (positive, cut-remaining side) limit of as-built minus design."""
    confidence_z: float = 1.96
    """Multiple of the cell's survey sigma used for the significance test (1.96 = two-sided 95 %)."""
    max_out_pct: float = 5.0
    """Largest share of the covered area that may be out of tolerance for the job to pass."""
    min_coverage_pct: float = 90.0
    """Smallest share of the design area (on the survey grid) that must be surveyed for a verdict."""
    min_hotspot_area_m2: float = 0.02
    """Out-of-tolerance regions smaller than this are not listed as hotspots (still counted in the areas)."""
    section: tuple[float, float, float, float] | None = None
    """Extra cross-section from (x1, y1) to (x2, y2), metres, in the DEM's frame."""
    export_grid: bool = False
    """Also write the terrain as the normalised grid pseudo-image (EGTN eqs. 8-14): terrain_grid.png/.npy/.json."""
    use_filled: bool = False
    """Compare interpolated cells too (DEM band ``filled`` > 0, or ``count`` == 0). Off: they are "no data"."""
    max_hotspots_listed: int = 50
    """Hotspots shown in the HTML (all of them go to hotspots.csv / .geojson)."""


@dataclass(frozen=True)
class ReportResult:
    """What ``report.run`` wrote and the key figures."""

    out_dir: Path
    """The report folder (report.html, deviation.png, deviation.tif, summary.json, hotspots.csv, hotspots.geojson)."""
    summary: dict
    """The content of summary.json."""
    passed: bool
    """Overall verdict is ``pass``."""
    verdict: str
    """``pass``, ``fail`` or ``inconclusive`` (see docs/report.md)."""


def _floats(text: str, flag: str, n: tuple[int, ...]) -> list[float]:
    from ..errors import ParameterError

    try:
        v = [float(p) for p in text.replace(" ", "").split(",") if p != ""]
    except ValueError as err:
        raise ParameterError(f"{flag} {text}: expected comma-separated numbers ({err})") from err
    if not all(math.isfinite(x) for x in v):
        raise ParameterError(f"{flag} {text}: expected finite numbers (no nan or inf)")
    if len(v) not in n:
        raise ParameterError(f"{flag} {text}: expected {' or '.join(map(str, n))} comma-separated numbers")
    return v


def parse_tolerance(text: str) -> tuple[float, float]:
    """``-0.03,+0.03`` (lower, upper, metres) or ``0.03`` (symmetric) -> (lower, upper)."""
    from ..errors import ParameterError

    v = _floats(text, "--tolerance", (1, 2))
    lo, hi = (-abs(v[0]), abs(v[0])) if len(v) == 1 else (v[0], v[1])
    if not (lo <= 0 <= hi) or lo == hi or max(-lo, hi) > 10:
        raise ParameterError(
            f"--tolerance {text}: needs lower <= 0 <= upper, lower < upper, in metres (e.g. -0.03,+0.03)"
        )
    return lo, hi


def parse_section(text: str | None) -> tuple[float, float, float, float] | None:
    """``X1,Y1,X2,Y2`` (metres) -> a tuple, or None."""
    from ..errors import ParameterError

    if text is None:
        return None
    v = _floats(text, "--section", (4,))
    if v[:2] == v[2:]:
        raise ParameterError(f"--section {text}: start and end are the same point")
    return (v[0], v[1], v[2], v[3])
