"""tests/benchmarks/bench_budget.py's draw -> refit -> error path on a synthetic sweep (no site, no survey).

A flat surface surveyed exactly: the only elevation error is the placement's height, so a draw of a
vertical RTK bias (no white noise, no random walk: one offset per sweep) or of the antenna's height must
come back 1:1. The RMS over K draws of a normal error is sigma * sqrt(chi2_K / K): its relative spread is
about 1 / sqrt(2K), and the tolerance is four of those.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent / "benchmarks"))

import bench_budget as bb  # noqa: E402

from inspect_cli.geometry import make_T, rot_z  # noqa: E402
from inspect_cli.georef import load_crs  # noqa: E402
from inspect_cli.io.dem import Grid  # noqa: E402
from inspect_cli.simulate.config import config_for, georef_for, sweep_swing_deg  # noqa: E402
from inspect_cli.simulate.gnss import antenna_truth, fix_times_s  # noqa: E402
from inspect_cli.site_frame import similarity  # noqa: E402
from inspect_cli.survey.gridding import grid_points  # noqa: E402

K = 60
TOL = 4.0 / math.sqrt(2 * K)


def _site(geo_changes: dict, rate_hz: float = 2.0) -> bb.McSite:
    cfg = config_for("smooth-slope", "tiny", 0)
    # 2 fixes a second by default (not 10): five times cheaper fits, where nothing averages white noise.
    geo = replace(georef_for("EPSG:3006", bb.ORIGIN, None, 1.0, rate_hz), **geo_changes)
    crs = load_crs("EPSG:3006", "test")
    T = make_T(rot_z(math.radians(53.0)), [674000.0, 6580000.0, 30.0])
    T_gnss = make_T(rot_z(math.pi / 2), [-1.6, -0.9, 3.1])
    truth = antenna_truth(cfg, fix_times_s(cfg, geo), similarity(T, 1.0), T_gnss)
    t_s = np.linspace(0.0, cfg.sweep_duration_s, 12)
    g = Grid(673996.0, 6580001.0, 0.1, 40, 40)
    # A flat surface surveyed exactly: a 4 cm lattice of points at 30 m, gridded by the survey's gridder.
    xs = np.arange(g.x0_m + 0.02, g.x0_m + g.nx * g.cell_m, 0.04)
    ys = np.arange(g.y0_m + 0.02, g.y0_m + g.ny * g.cell_m, 0.04)
    X, Y = np.meshgrid(xs, ys)
    cloud = np.c_[X.ravel(), Y.ravel(), np.full(X.size, 30.0)]
    sigma = np.full(len(cloud), 0.005)
    dem = grid_points(cloud, sigma, g)
    ok = np.isfinite(dem.elevation)
    site = bb.McSite(
        truth, geo, crs, t_s, sweep_swing_deg(cfg, t_s), 0.0, None, T, T_gnss, SimpleNamespace(gnss={}), dem, T,
        ok, np.full(int(ok.sum()), 30.0), cloud, sigma,
    )  # fmt: skip
    return replace(site, response=bb.regrid_response(site))


def test_vertical_bias_and_antenna_height_come_back_one_to_one():
    # No white noise; the random walk starts at its full std and does not move within the sweep.
    site = _site({"gnss_white_vertical_m": 0.0, "gnss_bias_period_s": 1e12, "gnss_bias_start_s": 1e12})
    p0, e0 = bb.reference_fit(site)
    assert np.nanmax(np.abs(e0)) < 1e-3  # exact fixes, exact readings: the survey placed exactly (cm)
    # A flat surface answers no horizontal motion, and the linear response is the regridding's.
    assert np.abs(site.response).max() < 1e-6
    assert np.allclose(bb.elevation_error_cm(site, p0.T_site_vehicle, exact=True), e0, atol=1e-4)
    r = bb.run_draws(site, bb.Sources("vertical bias", ("vertical",), ("bias",)), K, reference=(p0, e0))
    sigma_cm = 100 * site.geo.gnss_bias_vertical_m
    assert abs(r.rms_cm() / sigma_cm - 1) < TOL
    # The error is the height offset, the same on every cell of a flat surface.
    assert np.allclose(np.sqrt(r.ms_drawn_cm2), np.abs(r.mean_drawn_cm), rtol=1e-6)
    lo, hi = r.interval_cm()
    assert lo < r.rms_cm() < hi
    m = bb.run_draws(
        site, bb.Sources("antenna height", lever_sigma_m=(0.0, 0.0, 0.02)), K, reference=(p0, e0)
    )
    assert abs(m.rms_cm() / 2.0 - 1) < TOL
    # Paired with the GNSS noise on: against the fit of the same fixes with the true mount, the same 1:1.
    pm = bb.run_draws(
        site,
        bb.Sources("antenna height", bb.GNSS_PARTS, lever_sigma_m=(0.0, 0.0, 0.02), paired=True),
        K,
        reference=(p0, e0),
    )
    np.testing.assert_allclose(np.sqrt(pm.ms_drawn_cm2), np.sqrt(m.ms_drawn_cm2), rtol=1e-6)


def test_the_refit_measures_the_white_noise_under_the_bias():
    # 10 fixes a second over the 60 s sweep: ~600 fixes. The library's white part (gnss_white: the median
    # absolute divided difference, orders 2 and 3) of n independent windows has a relative spread of about
    # 1.166 / sqrt(n); the ~600 overlapping windows count as 600 / (order + 1), and four spreads are the tolerance.
    site = _site({}, rate_hz=10.0)
    f = bb.draw_fixes(site, bb.Sources("all", bb.GNSS_PARTS), np.random.default_rng(3))
    p = bb.refit(site, f, site.T_cabin_gnss_true)
    w = np.array([p.sigma_parts["white"][k] for k in ("horizontal_m", "vertical_m", "heading_deg")])
    g = site.geo
    want = np.r_[g.gnss_white_horizontal_m, g.gnss_white_vertical_m, g.gnss_white_heading_deg]
    tol = 4 * 1.166 * np.sqrt(np.r_[3, 3, 4] / p.fixes_used)
    assert np.all(np.abs(w / want - 1) < tol), (w, want, tol)
