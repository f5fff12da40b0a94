"""Options and result of the report stage."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

#: Codes of the ``class`` band of deviation.tif (NaN = outside the design). The words are the report's
#: vocabulary, used the same everywhere: "cut remaining" (above design), "over-dug" (below), "not surveyed".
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
    CLASS_NO_DATA: "not surveyed",
    CLASS_WITHIN: "within",
    CLASS_ABOVE: "above (cut remaining)",
    CLASS_BELOW: "below (over-dug)",
    CLASS_UNCERTAIN: "uncertain",
}


@dataclass(frozen=True)
class ReportConfig:
    """How as-built is compared with design; every field is recorded in summary.json."""

    tolerance_m: tuple[float, float] = (-0.03, 0.03)
    """Lower (negative, over-dug side) and upper (positive, cut-remaining side) limit of as-built minus design, metres."""
    confidence_z: float = 1.96
    """Multiple of the cell's survey sigma used for the significance test (1.96 = two-sided 95 %)."""
    max_out_pct: float = 5.0
    """Largest share of the whole design (plan area) that may be out of tolerance for the job to pass, percent."""
    min_coverage_pct: float = 90.0
    """Smallest share of the whole design (plan area, off the survey grid included) that must be surveyed for a verdict, percent."""
    min_hotspot_area_m2: float = 0.02
    """Out-of-tolerance regions smaller than this are not listed as hotspots (still counted in the areas)."""
    section: tuple[float, float, float, float] | None = None
    """Extra cross-section from (x1, y1) to (x2, y2), metres, in the DEM's frame."""
    export_grid: bool = False
    """Also write the terrain as the normalised grid pseudo-image (EGTN eqs. 8-14): terrain_grid.png/.npy/.json."""
    use_filled: bool = False
    """Compare interpolated cells too (DEM band ``filled`` > 0, or ``count`` == 0). Off: they are not surveyed."""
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


#: A bare tolerance (no unit) above this many metres is refused: no cut is graded to half a metre, so the
#: number was almost certainly meant in centimetres or millimetres.
MAX_BARE_TOLERANCE_M = 0.5
#: Metres per unit suffix accepted by ``parse_length_m``.
LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_LENGTH = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)(mm|cm|m)?$", re.IGNORECASE)


def _floats(text: str, name: str, n: tuple[int, ...]) -> list[float]:
    from ..errors import ParameterError

    try:
        v = [float(p) for p in text.replace(" ", "").split(",") if p != ""]
    except ValueError as err:
        raise ParameterError(f"{name} {text}: expected comma-separated numbers ({err})") from err
    if not all(math.isfinite(x) for x in v):
        raise ParameterError(f"{name} {text}: expected finite numbers (no nan or inf)")
    if len(v) not in n:
        raise ParameterError(f"{name} {text}: expected {' or '.join(map(str, n))} comma-separated numbers")
    return v


def parse_length_m(text: str, name: str = "length") -> tuple[float, str | None]:
    """``3cm``, ``30mm``, ``0.03m`` or ``0.03`` -> (metres, the unit written or None for a bare number).

    ``name`` is what the value is called in the message of the ParameterError raised for anything else.
    """
    from ..errors import ParameterError

    t = text.strip().replace(" ", "")
    m = _LENGTH.match(t)
    if m is None:
        try:
            infinite = not math.isfinite(float(re.sub(r"(mm|cm|m)$", "", t, flags=re.IGNORECASE)))
        except ValueError:
            infinite = False
        if infinite:
            raise ParameterError(f"{name} {text}: expected finite numbers (no nan or inf)")
        raise ParameterError(f"{name} {text}: expected a length such as 3cm, 30mm, 0.03m or 0.03 (metres)")
    unit = m.group(2).lower() if m.group(2) else None
    return float(m.group(1)) * LENGTH_UNITS_M[unit or "m"], unit


def parse_tolerance(text: str, name: str = "tolerance") -> tuple[float, float]:
    """``-3cm,+3cm`` (lower, upper) or ``3cm`` (symmetric) -> (lower, upper) in metres.

    Each value takes a unit (``mm``, ``cm``, ``m``); a bare number is metres, and a bare number above
    ``MAX_BARE_TOLERANCE_M`` is a ParameterError that suggests the unit (``3`` was meant as 3 cm, not 3 m:
    taken as metres, every deviation would be within tolerance).
    """
    from ..errors import ParameterError

    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    if len(parts) not in (1, 2):
        raise ParameterError(
            f"{name} {text}: expected 1 or 2 comma-separated lengths (e.g. 3cm or -3cm,+2cm)"
        )
    vals = [parse_length_m(p, name) for p in parts]
    bare = [abs(v) for v, unit in vals if unit is None]
    if bare and max(bare) > MAX_BARE_TOLERANCE_M:
        # The same digits with the unit they were most likely meant in: centimetres for the usual few,
        # millimetres for tens.
        unit = "cm" if max(bare) <= 20 else "mm"
        hint = ",".join(p if u else p + unit for p, (_, u) in zip(parts, vals, strict=True))
        raise ParameterError(
            f"{name} {text}: {max(bare):g} m is not a plausible cut tolerance; did you mean {hint}? "
            "(a number without a unit is metres: write the unit, mm, cm or m)"
        )
    v = [x for x, _ in vals]
    lo, hi = (-abs(v[0]), abs(v[0])) if len(v) == 1 else (v[0], v[1])
    if not (lo <= 0 <= hi) or lo == hi or max(-lo, hi) > 10:
        raise ParameterError(
            f"{name} {text}: needs lower <= 0 <= upper, lower < upper, at most 10 m (e.g. -3cm,+3cm)"
        )
    return lo, hi


def parse_section(text: str | None, name: str = "section") -> tuple[float, float, float, float] | None:
    """``X1,Y1,X2,Y2`` (metres) -> a tuple, or None."""
    from ..errors import ParameterError

    if text is None:
        return None
    v = _floats(text, name, (4,))
    if v[:2] == v[2:]:
        raise ParameterError(f"{name} {text}: start and end are the same point")
    return (v[0], v[1], v[2], v[3])
