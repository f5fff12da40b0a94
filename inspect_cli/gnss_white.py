"""The GNSS fixes' white noise, from their differences in time: the part of a fix's error that averages out.

A fix's stated sigma covers its white noise and its slowly varying error (multipath, the reference
station's corrections) together, and only the white part averages out over a sweep's fixes
(:func:`placement.gnss_sigma_parts`). A difference of order ``n`` over ``n + 1`` consecutive fixes is zero
for anything that is a polynomial of degree below ``n`` over those fixes: it takes out the slow error (a
random walk moves by ``bias x sqrt(dt / period)`` per fix, 0.06 cm at 1 Hz for the simulator's 1 cm over
300 s) and whatever of the machine's motion is that smooth, and leaves the white noise. No model of the
machine enters, and no swing reading: the readings' own noise (2 deg per reading for the simulator's
encoder, 7 cm along a 2 m arc) is what made the fit's radial residuals overstate the white part (0.47 cm of
radial misfit with no GNSS error at all, on the standard sweep).

The antenna moves during a sweep, so each component is differenced in a series the swing does not move,
or moves smoothly enough for the order taken:

- horizontal: each fix's distance from the fitted swing axis (the placement's origin), second differences.
  The antenna draws a circle about that axis, so the distance stays constant whatever the swing does; the raw
  eastings would carry the arc's centripetal acceleration ``r w^2 dt^2`` (a 2 m arm at 30 deg/s: 0.55 cm per
  second difference at 10 Hz, 55 cm at 1 Hz, against 2.4 cm for 1 cm of white noise). An error ``c`` of the
  fitted centre enters as ``u(t) . c``, which turns with the swing and is as smooth as it. Only the radial
  component of each fix's noise is measured; it is taken as the per-axis figure (the receiver states one
  horizontal sigma for both axes).
- vertical: the heights less the fit's modelled antenna height, second differences. The model takes out a
  tilted machine's height wave (radius x tilt over the arc); the readings' noise moves a modelled height only by
  radius x tilt x their error (0.1 mm at 2 m, 0.1 deg of tilt and 2 deg of reading error).
- heading: the headings themselves, third differences. The heading turns with the cabin, and the swing
  readings cannot take that turn out (their noise is 40 times the heading's); a third difference takes out a
  turn at constant angular acceleration and leaves the swing's jerk ``j dt^3`` (the simulator's eased sweep:
  under 1e-5 deg at 10 Hz; a real cabin starting a swing at 60 deg/s^3: 0.06 deg at 10 Hz, against 0.22 deg for 0.05
  deg of white noise: those windows are few, and the robust scale below ignores them). Below 4 Hz
  (:data:`HEADING_MAX_SPACING_S`) the jerk over three steps is no longer small and the headings' white part
  is not measured: the stated sigma is kept whole.

Gaps and rates: the differences are divided differences over the fixes' own times, each normalised to the
variance of one fix's white noise (weights ``w_j = 1 / prod_{k != j} (t_j - t_k)``, the difference
``sum w_j x_j / sqrt(sum w_j^2)``), so uneven spacing and any rate from 1 to 10 Hz need no resampling, and a
heading left out (a jump, a missing one) only lengthens one window. A window spanning more than
:data:`GAP_FACTOR` times the median spacing per step is left out: whatever is slow grows across a gap.

The scale is robust, the median absolute difference over 0.6745: the few windows in which the swing starts
or stops sharply, or a fix jumps, do not count. Noise correlated from fix to fix (a receiver's filter, at
10 Hz common) makes the differences smaller than the white noise, so the sigma left after taking the white
part out then errs on the large side.
"""

from __future__ import annotations

import math

import numpy as np

from .io.gnss import GnssFixes

ORDERS = {"horizontal_m": 2, "vertical_m": 2, "heading_deg": 3}
"""The difference order of each component (module docstring: why the heading's is higher)."""
GAP_FACTOR = 3.0
"""A window longer than this many median spacings per step spans a gap and is left out."""
HEADING_MAX_SPACING_S = 0.25
"""Headings further apart than this (under 4 Hz) measure no white noise (NaN: the stated sigma kept whole): a
swing's jerk over three such steps is no longer small against the noise (at 1 Hz a +-20 deg swing over 30 s
read 0.062 deg of white for 0.05)."""
MIN_WINDOWS = 10
"""Fewer windows than this measure no white noise (NaN): the placement then keeps the stated sigma whole."""
MAD_TO_SIGMA = 1.0 / 0.6744897501960817
"""The median absolute value of a unit normal is 0.6745."""
WHITE_CAP = 0.9
"""The white part taken out of a stated sigma is at most this fraction of it (:func:`white_taken`): the slow part
left is never below ``sqrt(1 - 0.9^2)`` = 0.44 of the stated sigma."""


def normalised_differences(t_s: np.ndarray, x: np.ndarray, order: int) -> np.ndarray:
    """Divided differences of ``order`` over every ``order + 1`` consecutive finite samples of ``x`` (N,) at
    increasing times ``t_s`` (N,), each scaled to unit variance for white noise of unit sigma; windows that
    span a gap (:data:`GAP_FACTOR`) left out."""
    ok = np.isfinite(x) & np.isfinite(t_s)
    t, v = np.asarray(t_s, np.float64)[ok], np.asarray(x, np.float64)[ok]
    m = len(t) - order
    if m <= 0:
        return np.zeros(0)
    span = t[order:] - t[:m]
    dt = np.diff(t)
    step = float(np.median(dt))
    # A window with two fixes at one time (a library caller's duplicate stamp) has no divided difference.
    inner = np.stack([dt[j : j + m] for j in range(order)], axis=1) > 0
    keep = inner.all(axis=1) & (span <= GAP_FACTOR * order * step)
    tk = np.stack([t[j : j + m] for j in range(order + 1)], axis=1)[keep]
    # Weights of the divided difference, one loop step per point of the window (order + 1 <= 4).
    w = np.ones_like(tk)
    for j in range(order + 1):
        for i in range(order + 1):
            if i != j:
                w[:, j] /= tk[:, j] - tk[:, i]
    win = np.stack([v[j : j + m] for j in range(order + 1)], axis=1)[keep]
    return np.sum(w * win, axis=1) / np.sqrt(np.sum(w**2, axis=1))


def difference_sigma(t_s: np.ndarray, x: np.ndarray, order: int) -> float:
    """Robust 1-sigma of ``x``'s white noise from its :func:`normalised_differences`; NaN with fewer than
    :data:`MIN_WINDOWS` windows."""
    d = normalised_differences(t_s, x, order)
    if len(d) < MIN_WINDOWS:
        return float("nan")
    return float(np.median(np.abs(d)) * MAD_TO_SIGMA)


def white_noise(
    fixes: GnssFixes,
    centre: np.ndarray,
    modelled_height: np.ndarray | None = None,
    units_per_m: float = 1.0,
) -> dict:
    """The fixes' white noise per component (module docstring): ``horizontal_m`` (per axis) and ``vertical_m``,
    m, ``heading_deg``, deg; NaN where too few fixes (or headings) measure it.

    Parameters
    ----------
    fixes : one sweep's fixes in time order, site units (the fit's: RTK, inside the sweep).
    centre : (2,) the swing axis's easting and northing (the placement's origin), site units.
    modelled_height : (N,) the fit's modelled antenna height at each fix, site units; None takes the heights
        as they are (a level machine's antenna stays at one height).
    units_per_m : site units per metre.
    """
    t = np.asarray(fixes.t_s, np.float64)
    radial = np.hypot(*(fixes.enh[:, :2] - np.asarray(centre, np.float64)[:2]).T)
    height = fixes.enh[:, 2] - (0.0 if modelled_height is None else np.asarray(modelled_height, np.float64))
    heading = np.asarray(fixes.heading_deg, np.float64)
    has = np.isfinite(heading)
    if has.any():
        # Unwrapped over the finite ones: a heading through north is no jump of 360 deg.
        heading = heading.copy()
        heading[has] = np.degrees(np.unwrap(np.radians(heading[has])))
    k = float(units_per_m)
    return {
        "horizontal_m": difference_sigma(t, radial, ORDERS["horizontal_m"]) / k,
        "vertical_m": difference_sigma(t, height, ORDERS["vertical_m"]) / k,
        "heading_deg": difference_sigma(t, heading, ORDERS["heading_deg"])
        if has.sum() > 1 and float(np.median(np.diff(t[has]))) <= HEADING_MAX_SPACING_S
        else float("nan"),
    }


def white_taken(stated: float, white: float, cap: float = WHITE_CAP) -> float:
    """The white part taken out of a stated sigma: the measured ``white``, at most ``cap`` of ``stated``; 0 when
    it is unknown (NaN: nothing is taken out, the stated sigma is kept whole).

    Why a cap, and not the stated sigma kept whole above a threshold (the rule until issue 19's review): at the
    threshold the slow part jumped from 0.44 to 1 times the stated sigma, and the white estimate's own sampling
    spread (6 % over a sweep's 600 fixes, 18 % over 60: tests/test_gnss_white.py) decided the
    side. Capped, the slow part ``sqrt(stated^2 - min(white, cap stated)^2)`` is continuous and never grows as
    more white noise is measured; its slope against the white part is at most ``0.9 / 0.44`` = 2.1 (a white part
    off by 0.05 of the stated sigma moves it by 0.1 of the stated or less) and zero above the cap, where the
    white estimate's noise then no longer matters. Below the cap nothing changes. Above it the split is not resolved: the estimate's sampling error and a receiver's
    filter (correlated fixes read less white noise in their differences) are of the size of what is left, so
    at least 0.44 of the stated sigma is kept as what does not average.

    The simulator's white parts are configured below the cap, at 0.71, 0.80 and 0.71 of the stated horizontal,
    vertical and heading sigma (simulate.config.GeorefConfig: 1 of 1.41 cm, 2 of 2.5 cm, 0.05 of 0.071 deg),
    but a draw's sampling noise does reach it: over a sweep's 600 fixes (10 Hz, 60 s) the vertical's in about
    2 % of draws and the others' almost never (none of 4000); over 60 fixes the vertical's in about a quarter
    (26 %), the horizontal's in 9 % and the heading's in 10 % (of 60 measured headings: at 1 Hz they are not
    measured, :data:`HEADING_MAX_SPACING_S`). A seeded Monte Carlo of 4000 series each, white noise and the
    bias walk; the normal approximation with the estimate's derived sd (tests/test_gnss_white.py) gives 25 %
    for the vertical over 60. Such a draw keeps 0.44 of the stated sigma as slow (the vertical's configured
    slow part is 0.60), what a white estimate just below the cap gives too, and the placement warns.

    A receiver whose fixes scatter as much as it states, or more, has a figure that may not cover its slow
    error at all: that is a warning (:func:`placement.gnss_sigma_parts`), and its sigma is then the smaller one
    the cap gives (0.44 of the stated, before: all of it); state a realistic figure in the rig
    (rig.yaml ``gnss.gnss``) for such a receiver.
    """
    if not (math.isfinite(white) and math.isfinite(stated)):
        return 0.0
    return min(max(float(white), 0.0), cap * float(stated))


def capped(stated: float, white: float, cap: float = WHITE_CAP) -> bool:
    """Whether the measured white part reaches the cap (or is unknown): :func:`white_taken` is then not the
    measured figure, which the placement warns about."""
    return not (math.isfinite(white) and white < cap * stated)


def slow_part(stated: float, white: float, cap: float = WHITE_CAP) -> float:
    """What of a stated sigma does not average out over a sweep: ``sqrt(stated^2 - w^2)``, ``w`` the white part
    taken out (:func:`white_taken`: the measured one, capped at ``cap`` of the stated sigma; 0 when unknown)."""
    w = white_taken(stated, white, cap)
    return math.sqrt(max(float(stated) ** 2 - w**2, 0.0))
