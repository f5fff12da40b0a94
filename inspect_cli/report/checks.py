"""Checks that name a likely mistake before it turns into a confident wrong answer.

A report compares files made by different people and tools. Some mistakes pass every format check and
still give a clean-looking result: a tolerance in the wrong unit (3 meant as cm, read as m: everything
within), a design in feet labelled as metres or the reverse (most of it "outside the survey grid", the
rest "out of tolerance"), a vertical datum that differs. Each check returns a message that names the
problem and the numbers behind it, or None.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..design import Surface
from ..io.dem import Dem
from .config import MAX_BARE_TOLERANCE_M

#: Metres per international foot.
FOOT_M = 0.3048
#: |median deviation| beyond this is more likely a datum or unit mismatch than digging.
DATUM_WARNING_M = 1.0
#: A rescaled design "agrees" with the survey when the median |as-built - design| is below this.
AGREE_M = 0.10
#: Surveyed cells sampled for the unit check (a random subset of a large DEM says the same).
UNIT_CHECK_SAMPLES = 20_000
#: Fewer surveyed cells on the design than this: too few to compare shapes.
MIN_CELLS = 50

#: (plan factor, vertical factor, what it would mean) for every unit mistake the check looks for.
UNIT_CANDIDATES = (
    (FOOT_M, FOOT_M, "the design looks like feet labelled as metres"),
    (1 / FOOT_M, 1 / FOOT_M, "the design looks like metres labelled as feet (or the survey is in feet)"),
    (1.0, FOOT_M, "the design's elevations look like feet labelled as metres"),
    (
        1.0,
        1 / FOOT_M,
        "the design's elevations look like metres labelled as feet (or the survey's are in feet)",
    ),
)


@dataclass(frozen=True)
class UnitMismatch:
    """A unit factor that makes the design agree with the survey much better than the design as read."""

    plan_factor: float
    """Factor on the design's x and y that makes it agree (1, 0.3048 or 3.2808)."""
    vertical_factor: float
    """Factor on the design's z that makes it agree (0.3048 or 3.2808)."""
    coverage_as_read: float
    """Share of the sampled surveyed cells that the design covers as read, 0..1."""
    coverage_scaled: float
    """The same share with the design rescaled, 0..1."""
    median_abs_as_read_m: float | None
    """Median |as-built - design| over the covered cells, design as read (None: it covers none)."""
    median_abs_scaled_m: float
    """Median |as-built - design| with the design rescaled."""
    message: str
    """One sentence for the site engineer with the numbers above and both extents."""

    def to_dict(self) -> dict:
        return asdict(self)


def tolerance_warning(tolerance_m: tuple[float, float]) -> str | None:
    """A warning when a tolerance limit is wider than any cut is graded to (it makes every cell "within")."""
    lo, hi = tolerance_m
    w = max(-lo, hi)
    if w > MAX_BARE_TOLERANCE_M:
        return (
            f"tolerance {lo:+g} / {hi:+g} m: {w:g} m is wider than any cut tolerance "
            f"(more than {MAX_BARE_TOLERANCE_M:g} m), so almost every cell is within it; is the unit right?"
        )
    return None


def datum_warning(median_m: float) -> str | None:
    """A warning when the median deviation is too large to be digging."""
    if abs(median_m) > DATUM_WARNING_M:
        return f"median deviation is {median_m:+.2f} m: check that the design and the survey share vertical datum and units"
    return None


def _length(v_m: float) -> str:
    return f"{v_m * 100:.1f} cm" if abs(v_m) < 1 else f"{v_m:.2f} m"


def _span(lo: float, hi: float) -> str:
    return f"{lo:.2f}..{hi:.2f}"


def _compare(zs: np.ndarray, zd: np.ndarray) -> dict:
    """Coverage, median |zs - zd|, spread of zs - zd (NMAD: blind to an offset) and relief (std) of zd."""
    m = np.isfinite(zd)
    out = {"coverage": float(m.mean()) if m.size else 0.0, "cells": int(m.sum())}
    if m.sum() < MIN_CELLS:
        return {**out, "median_abs_m": None, "spread_m": None, "relief_m": None}
    r = zs[m] - zd[m]
    return {
        **out,
        "median_abs_m": float(np.median(np.abs(r))),
        "spread_m": float(1.4826 * np.median(np.abs(r - np.median(r)))),
        "relief_m": float(np.std(zd[m])),
    }


def unit_mismatch(dem: Dem, design: Surface) -> UnitMismatch | None:
    """The foot/metre factor that would make ``design`` agree with the survey ``dem``, if there is one.

    The design is sampled at (up to ``UNIT_CHECK_SAMPLES``) surveyed cells as read and rescaled by each
    of ``UNIT_CANDIDATES``. A factor is named when, rescaled, the design

    - covers at least half of the surveyed cells while as read it covers less than half (its extent is off
      by the factor) and agrees with them (median |as-built - design| under ``AGREE_M``, or the same shape), or
    - has the survey's shape: its relief is more than 3 times the spread of as-built minus design, and that
      spread is 3 times smaller than with the design as read. An offset alone (cut still to do on a level
      design) never counts: only a shape that agrees after rescaling does.
    """
    z = dem.elevation
    ok = np.isfinite(z)
    if ok.sum() < MIN_CELLS:
        return None
    X, Y = dem.grid.centers()
    xs, ys, zs = X[ok], Y[ok], z[ok]
    if zs.size > UNIT_CHECK_SAMPLES:
        pick = np.sort(np.random.default_rng(0).choice(zs.size, UNIT_CHECK_SAMPLES, replace=False))
        xs, ys, zs = xs[pick], ys[pick], zs[pick]
    base = _compare(zs, design.sample(xs, ys))
    best = None
    for plan, vertical, what in UNIT_CANDIDATES:
        s = _compare(zs, design.scaled(plan, vertical).sample(xs, ys))
        if s["median_abs_m"] is None:
            continue
        agrees = s["median_abs_m"] <= AGREE_M or s["relief_m"] > 3 * s["spread_m"]
        by_extent = (
            base["coverage"] < 0.5
            and s["coverage"] >= max(0.5, 2 * base["coverage"])
            and agrees
            and (base["median_abs_m"] is None or s["median_abs_m"] <= base["median_abs_m"])
        )
        by_shape = (
            base["spread_m"] is not None
            and s["coverage"] >= max(0.5, base["coverage"] - 0.1)
            and s["spread_m"] <= AGREE_M
            and s["relief_m"] > 3 * s["spread_m"]
            and base["spread_m"] > 3 * s["spread_m"]
        )
        if (by_extent or by_shape) and (best is None or s["median_abs_m"] < best[0]["median_abs_m"]):
            best = (s, plan, vertical, what)
    if best is None:
        return None
    s, plan, vertical, what = best
    factor = vertical if plan == 1.0 else plan
    e, zr = design.extent, design.z_range_m
    zq = np.percentile(zs, [1, 99])
    d_ext = (
        f"design x {_span(e[0], e[1])}, y {_span(e[2], e[3])}, z {_span(*zr)} m"
        if e is not None
        else "design: a plane"
    )
    s_ext = (
        f"survey x {_span(float(xs.min()), float(xs.max()))}, y {_span(float(ys.min()), float(ys.max()))}, "
        f"z {_span(float(zq[0]), float(zq[1]))} m"
    )
    cov_f, cov_1 = f"{100 * s['coverage']:.0f} %", f"{100 * base['coverage']:.0f} %"
    if base["median_abs_m"] is None:
        how = (
            f"scaled by {factor:.5g} it covers {cov_f} of the surveyed cells (as read: {cov_1}) and agrees with "
            f"them to a median |as-built - design| of {_length(s['median_abs_m'])}"
        )
    else:
        how = (
            f"scaled by {factor:.5g} it agrees with the survey to a median |as-built - design| of "
            f"{_length(s['median_abs_m'])} (as read: {_length(base['median_abs_m'])}) and covers {cov_f} of the "
            f"surveyed cells (as read: {cov_1})"
        )
    msg = f"{what}: {how}; {d_ext}; {s_ext}; check the design's units (or the DEM's CRS)"
    return UnitMismatch(
        plan, vertical, base["coverage"], s["coverage"], base["median_abs_m"], s["median_abs_m"], msg
    )


def placement_note(survey: dict) -> str | None:
    """``placement sigma X cm (largest: LINK Y cm)`` from the survey record's error budget, or None.

    ``survey`` is the report's record of survey.json (``run.survey_record``): its ``placement_sigma_cm``
    and ``placement_budget``."""
    b = survey.get("placement_budget")
    if not isinstance(b, dict) or not isinstance(survey.get("placement_sigma_cm"), (int, float)):
        return None
    links = [
        ln
        for ln in b.get("links", [])
        if isinstance(ln.get("elevation_rms_cm"), (int, float)) and np.isfinite(ln["elevation_rms_cm"])
    ]
    big = max(links, key=lambda ln: ln["elevation_rms_cm"], default=None)
    where = "" if b.get("placement_applicable") else "; vehicle frame: placement not applicable"
    refined = survey.get("mount_refined")
    moved = (
        f"; the camera's place refined by the sweep: x {refined[0]:+.1f} cm, y {refined[1]:+.1f} cm"
        if refined
        else ""
    )
    ctrl = b.get("control")
    if isinstance(ctrl, dict) and isinstance(ctrl.get("total_cm_before_control"), (int, float)):
        # Corrected to control points: the stated sigma is the fit's, the chain's links are what it replaced.
        return (
            f"placement sigma {survey['placement_sigma_cm']:.2f} cm (corrected to {ctrl.get('points')} control "
            f"points; the chain alone: {ctrl['total_cm_before_control']:.2f} cm{where}{moved})"
        )
    most = f" (largest: {big['name']} {big['elevation_rms_cm']:.2f} cm{where}{moved})" if big else ""
    return f"placement sigma {survey['placement_sigma_cm']:.2f} cm{most}"


def placement_warning(survey: dict, tolerance_m: tuple[float, float]) -> str | None:
    """A warning when the placement chain's 1-sigma exceeds half the narrower tolerance side: the as-is
    comparison with the design then says more about where the survey sits than about the digging."""
    s = survey.get("placement_sigma_cm")
    if not isinstance(s, (int, float)) or not np.isfinite(s):
        return None
    half = 50.0 * min(-tolerance_m[0], tolerance_m[1])
    if s <= half:
        return None
    return (
        f"the survey's placement sigma is {s:.1f} cm, more than half the tolerance ({half * 2:.1f} cm): "
        "cells near a tolerance limit are classed by where the survey sits as much as by the digging "
        "(survey.json placement_budget names the largest links)"
    )


def _row_numbers(names) -> bool:
    """Whether ``names`` are just 1..N, what the CSV readers give rows without a name column."""
    return list(names) == [str(i + 1) for i in range(len(names))]


def control_reuse(
    dem_path, names: list[str], x: np.ndarray, y: np.ndarray, tol: float = 0.01
) -> tuple[list[str], str | None]:
    """Checkpoints that are control points of the survey beside ``dem_path`` (its survey.json ``control``).

    A checkpoint is one when it has a control point's name or lies within ``tol`` (the DEM's units) of
    one in x and y: the survey was adjusted to those points, so they cannot check it. Returns the
    names of such checkpoints (each with the control point it matches) and the survey.json read
    (None when there is none or it records no control points)."""
    import json
    from pathlib import Path

    f = Path(dem_path).parent / "survey.json"
    try:
        doc = json.loads(f.read_text()) if f.is_file() else None
    except (OSError, ValueError):
        return [], None
    ctrl = doc.get("control") if isinstance(doc, dict) else None
    pts = ctrl.get("points") if isinstance(ctrl, dict) else None
    if not pts:
        return [], None
    cn = [str(p.get("name")) for p in pts]
    cxy = np.array([[p.get("x", np.nan), p.get("y", np.nan)] for p in pts], np.float64)
    return matching_control(names, x, y, cn, cxy, tol), str(f)


def matching_control(
    names: list[str],
    x: np.ndarray,
    y: np.ndarray,
    control_names: list[str],
    control_xy: np.ndarray,
    tol: float,
) -> list[str]:
    """The checkpoints (``names`` at ``x``, ``y``) that are control points (``control_names`` at
    ``control_xy`` (M, 2)): the same name, or within ``tol`` in x and y; each as ``name (control point c)``."""
    cn = list(control_names)
    cxy = np.asarray(control_xy, np.float64).reshape(-1, 2)
    d = np.hypot(
        np.asarray(x, np.float64)[:, None] - cxy[:, 0], np.asarray(y, np.float64)[:, None] - cxy[:, 1]
    )
    near = d <= tol
    # Names count only when both files had them: a file without a name column is numbered 1..N by its
    # reader, and checkpoint "1" is not control point "1" (positions still catch a reused point).
    if _row_numbers(names) or _row_numbers(cn):
        same = np.zeros((len(names), len(cn)), bool)
    else:
        same = np.array([[n == c for c in cn] for n in names], bool).reshape(len(names), len(cn))
    hit = near | same
    return [
        f"{n} (control point {cn[int(np.flatnonzero(hit[i])[0])]})"
        for i, n in enumerate(names)
        if hit[i].any()
    ]
