"""The antenna mount fitted with the GNSS placement (issue 19): lever arm x, y and heading offset from the swing
sweep with the rig's sigmas as priors (placement_mount.py), on synthetic fixes as tests/test_placement_budget.py
draws them (the simulator's RTK noise and bias walk, no site rendered)."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from inspect_cli.geometry import rotvec
from inspect_cli.georef import T_site_vehicle_from, load_crs
from inspect_cli.io.gnss import GnssFixes
from inspect_cli.placement import fit_placement
from inspect_cli.placement_model import elevation_change
from inspect_cli.placement_mount import MountPriors, mount_priors
from inspect_cli.rig import Transform
from inspect_cli.simulate import rigs
from inspect_cli.simulate.config import config_for, georef_for, sweep_swing_deg
from inspect_cli.simulate.gnss import antenna_truth, fix_times_s, simulate_fixes
from inspect_cli.site_frame import similarity

ORIGIN = (674_000.0, 6_580_000.0, 30.0, 37.0)
SLOPE = math.tan(math.radians(25.0))
LEVER_M, HEADING_DEG, SWING_DEG = 0.02, 0.3, 2.0
"""The simulator's CAD error of the mount (per axis; the baseline's turn) and its swing encoder's noise."""
CAD = MountPriors(LEVER_M, LEVER_M, LEVER_M, HEADING_DEG, "assumed CAD", "assumed CAD")


def _case(arc_deg: float = 60.0, frames: int = 12, vertical_m: float | None = None):
    cfg = config_for("smooth-slope", "tiny", 0)
    cfg = replace(cfg, swing_range_deg=(-arc_deg / 2, arc_deg / 2), frames=frames)
    geo = georef_for("EPSG:3006", ORIGIN)
    if vertical_m is not None:
        geo = replace(geo, gnss_white_vertical_m=vertical_m, gnss_bias_vertical_m=vertical_m)
    T = T_site_vehicle_from(*geo.site_origin)
    t = np.linspace(0, cfg.sweep_duration_s, frames)
    # The ROI of test_placement_budget: a 25 deg slope falling away from the machine, x 3..9 m, y -3..3 m.
    X, Y = np.meshgrid(np.arange(3.05, 9, 0.1), np.arange(-2.95, 3, 0.1))
    pv = np.c_[X.ravel(), Y.ravel(), -SLOPE * X.ravel()]
    return {
        "cfg": cfg,
        "geo": geo,
        "crs": load_crs(geo.crs, "EPSG:3006"),
        "T": T,
        "t": t,
        "swing": sweep_swing_deg(cfg, t),
        "p": pv @ T[:3, :3].T + T[:3, 3],
        "grad": np.broadcast_to(-SLOPE * T[:2, 0], (len(pv), 2)),
    }


def _draw(c, rng, lever_z_m: float = 0.0):
    """One as-built mount (the simulator's CAD error; its height off by ``lever_z_m`` sigma), its fixes and the
    frames' swing readings with the encoder's noise."""
    Tcg = rigs.true_T_cabin_gnss(LEVER_M, HEADING_DEG, rng)
    Tcg[2, 3] = rigs.nominal_T_cabin_gnss()[2, 3] + lever_z_m * rng.normal()
    truth = antenna_truth(c["cfg"], fix_times_s(c["cfg"], c["geo"]), similarity(c["T"], 1.0), Tcg)
    fx = simulate_fixes(truth, c["geo"], 1.0, rng, Path("gnss.csv"))
    return Tcg, fx


def _fit(c, fx, readings, mount, swing_sigma_deg=SWING_DEG):
    logging.disable(logging.WARNING)  # "level assumed", once per fit
    try:
        return fit_placement(
            fx,
            c["t"],
            readings,
            0.0,
            rigs.nominal_T_cabin_gnss(),
            c["crs"],
            mount=mount,
            swing_sigma_deg=swing_sigma_deg,
        )
    finally:
        logging.disable(logging.NOTSET)


def _elevation_ms(c, pl, turn_deg: float) -> float:
    """Mean square (cm^2) over the ROI of the elevation error the placement's error causes. The survey turns
    with the readings' mean error (placement.py's module docstring), so the truth is turned by it too."""
    Tf, T = pl.T_site_vehicle, c["T"]
    w = rotvec((Tf[:3, :3] @ T[:3, :3].T)[None])[0]
    w[2] += math.radians(turn_deg)
    dz = 100 * elevation_change(c["p"], c["grad"], w, T[:3, 3], Tf[:3, 3] - T[:3, 3])[0]
    return float(np.mean(dz**2))


def _mount_error(pl, Tcg) -> np.ndarray:
    m = pl.mount
    h = math.degrees(math.atan2(Tcg[1, 0], Tcg[0, 0]))
    return np.array(
        [
            m["lever_x_m"]["fitted"] - Tcg[0, 3],
            m["lever_y_m"]["fitted"] - Tcg[1, 3],
            m["heading_offset_deg"]["fitted"] - h,
        ]
    )


def _horizontal_ms(c, pl) -> float:
    """Square of the placement's horizontal error, cm^2."""
    return float(np.sum((100 * (pl.T_site_vehicle[:2, 3] - c["T"][:2, 3])) ** 2))


def _held_and_fitted(c, n: int, seed: int, noisy: bool = True):
    """Per draw: the mean square elevation error (cm^2) with the mount held and fitted, the same for the
    horizontal position, the fitted mount's error and the last fitted placement."""
    rng = np.random.default_rng(seed)
    held, fitted, err, hor = [], [], [], []
    for _ in range(n):  # one draw per iteration: the draws are what is measured
        Tcg, fx = _draw(c, rng)
        e = rng.normal(0, SWING_DEG, len(c["t"])) if noisy else np.zeros(len(c["t"]))
        r = c["swing"] + e
        p0 = _fit(c, fx, r, None)
        held.append(_elevation_ms(c, p0, e.mean()))
        pl = _fit(c, fx, r, CAD)
        fitted.append(_elevation_ms(c, pl, e.mean()))
        err.append(_mount_error(pl, Tcg))
        hor.append((_horizontal_ms(c, p0), _horizontal_ms(c, pl)))
    h = np.array(hor)
    return np.array(held), np.array(fitted), np.array(err), pl, h[:, 0], h[:, 1]


def test_a_true_rig_keeps_the_fit_of_four():
    c = _case()
    rng = np.random.default_rng(2)
    _, fx = _draw(c, rng)
    r = c["swing"] + rng.normal(0, SWING_DEG, len(c["t"]))
    truth = mount_priors(rigs.with_gnss(rigs.nominal_rig(), rigs.nominal_T_cabin_gnss(), "truth"))
    assert (truth.lever_x_m, truth.heading_offset_deg, truth.lever_source) == (0.0, 0.0, "truth")
    old, new = _fit(c, fx, r, None), _fit(c, fx, r, truth)
    np.testing.assert_array_equal(new.T_site_vehicle, old.T_site_vehicle)
    assert (new.sigma_horizontal_m, new.sigma_vertical_m, new.sigma_heading_deg) == (
        old.sigma_horizontal_m,
        old.sigma_vertical_m,
        old.sigma_heading_deg,
    )
    assert old.mount == {} and "mount" not in old.summary()
    assert new.mount["fitted"] == [] and new.mount["lever_x_m"]["sigma"] == 0.0
    s = json.loads(json.dumps(new.summary()))
    assert s["mount"]["heading_offset_deg"]["fitted"] == pytest.approx(90.0)
    # Without headings nothing tells the arc's phase from the azimuth: the CAD mount is held, and said.
    nh = replace(fx, heading_deg=np.full(len(fx.t_s), np.nan), sigma_heading_deg=np.full(len(fx.t_s), np.nan))
    held = _fit(c, nh, r, CAD)
    np.testing.assert_array_equal(held.T_site_vehicle, _fit(c, nh, r, None).T_site_vehicle)
    assert held.mount["fitted"] == [] and held.mount["lever_x_m"]["sigma"] == LEVER_M


def test_mount_priors_from_the_rig():
    rig = rigs.with_gnss(rigs.nominal_rig(), rigs.nominal_T_cabin_gnss(), "nominal")
    assert mount_priors(rig) == CAD
    C = np.diag(np.r_[np.radians([0.3, 0.3, 0.07]), 0.02, 0.02, 0.01] ** 2)
    T = rigs.nominal_T_cabin_gnss()
    cal = rig.with_transform(Transform("T_cabin_gnss", T, covariance=C, source="drive+tape"))
    m = mount_priors(cal)
    assert (m.lever_x_m, m.lever_z_m, m.heading_offset_deg) == pytest.approx((0.02, 0.01, 0.07))
    assert (m.lever_source, m.heading_source) == ("calibrated (tape)", "calibrated (drive)")


@pytest.fixture(scope="module")
def sweep_draws():
    """40 draws on the tiny sweep (60 deg over 60 s, 12 frames, the encoder's 2 deg per reading). The
    vertical GNSS noise is made small (3 mm), so that the elevation error shows what the mount changes (the
    vertical is the same either way: the antenna height is not fitted)."""
    c = _case(vertical_m=0.003)
    return c, _held_and_fitted(c, 40, 1)


@pytest.mark.slow
def test_the_fitted_mount_places_better_than_the_held_one(sweep_draws):
    # Paired over the same draws: the fit's mean square error against the held mount's, elevation over the
    # ROI and horizontal position; each difference of the means against 3 standard errors of the paired
    # differences.
    c, (held, fitted, _, _, h_held, h_fit) = sweep_draws
    n = len(held)
    print(
        f"over {n} draws: elevation RMS held {math.sqrt(held.mean()):.3f} cm, fitted {math.sqrt(fitted.mean()):.3f};"
        f" horizontal held {math.sqrt(h_held.mean()):.3f} cm, fitted {math.sqrt(h_fit.mean()):.3f}"
    )
    for d in (held - fitted, h_held - h_fit):
        assert d.mean() > 3 * d.std(ddof=1) / math.sqrt(n), (
            held.mean(),
            fitted.mean(),
            h_held.mean(),
            h_fit.mean(),
        )


@pytest.mark.slow
def test_the_posterior_sigma_is_the_spread_of_the_fitted_mount(sweep_draws):
    # The fitted mount's error over the draws against the posterior sigma the fit states: the RMS of n
    # draws is within 3 / sqrt(2 n) (34 % at n = 40) of its expectation. The fixes' model leaves out the
    # headings' own bias walk and the swing's interpolation between frames: up to 15 % more is allowed.
    _, (_, _, err, pl, _, _) = sweep_draws
    n = len(err)
    tol = 3 / math.sqrt(2 * n)
    m = pl.mount
    post = np.array([m["lever_x_m"]["sigma"], m["lever_y_m"]["sigma"], m["heading_offset_deg"]["sigma"]])
    spread = np.sqrt(np.mean(err**2, axis=0))
    print("posterior", post, "spread", spread)
    assert np.all(spread / post > 1 - tol) and np.all(spread / post < 1.15 + tol), (spread, post)
    # The arc determines the lever arm well below its 2 cm prior; the heading offset much less (its
    # prior is what pins the lever arm's tangential part).
    assert post[0] < 0.5 * LEVER_M and post[1] < 0.6 * LEVER_M and post[2] > 0.8 * HEADING_DEG


def test_a_short_arc_leaves_the_mount_at_its_prior():
    # 3 deg of swing: the arc's curvature is 0.6 mm; its length (9.6 cm) is what the fixes' slow drift
    # covers. The mount stays at its prior, and the placement is not worse than with the mount held
    # (paired, within 3 standard errors).
    c = _case(arc_deg=3.0)
    held, fitted, _, pl, _, _ = _held_and_fitted(c, 20, 12)
    m = pl.mount
    for key, prior in (("lever_x_m", LEVER_M), ("lever_y_m", LEVER_M), ("heading_offset_deg", HEADING_DEG)):
        assert m[key]["prior_sigma"] == pytest.approx(prior)
        assert m[key]["sigma"] > 0.9 * prior, (key, m[key])
    d = fitted - held
    assert d.mean() < 3 * d.std(ddof=1) / math.sqrt(len(d)), (held.mean(), fitted.mean())


@pytest.mark.slow
def test_budget_of_a_fitted_mount_against_the_spread_of_the_fits():
    # The budget's placement links (GNSS, lever arm, heading offset) for a placement that fitted the mount,
    # against the pooled elevation error of n fits with drawn mounts. The vertical GNSS noise is made small
    # (3 mm) and the antenna height taped (1 mm), so that the horizontal and azimuth part, what the mount
    # fit changes, carries most of the error; readings exact (the swing link is left out), the fit still
    # correcting them at the rig's 2 deg.
    from inspect_cli.io.dem import Dem, Grid
    from inspect_cli.survey.placement_budget import placement_budget

    c = _case(vertical_m=0.003)
    T = c["T"]
    rig = rigs.with_gnss(rigs.nominal_rig(), rigs.nominal_T_cabin_gnss(), "nominal")
    C = np.diag(np.r_[np.radians([0.3, 0.3, HEADING_DEG]), LEVER_M, LEVER_M, 0.001] ** 2)
    rig = rig.with_transform(
        Transform("T_cabin_gnss", rigs.nominal_T_cabin_gnss(), covariance=C, source="tape")
    )
    mount = mount_priors(rig)
    E0, N0, H0 = T[:3, 3]
    g = Grid.covering(E0 - 10, E0 + 10, N0 - 10, N0 + 10, 0.1)
    X, Y = g.centers()
    v = np.stack([X - E0, Y - N0, np.zeros_like(X)], -1) @ T[:3, :3]
    inside = (v[..., 0] > 3) & (v[..., 0] < 9) & (np.abs(v[..., 1]) < 3)
    dem = Dem(g, {"elevation": np.where(inside, H0 - SLOPE * v[..., 0], np.nan)}, c["crs"].text)
    ok = np.isfinite(dem.elevation)
    c["p"] = np.c_[X[ok], Y[ok], dem.elevation[ok]]
    c["grad"] = np.broadcast_to(-SLOPE * T[:2, 0], (len(c["p"]), 2))
    readings = np.c_[c["swing"], np.full((len(c["t"]), 3), [20.0, 10.0, -100.0])]
    rng = np.random.default_rng(13)
    n, ms, pred = 30, [], []
    for i in range(n):  # one fit per draw
        Tcg, fx = _draw(c, rng, lever_z_m=0.001)
        pl = _fit(c, fx, c["swing"], mount)
        ms.append(_elevation_ms(c, pl, 0.0))
        if i < 3:  # the budget hardly changes between draws
            b = placement_budget(rig, readings, c["t"], dem, pl, c["crs"], fx)
            ln, first = {x.name: x for x in b.links}, pl
            parts = [x for x in b.links if x.name.startswith(("GNSS placement", "antenna"))]
            pred.append(sum(x.rms_cm**2 for x in parts))
    measured, predicted = math.sqrt(np.mean(ms)), math.sqrt(np.mean(pred))
    print(f"fitted mount: measured {measured:.3f} cm over {n} draws, budget {predicted:.3f} cm")
    assert ln["antenna lever arm"].source == "fitted (sweep); height calibrated (tape)"
    assert ln["antenna heading offset"].source == "fitted (sweep); prior assumed CAD"
    assert ln["antenna heading offset"].sigma == pytest.approx(first.mount["heading_offset_deg"]["sigma"])
    # The pooled RMS of n draws is within 3 / sqrt(2 n) of its expectation (39 % at n = 30). As in
    # test_placement_budget's GNSS part, the simulator's bias walk keeps growing through the sweep beyond the
    # fixes' stated bias: the budget is expected up to ~10 % below the measured spread.
    tol = 3 / math.sqrt(2 * n)
    assert 1 - tol < measured / predicted < 1.10 + tol, (measured, predicted)


def _still_fixes(n: int = 40) -> GnssFixes:
    """``n`` fixes at 1 Hz, their stated sigmas a little different from fix to fix (only the sigmas and the times
    enter :func:`placement_mount.fix_noise`)."""
    u = 1 + 0.1 * np.sin(np.arange(n))
    return GnssFixes(
        Path("gnss.csv"),
        np.arange(n, dtype=float),
        np.zeros((n, 3)),
        np.zeros(n),
        ("rtk_fixed",) * n,
        np.c_[0.0141 * u, 0.0141 * u, 0.025 * u],
        0.0707 * u,
    )


def _covariance(noise, axis: int) -> np.ndarray:
    """The covariance of one axis (0 horizontal, 1 height, 2 headings) that ``noise`` whitens: ``(W' W)^-1``
    with ``W = (I + U diag(g) U') D^-1/2`` (:class:`placement_mount.FixNoise`)."""
    d, U, g = noise.inv_sqrt_white[axis], noise.U[axis], noise.g[axis]
    W = (np.eye(len(d)) + (U * g) @ U.T) * d
    return np.linalg.inv(W.T @ W)


def test_the_fixes_random_walk_is_continuous_at_the_cap_and_whole_when_unknown():
    # Review: the mount fit's fixes carry a random walk of what of the stated sigma does not average,
    # 1 - min(r, 0.9)^2 of its variance for a white ratio r (as gnss_white caps the white part): continuous at the
    # cap (the old rule dropped the walk there, a jump from 0.44 of the stated to none). Unknown (NaN) takes
    # nothing out, as placement.gnss_sigma_parts does: white at the stated sigma and the walk whole (the code
    # once took r = 1, 0.44 of the walk, where its docstring said "all white"); the record keeps it unknown, so
    # that fit_answer rebuilds the same model from Placement.mount.
    from inspect_cli.gnss_white import WHITE_CAP
    from inspect_cli.placement_mount import GNSS_BIAS_PERIOD_S, fix_noise

    fx = _still_fixes()
    s_i = np.median(fx.sigma_enh[:, :2], axis=1)

    def parts(r):
        noise = fix_noise(fx, {"horizontal_m": r, "vertical_m": 0.5})
        C = _covariance(noise, 0)
        white = np.diag(s_i**2 * (1.0 if math.isnan(r) else r**2))
        again = _covariance(fix_noise(fx, noise.white_ratio), 0)  # as fit_answer rebuilds it
        np.testing.assert_allclose(again, C, rtol=1e-9, atol=1e-12 * np.abs(C).max())
        return C - white, noise.white_ratio["horizontal_m"]

    unit = parts(0.6)[0] / (1 - 0.6**2)  # the walk at the stated sigma whole
    scale = np.abs(unit).max()
    for r in (0.3, WHITE_CAP * (1 - 1e-9), WHITE_CAP * (1 + 1e-9), 1.3):
        walk, kept = parts(r)
        assert kept == r
        np.testing.assert_allclose(walk, (1 - min(r, WHITE_CAP) ** 2) * unit, rtol=1e-6, atol=1e-9 * scale)
    walk, kept = parts(float("nan"))
    assert math.isnan(kept)
    np.testing.assert_allclose(walk, unit, rtol=1e-6, atol=1e-9 * scale)
    # The walk reaches the stated sigma over the period: at the last fix s^2 (t - t_0) / period, less the
    # Karhunen-Loeve terms left out (under 1 % of the variance).
    s = float(np.median(s_i))
    assert unit[-1, -1] == pytest.approx(s**2 * (fx.t_s[-1] - fx.t_s[0]) / GNSS_BIAS_PERIOD_S, rel=0.02)


def test_the_headings_common_error_is_the_one_given():
    # The headings: white at their scatter (the ratio, at least 0.3) and one error common to the sweep at
    # heading_common_deg (placement.py passes the headings' slow part); None takes their median stated sigma.
    from inspect_cli.placement_mount import fix_noise

    fx = _still_fixes()
    s_h = fx.sigma_heading_deg
    for common, ratio in ((0.03, 0.7), (None, 0.7), (0.03, 0.1)):
        noise = fix_noise(
            fx, {"horizontal_m": 0.5, "vertical_m": 0.5, "heading_deg": ratio}, heading_common_deg=common
        )
        c = float(np.median(s_h)) if common is None else common
        want = np.diag((max(ratio, 0.3) * s_h) ** 2) + c**2
        np.testing.assert_allclose(_covariance(noise, 2), want, rtol=1e-9)
