"""The fixes' white noise from their differences in time (gnss_white), what the placement's sigmas and the
error budget's GNSS links make of it: synthetic fixes and the tiny sweep, no simulated site."""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_placement_budget import (
    _plane_dem,  # the 25 deg slope over the vehicle-frame ROI, in site coordinates
)

from inspect_cli.geometry import rotvec
from inspect_cli.georef import T_site_vehicle_from, load_crs
from inspect_cli.gnss_white import MIN_WINDOWS, difference_sigma, normalised_differences, white_noise
from inspect_cli.io.gnss import GnssFixes
from inspect_cli.placement import fit_placement
from inspect_cli.placement_model import elevation_change
from inspect_cli.placement_mount import MountPriors, fit_answer
from inspect_cli.simulate import rigs
from inspect_cli.simulate.config import config_for, georef_for, sweep_swing_deg
from inspect_cli.simulate.gnss import antenna_truth, fix_times_s, random_walk, simulate_fixes
from inspect_cli.site_frame import similarity
from inspect_cli.survey.placement_budget import placement_budget

ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
SLOPE = math.tan(math.radians(25.0))


@functools.cache
def _mad_sd(order: int) -> float:
    """``sqrt(n)`` times the sampling sd of :func:`gnss_white.difference_sigma` over ``n`` windows of unit white
    noise at even spacing, derived (not measured): 1.406 for second differences, 1.508 for third.

    The sigma is the median of ``|d|`` over ``q = 0.6745``. A sample median's asymptotic variance is that of
    its influence function, ``(1/2 - 1{|d| <= q}) / (2 phi(q))`` (``2 phi(q)`` the density of ``|d|`` at its
    median), summed over the lags at which the windows correlate: overlapping windows share fixes, and the
    normalised differences of lag ``k`` have ``rho_k = sum_j w_j w_(j+k)`` of the unit binomial weights (order
    2: ``(1, -2, 1) / sqrt 6``, ``rho = -2/3, 1/6``). Each lag adds ``2 (P(|d_0| <= q, |d_k| <= q) - 1/4)``, a
    bivariate normal rectangle. Independent windows would give 1.166 (the classic MAD figure); the tests' old
    bound, ``1.166 sqrt((order + 1) / n)``, counted the windows as ``n / (order + 1)`` independent ones, 1.44 and
    1.55 times the derived sd. A seeded Monte Carlo of 2000 series (60-3000 fixes) gave 1.38-1.41 and 1.46-1.50.
    """
    from scipy.stats import multivariate_normal, norm

    q = norm.ppf(0.75)
    w = np.array([math.comb(order, j) * (-1.0) ** j for j in range(order + 1)])
    w /= np.linalg.norm(w)
    var = 0.25
    for k in range(1, order + 1):
        rho = float(w[:-k] @ w[k:])
        mvn = multivariate_normal([0.0, 0.0], [[1.0, rho], [rho, 1.0]])
        inside = mvn.cdf([q, q]) - 2 * mvn.cdf([q, -q]) + mvn.cdf([-q, -q])
        var += 2 * (inside - 0.25)
    return math.sqrt(var) / (2 * norm.pdf(q) * q)


def _mad_tol(windows: int, order: int, k: float = 4.0) -> float:
    """``k`` sd (:func:`_mad_sd`) of a white part measured over ``windows`` windows, relative. The tests' series
    are uneven (10 % of the fixes missing), which changes the lags' correlations a little; 4 sd leaves room."""
    return k * _mad_sd(order) / math.sqrt(windows)


def _arc_fixes(
    rate_hz: float, n: int, rng, white=(0.01, 0.02, 0.05), swing=None
) -> tuple[GnssFixes, np.ndarray]:
    """An antenna 1.84 m off the swing axis at ``rate_hz``, white noise plus the simulator's bias walk, with 10 %
    of the fixes missing at random and a 20-fix gap."""
    t = np.arange(n) / rate_hz
    psi = np.radians(90.0 * np.sin(2 * np.pi * t / 20.0)) if swing is None else swing(t)  # up to 28 deg/s
    centre = np.array([674_000.0, 6_580_000.0])
    r = 1.84
    enh = np.c_[centre[0] + r * np.cos(psi), centre[1] + r * np.sin(psi), np.full(n, 30.0)]
    heading = np.degrees(np.pi / 2 - psi - 0.5)  # the baseline turns with the cabin (azimuth: clockwise)
    walk = [random_walk(n, 1 / rate_hz, b, 300.0, 300.0, rng) for b in (0.01, 0.01, 0.015, 0.05)]
    noise = rng.normal(size=(n, 4)) * np.r_[white[0], white[0], white[1], white[2]] + np.stack(walk, 1)
    keep = rng.random(n) > 0.1
    keep[n // 2 : n // 2 + 20] = False
    f = GnssFixes(
        Path("gnss.csv"),
        t[keep],
        (enh + noise[:, :3])[keep],
        np.mod(heading + noise[:, 3], 360.0)[keep],
        ("rtk_fixed",) * int(keep.sum()),
        np.tile([0.0141, 0.0141, 0.025], (int(keep.sum()), 1)),
        np.full(int(keep.sum()), 0.0707),
    )
    return f, centre


def test_divided_differences_are_unit_white_noise_on_any_spacing():
    # Uneven times: a quadratic (order 3: a cubic) differences to zero, and unit white noise to unit variance.
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.05, 0.15, 4000))
    for order in (2, 3):
        poly = np.polyval(rng.normal(size=order), t)
        assert np.abs(normalised_differences(t, poly * 1e-3, order)).max() < 1e-9
        d = normalised_differences(t, rng.normal(size=len(t)), order)
        # Mean square of ~4000 correlated unit squares: well within 10 % (its sd is about 3 %).
        assert abs(np.mean(d**2) - 1) < 0.1
    # A gap of 3 s in 0.1 s steps: no window spans it.
    t2 = np.r_[np.arange(50) * 0.1, 8.0 + np.arange(50) * 0.1]
    assert len(normalised_differences(t2, np.zeros(100), 2)) == 2 * (50 - 2)
    assert math.isnan(difference_sigma(t2[: MIN_WINDOWS + 1], np.zeros(MIN_WINDOWS + 1), 2))


@pytest.mark.parametrize("rate_hz", [1.0, 10.0])
def test_white_noise_under_a_fast_swing_with_gaps(rate_hz):
    # A cabin swinging +-90 deg at up to 28 deg/s: the raw eastings' second differences hold the arc's
    # centripetal acceleration (r w^2 dt^2: 45 cm at 1 Hz); the distance from the swing axis does not, even
    # about a centre 3 cm off.
    rng = np.random.default_rng(int(rate_hz))
    n = 3000
    f, centre = _arc_fixes(rate_hz, n, rng)
    w = white_noise(f, centre + [0.03, -0.02])
    windows = len(f) - 3  # a few less across the gaps; the tolerance is not that tight
    assert abs(w["horizontal_m"] / 0.01 - 1) < _mad_tol(windows, 2)
    assert abs(w["vertical_m"] / 0.02 - 1) < _mad_tol(windows, 2)
    raw = difference_sigma(f.t_s, f.enh[:, 0], 2)
    if rate_hz == 1.0:
        assert raw > 5 * 0.01  # why the radial distance: the arc is in the raw coordinates
    else:
        # Heading, third differences: the swing's jerk (2.8 deg/s^3) leaves 0.003 deg per difference at 10 Hz.
        assert abs(w["heading_deg"] / 0.05 - 1) < _mad_tol(windows, 3)


def test_white_noise_of_a_slow_swing_headings_at_5_hz_not_at_1_hz():
    # At 5 Hz a survey sweep's slow turn (60 deg over 60 s, eased) leaves 3e-5 deg per third difference. At 1 Hz
    # a real swing's jerk over three steps is no longer small (a +-20 deg swing over 30 s read 0.062 deg for
    # 0.05): the headings' white part is not measured there and the stated sigma is kept whole.
    rng = np.random.default_rng(5)
    n = 3000
    swing = lambda t: np.radians(30.0 * np.cos(np.pi * t / 60.0))  # noqa: E731
    f, centre = _arc_fixes(5.0, n, rng, swing=swing)
    w = white_noise(f, centre)
    assert abs(w["heading_deg"] / 0.05 - 1) < _mad_tol(len(f) - 4, 3)
    f1, centre1 = _arc_fixes(1.0, n, rng, swing=swing)
    w1 = white_noise(f1, centre1)
    assert np.isnan(w1["heading_deg"]) and np.isfinite(w1["horizontal_m"])


@pytest.fixture(scope="module")
def tiny_case():
    """The tiny sweep (12 frames, 60 s, 10 Hz fixes) of a level machine in EPSG:3006, noise-free fixes."""
    cfg = config_for("smooth-slope", "tiny", 0)
    geo = georef_for("EPSG:3006", ORIGIN)
    T = T_site_vehicle_from(*geo.site_origin)
    Tcg = rigs.nominal_T_cabin_gnss()
    t = np.linspace(0, cfg.sweep_duration_s, cfg.frames)
    return {
        "geo": geo,
        "crs": load_crs(geo.crs, "EPSG:3006"),
        "T": T,
        "Tcg": Tcg,
        "truth": antenna_truth(cfg, fix_times_s(cfg, geo), similarity(T, 1.0), Tcg),
        "t": t,
        "swing": sweep_swing_deg(cfg, t),
        "rig": rigs.with_gnss(rigs.nominal_rig(), Tcg, "nominal"),
    }


def _fit(c, fixes, readings_deg):
    logging.disable(logging.WARNING)  # "level assumed", once per fit
    try:
        return fit_placement(fixes, c["t"], readings_deg, 0.0, c["Tcg"], c["crs"])
    finally:
        logging.disable(logging.NOTSET)


def test_the_placement_white_part_is_the_fixes_not_the_swing_readings_misfit(tiny_case):
    # The simulator's 2 deg per swing reading on 12 frames: the modelled antenna runs up to 6 cm along the arc
    # off the fixes, and the fit's origin off the arc's centre; the fit's radial residuals then scatter ~15 %
    # more than the fixes' 1 cm of white noise (the residual estimate failed this). The fixes' own
    # differences do not see the readings.
    c = tiny_case
    g = c["geo"]
    draws, got = 20, []
    for i in range(draws):  # one fit per draw
        rng = np.random.default_rng([11, i])
        readings = c["swing"] + 2.0 * rng.normal(size=len(c["t"]))
        pl = _fit(c, simulate_fixes(c["truth"], g, 1.0, rng, Path("gnss.csv")), readings)
        got.append([pl.sigma_parts["white"][k] for k in ("horizontal_m", "vertical_m", "heading_deg")])
    n = pl.fixes_used
    mean = np.mean(got, 0)
    want = np.r_[g.gnss_white_horizontal_m, g.gnss_white_vertical_m, g.gnss_white_heading_deg]
    tol = np.r_[_mad_tol(n - 2, 2), _mad_tol(n - 2, 2), _mad_tol(n - 3, 3)] / math.sqrt(draws)
    assert np.all(np.abs(mean / want - 1) < tol), (mean, want, tol)
    # The placement's sigmas: sqrt(stated^2 - white^2) (and the formal part, a few per cent of it).
    s_h = math.sqrt(g.gnss_bias_horizontal_m**2)
    assert pl.sigma_horizontal_m == pytest.approx(s_h, rel=0.15)
    assert pl.sigma_heading_deg == pytest.approx(g.gnss_bias_heading_deg, rel=0.15)


def _readings(c):
    return np.c_[c["swing"], np.full((len(c["t"]), 3), [20.0, 10.0, -100.0])]


def test_heading_link_against_the_spread_of_heading_only_fits(tiny_case):
    # Only the headings err, mostly white (0.06 deg per fix; the bias walk's 0.045 deg is common to the sweep):
    # the elevation error of each refit on a 25 deg slope, against the budget's heading link, which
    # propagates the common part through the fit (its azimuth, and the origin the arc moves with it) and
    # lets the white part average. The link that turned the DEM by each fix's whole stated 0.075 deg about
    # the vehicle origin over-predicted by about 1.3x here.
    c = tiny_case
    geo = replace(
        c["geo"],
        gnss_white_horizontal_m=0.0,
        gnss_bias_horizontal_m=0.0,
        gnss_white_vertical_m=0.0,
        gnss_bias_vertical_m=0.0,
        gnss_white_heading_deg=0.06,
        gnss_bias_heading_deg=0.045,
    )
    T = c["T"]
    dem = _plane_dem(T, c["crs"])
    X, Y = dem.grid.centers()
    ok = np.isfinite(dem.elevation)
    p = np.c_[X[ok], Y[ok], dem.elevation[ok]]
    grad = np.broadcast_to(-SLOPE * T[:2, 0], (len(p), 2))
    stated = simulate_fixes(c["truth"], c["geo"], 1.0, np.random.default_rng(0), Path("gnss.csv"))
    # The fit of the noise-free fixes is the reference: the 12 frames' readings, interpolated to the fixes,
    # miss the eased swing by up to 0.3 deg, which the fit of any draw holds too (the bench's e_0).
    exact = replace(stated, enh=c["truth"].enh, heading_deg=c["truth"].heading_deg)
    T0 = _fit(c, exact, c["swing"]).T_site_vehicle
    n, ms, pred = 160, [], []
    for i in range(n):  # one fit per draw
        fx = simulate_fixes(c["truth"], geo, 1.0, np.random.default_rng([12, i]), Path("gnss.csv"))
        fx = replace(fx, sigma_enh=stated.sigma_enh)  # the receiver states what it always does
        pl = _fit(c, fx, c["swing"])
        Tf = pl.T_site_vehicle
        w = rotvec((Tf[:3, :3] @ T0[:3, :3].T)[None])[0]
        ms.append(np.mean((100 * elevation_change(p, grad, w, T0[:3, 3], Tf[:3, 3] - T0[:3, 3])[0]) ** 2))
        if i < 3:  # the link hardly changes between draws (only the measured white part)
            b = placement_budget(c["rig"], _readings(c), c["t"], dem, pl, c["crs"], fx)
            pred.append(next(x.rms_cm for x in b.links if x.name == "GNSS placement, heading") ** 2)
    measured, predicted = math.sqrt(np.mean(ms)), math.sqrt(np.mean(pred))
    # One common heading error per draw dominates: the RMS of n draws is within 3 / sqrt(2 n) (19 % at
    # n = 160, 3 sigma) of its expectation; the bias walk's drift through the sweep adds up to ~5 %.
    tol = 3 / math.sqrt(2 * n)
    print(f"heading link: measured {measured:.4f} cm over {n} draws, budget {predicted:.4f} cm")
    assert 1 - tol < measured / predicted < 1.05 + tol, (measured, predicted)
    # The old link: the fixes' stated heading sigma whole, as a turn about the vehicle origin.
    s = math.radians(pl.sigma_parts["stated"]["heading_deg"])
    old = math.sqrt(np.mean((100 * elevation_change(p, grad, [0, 0, s], T0[:3, 3], np.zeros(3))[0]) ** 2))
    print(f"heading link as a turn of the stated sigma: {old:.4f} cm")
    assert measured / old < 1 - tol, (measured, old)


def test_the_budget_takes_the_fixes_the_fit_used(tiny_case):
    # Three headings off by 5 deg and back: the fit leaves them out (gnss_heading), and so must the budget,
    # whether it is given the file's fixes or those the fit kept.
    from inspect_cli.placement import fitted_fixes

    c = tiny_case
    fx = simulate_fixes(c["truth"], c["geo"], 1.0, np.random.default_rng(4), Path("gnss.csv"))
    i = int(np.searchsorted(fx.t_s, 30.0))
    spiky = replace(
        fx, heading_deg=fx.heading_deg + np.where(np.isin(np.arange(len(fx)), [i, i + 1, i + 2]), 5.0, 0)
    )
    pl = _fit(c, spiky, c["swing"])
    kept = fitted_fixes(spiky, c["t"])
    assert int(np.isnan(kept.heading_deg).sum()) == 3
    dem = _plane_dem(c["T"], c["crs"])
    a = placement_budget(c["rig"], _readings(c), c["t"], dem, pl, c["crs"], spiky)
    b = placement_budget(c["rig"], _readings(c), c["t"], dem, pl, c["crs"], kept)
    for x, y in zip(a.links, b.links, strict=True):
        assert x.rms_cm == pytest.approx(y.rms_cm, rel=1e-12, abs=1e-12, nan_ok=True), x.name


def test_a_tilted_machines_antenna_circles_the_axis_at_its_own_height():
    """1 Hz fixes of a machine rolled 2 deg: the antenna (3.1 m up the mast) circles the swing axis at its own
    height, 11 cm off the vehicle origin; the white part is measured about that centre (review: about the
    origin it read 1.63 cm for 1.00, and the stated sigma came out too small)."""
    from inspect_cli.placement import gnss_sigma_parts
    from inspect_cli.placement_model import Fixes, antenna, index

    rng = np.random.default_rng(11)
    n = 1200
    t = np.arange(n, dtype=float)  # 1 Hz
    psi = np.radians(60.0 * np.sin(2 * np.pi * t / 10.0))  # +-60 deg every 10 s
    theta = np.zeros(11)
    theta[:3] = (674_000.0, 6_580_000.0, 30.0)
    theta[index("roll")] = math.radians(2.0)
    theta[index("lever_x")], theta[index("lever_z")] = 1.84, 3.1
    f = Fixes(psi, np.zeros(n), np.tile([0.0141, 0.0141, 0.025], (n, 1)), np.full(n, np.nan), 1.0)
    p, _ = antenna(theta, f)
    enh = p + rng.normal(size=(n, 3)) * [0.01, 0.01, 0.02]
    fixes = GnssFixes(
        Path("gnss.csv"), t, enh, np.full(n, np.nan), ("rtk_fixed",) * n, f.sigma_enh, np.full(n, np.nan)
    )
    white = gnss_sigma_parts(fixes, f, theta)["white"]["horizontal_m"]
    assert abs(white / 0.01 - 1) < _mad_tol(n - 2, 2)
    # About the vehicle origin the arc's centripetal change would have entered: the test can tell.
    assert white_noise(fixes, theta[:2], p[:, 2])["horizontal_m"] > 0.01 * (1 + _mad_tol(n - 2, 2))


def test_a_duplicate_time_stamp_costs_one_window_not_the_component():
    rng = np.random.default_rng(2)
    t = np.arange(200) / 10.0
    t[100] = t[99]  # a library caller's duplicate stamp (gnss.csv refuses them)
    x = rng.normal(size=200) * 0.01
    with np.errstate(all="raise"):
        s = difference_sigma(t, x, 2)
    assert abs(s / 0.01 - 1) < _mad_tol(197, 2)


def _level_arc_fixes(rng, n: int = 600, rate_hz: float = 10.0):
    """``n`` fixes and headings of a level machine at ``rate_hz`` under a +-60 deg swing, white noise only
    (1 cm, 2 cm, 0.05 deg), as :class:`placement_model.Fixes` (stated sigmas to be set) with the solution."""
    from inspect_cli.placement_model import Fixes, antenna, index

    t = np.arange(n) / rate_hz
    psi = np.radians(60.0 * np.sin(2 * np.pi * t / 30.0))
    theta = np.zeros(11)
    theta[:3] = (674_000.0, 6_580_000.0, 30.0)
    theta[index("lever_x")], theta[index("lever_z")] = 1.84, 3.1
    f = Fixes(psi, np.zeros(n), np.ones((n, 3)), np.ones(n), 1.0)
    p, az = antenna(theta, f)
    enh = p + rng.normal(size=(n, 3)) * [0.01, 0.01, 0.02]
    heading = np.mod(az + 0.05 * rng.normal(size=n), 360.0)
    fixes = GnssFixes(Path("gnss.csv"), t, enh, heading, ("rtk_fixed",) * n, np.ones((n, 3)), np.ones(n))
    return fixes, f, theta


def _stating(fixes, f, stated):
    """The fixes and their model stating ``stated`` (horizontal, vertical m, heading deg) for every fix."""
    n = len(fixes)
    sig = np.tile([stated[0], stated[0], stated[1]], (n, 1))
    sh = np.full(n, stated[2])
    return replace(fixes, sigma_enh=sig, sigma_heading_deg=sh), replace(
        f, sigma_enh=sig, sigma_heading_deg=sh
    )


def test_the_slow_part_is_continuous_where_the_white_part_is_capped():
    # Review: at white = 0.9 stated the stated sigma was kept whole, a jump from 0.44 to 1 times it. Capped, the
    # slow part falls continuously with the white part, is left alone below the cap and stays at
    # sqrt(1 - 0.9^2) of the stated above it.
    from inspect_cli.gnss_white import WHITE_CAP, capped, slow_part

    s = 0.0141
    w = np.linspace(0.0, 1.5, 3001) * s
    slow = np.array([slow_part(s, x) for x in w])
    assert np.all(np.diff(slow) <= 1e-15)  # never larger for more white noise measured
    assert np.abs(np.diff(slow)).max() < 2.1 * (w[1] - w[0])  # slope at most 0.9 / 0.44
    below = w < WHITE_CAP * s
    assert slow[below] == pytest.approx(np.sqrt(s**2 - w[below] ** 2), rel=1e-12)
    assert slow[~below] == pytest.approx(s * math.sqrt(1 - WHITE_CAP**2), rel=1e-12)
    assert slow_part(s, float("nan")) == s and capped(s, float("nan"))
    eps = 1e-9
    assert slow_part(s, WHITE_CAP * s * (1 + eps)) == pytest.approx(slow_part(s, WHITE_CAP * s * (1 - eps)))


def test_the_placement_sigmas_are_continuous_across_the_cap(caplog):
    # The same fixes (their white noise measured once: the differences do not take the stated sigmas) stating
    # sigmas just above and just below white / 0.9: the placement's sigmas, slow part and formal part with its
    # weights, move by as little as the stated ones (before: 2.3x for the slow part, the weights switched).
    from inspect_cli.gnss_white import WHITE_CAP
    from inspect_cli.placement import gnss_sigma_parts

    fixes, f, theta = _level_arc_fixes(np.random.default_rng(21))
    keys = ("horizontal_m", "vertical_m", "heading_deg")
    white = gnss_sigma_parts(*_stating(fixes, f, (1.0, 1.0, 1.0)), theta)["white"]
    at = np.array([white[k] for k in keys]) / WHITE_CAP
    eps = 1e-6
    with caplog.at_level(logging.WARNING, logger="inspect_cli.placement"):
        lo = gnss_sigma_parts(*_stating(fixes, f, at * (1 - eps)), theta)  # white above the cap
        warned = [r.getMessage() for r in caplog.records]
        caplog.clear()
        hi = gnss_sigma_parts(*_stating(fixes, f, at * (1 + eps)), theta)
        assert not caplog.records
    assert len(warned) == 3 and all("capped at 0.9" in m for m in warned), warned
    for k in keys:
        assert lo[k] == pytest.approx(hi[k], rel=10 * eps), k
    # Well below the cap, as before: the slow part sqrt(stated^2 - white^2), and the formal part on top, at
    # the white noise (a mean of n fixes: about white / sqrt(n)). The heading's slow part goes through the
    # fit's answer (heading_link), of which the positions' arc takes a little: between 0.95 and 1 of it.
    far = gnss_sigma_parts(*_stating(fixes, f, 3 * at), theta)
    n = len(fixes)
    for k, a in zip(keys, at, strict=True):
        formal2 = far[k] ** 2 - ((3 * a) ** 2 - white[k] ** 2)
        if k == "heading_deg":
            assert -0.1 * (3 * a) ** 2 < formal2 < 2 * white[k] ** 2 / n, (k, formal2)
        else:
            assert 0.5 < formal2 / (white[k] ** 2 / n) < 2, k


CAD_MOUNT = MountPriors(0.02, 0.02, 0.02, 0.3, "assumed CAD", "assumed CAD")
"""The simulator's CAD mount sigmas (lever arm per axis, m; heading offset, deg)."""


def _fit_mount(c, fixes):
    logging.disable(logging.WARNING)
    try:
        return fit_placement(
            fixes, c["t"], c["swing"], 0.0, c["Tcg"], c["crs"], mount=CAD_MOUNT, swing_sigma_deg=2.0
        )
    finally:
        logging.disable(logging.NOTSET)


def _used_fixes(c, fx):
    """The fixes the fit uses and their ``placement_model.Fixes`` (swing readings at each fix, no offset)."""
    from inspect_cli.placement import fitted_fixes
    from inspect_cli.placement_model import Fixes

    use = fitted_fixes(fx, c["t"])
    f = Fixes(
        np.radians(np.interp(use.t_s, c["t"], c["swing"])),
        np.zeros(len(use)),
        use.sigma_enh,
        use.sigma_heading_deg,
        1.0,
    )
    return use, f


@pytest.fixture(scope="module")
def mount_fitted(tiny_case):
    """One draw of the tiny sweep's fixes fitted with the mount (CAD priors), and that fit linearised as it was
    solved (``answer``; ``four``: the fit of four's linearisation at the same solution) with its fixes."""
    from inspect_cli.placement_model import theta_of

    c = tiny_case
    fx = simulate_fixes(c["truth"], c["geo"], 1.0, np.random.default_rng(5), Path("gnss.csv"))
    pl = _fit_mount(c, fx)
    use, f = _used_fixes(c, fx)
    theta = theta_of(pl.T_site_vehicle, pl.mount["T_cabin_gnss"], 0.0)
    return {
        "fixes": fx,
        "placement": pl,
        "f": f,
        "answer": fit_answer(use, f, theta, c["t"], pl.mount),
        "four": fit_answer(use, f, theta, (), {}),
    }


def test_the_azimuth_sigma_is_the_budgets_heading_link_with_the_mount_fitted(tiny_case, mount_fitted):
    # Review: with the mount fitted survey.json's heading sigma (sqrt(formal^2 + slow^2)) was above the
    # budget's heading link (0.046 against 0.037 deg with the CAD priors on the standard smooth-slope, seed 0):
    # the fitted heading offset takes up a share of an error common to every heading. One figure now
    # (placement.heading_link), and the share is the fit's: noise-free fixes with every heading 0.05 deg off,
    # refitted, turn the azimuth by what the link's linear answer says.
    from inspect_cli.placement import heading_link
    from inspect_cli.placement_model import theta_of

    c = tiny_case
    fit = functools.partial(_fit_mount, c)
    fx, pl = mount_fitted["fixes"], mount_fitted["placement"]
    assert pl.mount["fitted"] == ["lever_x", "lever_y", "heading_offset"]
    dem = _plane_dem(c["T"], c["crs"])
    b = placement_budget(c["rig"], _readings(c), c["t"], dem, pl, c["crs"], fx)
    link = next(x for x in b.links if x.name == "GNSS placement, heading")
    assert link.sigma == pytest.approx(pl.sigma_heading_deg, rel=1e-9)
    # The answer to a common heading error, linear, against a refit of exact fixes with one.
    exact = replace(fx, enh=c["truth"].enh, heading_deg=c["truth"].heading_deg)
    p0 = fit(exact)
    off = 0.05
    p1 = fit(replace(exact, heading_deg=np.mod(exact.heading_deg + off, 360.0)))
    turn = math.degrees(math.atan2(p1.T_site_vehicle[1, 0], p1.T_site_vehicle[0, 0]))
    turn -= math.degrees(math.atan2(p0.T_site_vehicle[1, 0], p0.T_site_vehicle[0, 0]))
    use, f = _used_fixes(c, exact)
    theta = theta_of(p0.T_site_vehicle, p0.mount["T_cabin_gnss"], 0.0)
    C = heading_link(fit_answer(use, f, theta, c["t"], p0.mount), f, off, float("nan"))  # all common
    print(
        f"azimuth per common heading error: refit {turn / off:.3f}, the link {math.sqrt(C[3, 3]) / math.radians(off):.3f}"
    )
    assert abs(turn) == pytest.approx(math.degrees(math.sqrt(C[3, 3])), rel=0.05)
    assert abs(turn) < 0.9 * off  # the heading offset's share: a 1:1 figure over-stated the azimuth's sigma


def test_the_mount_fits_common_heading_error_is_the_headings_slow_part(mount_fitted):
    # Review: the mount fit once took the headings' stated sigma whole as their error common to the sweep; it
    # takes what of it does not average (gnss_white.slow_part of the white part from their differences), the
    # figure the azimuth's sigma and the budget's heading link take, and keeps it in Placement.mount for the
    # budget's linearisation (placement_mount.fit_answer).
    from inspect_cli.gnss_white import slow_part

    pl = mount_fitted["placement"]
    stated, white = pl.sigma_parts["stated"]["heading_deg"], pl.sigma_parts["white"]["heading_deg"]
    assert math.isfinite(white) and 0 < white < stated  # 10 Hz headings: measured, below the cap
    assert pl.mount["heading_common_deg"] == pytest.approx(slow_part(stated, white), rel=1e-12)


def _each_alone(col: np.ndarray, f) -> np.ndarray:
    """``(rows, H)``: column ``i`` is ``col`` on heading row ``i``, zero elsewhere (the dense form of
    :meth:`placement_mount.FitAnswer.each_heading`'s diagonal block)."""
    n3 = 3 * len(f.sigma_enh)
    h = len(col) - n3
    out = np.zeros((len(col), h))
    out[n3 + np.arange(h), np.arange(h)] = col[n3:]
    return out


@pytest.mark.parametrize("fit", ["four", "answer"])
def test_each_heading_is_the_fits_answer_to_each_heading_alone(mount_fitted, fit):
    # each_heading is through_fixes of a diagonal block without forming it (20 Hz over 5 min would be 3.7 GB):
    # for the fit of four the rows' answer times the column, for the mount fit through its whitening's
    # low-rank part too (the headings' common error). Dense on the tiny sweep's 600 headings.
    a, f = mount_fitted[fit], mount_fitted["f"]
    assert (a.noise is None) == (fit == "four")
    col = np.random.default_rng(3).normal(size=a.J.shape[0])
    dense = a.through_fixes(_each_alone(col, f), f)
    each = a.each_heading(col, f)
    assert each.shape == dense.shape
    np.testing.assert_allclose(each, dense, rtol=1e-9, atol=1e-12 * np.abs(dense).max())


@pytest.mark.parametrize("fit", ["four", "answer"])
def test_the_heading_links_white_term_is_the_spread_of_white_heading_errors(mount_fitted, fit):
    # heading_link's white term against the fit's answer to independent white heading errors, drawn: P seeded
    # draws of each heading off by N(0, white^2), through the dense rows. Its white term is 0.2 % of the
    # link's azimuth variance on the tiny sweep's 600 headings (the common part dominates), too little to see in
    # the whole, so it is taken apart: the link less its common term (the link with nothing white taken out is the common term at the stated sigma).
    from inspect_cli.gnss_white import slow_part
    from inspect_cli.placement import heading_link
    from inspect_cli.placement_model import index

    a, f = mount_fitted[fit], mount_fitted["f"]
    parts = mount_fitted["placement"].sigma_parts
    stated, white = parts["stated"]["heading_deg"], parts["white"]["heading_deg"]
    link = heading_link(a, f, stated, white)
    common = heading_link(a, f, stated, float("nan")) * (slow_part(stated, white) / stated) ** 2
    white_term = (link - common)[3, 3]
    j = a.J[:, index("heading_offset")]  # a heading's error in rad, as the link takes it
    n3 = 3 * len(f.sigma_enh)
    rng = np.random.default_rng([19, 3])
    draws, ms = 2000, 0.0
    for _ in range(draws // 500):
        cols = np.zeros((len(j), 500))
        cols[n3:] = j[n3:, None] * rng.normal(scale=math.radians(white), size=(len(j) - n3, 500))
        ms += float(np.sum(a.through_fixes(cols, f)[3] ** 2))
    measured = ms / draws
    # The mean square of P zero-mean normal draws: relative sd sqrt(2 / P), 4 sd allowed (13 % at 2000).
    tol = 4 * math.sqrt(2 / draws)
    share = white_term / link[3, 3]
    print(f"heading link's white term ({fit}): {white_term:.3e} rad^2 ({share:.1%}), drawn {measured:.3e}")
    assert abs(measured / white_term - 1) < tol, (measured, white_term)
