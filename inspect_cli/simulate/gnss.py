"""The cabin's dual-antenna RTK receiver: survey/gnss.csv of a georeferenced simulated site.

Each fix is the primary antenna's phase centre at the cabin's true swing angle at that instant,
``p_site = M_site_vehicle @ (Rz(swing_true) @ T_cabin_gnss.t)`` with the true placement and the true
antenna mount (the model of inspect_cli/placement.py), and the heading is the grid azimuth of the
baseline (``T_cabin_gnss``'s x axis). Noise, per component (easting, northing, height, heading):
white noise plus a bias that is a random walk, ``b_k = b_{k-1} + N(0, std^2 dt / period)``, started
from ``N(0, std^2 start / period)`` because the receiver has been running before the sweep. The stated
sigma of every fix is ``sqrt(white^2 + std^2)``: what a receiver reports, its bias included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import rot_z
from ..io.gnss import GnssFixes
from ..io.tables import write_table
from ..site_frame import apply
from .config import GeorefConfig, SimConfig, sweep_swing_deg

TRUTH_COLUMNS = ("timestamp_s", "swing_deg", "easting", "northing", "height", "heading_deg")
"""truth/gnss.csv: the noise-free fixes and the true swing angle at each."""


@dataclass(frozen=True)
class GnssTruth:
    """The noise-free fixes: what the receiver would report without error."""

    t_s: np.ndarray
    """(N,) fix times on the survey's clock, s."""
    swing_deg: np.ndarray
    """(N,) true swing angle at each fix, deg."""
    enh: np.ndarray
    """(N, 3) primary antenna's phase centre, site units."""
    heading_deg: np.ndarray
    """(N,) grid azimuth of the baseline, deg in [0, 360)."""


def fix_times_s(cfg: SimConfig, geo: GeorefConfig) -> np.ndarray:
    """Fix times at ``gnss_rate_hz`` from ``gnss_margin_s`` before the first frame to as long after the last."""
    t0, t1 = -geo.gnss_margin_s, cfg.sweep_duration_s + geo.gnss_margin_s
    n = int(math.floor((t1 - t0) * geo.gnss_rate_hz + 1e-9)) + 1
    return t0 + np.arange(n) / geo.gnss_rate_hz


def antenna_truth(
    cfg: SimConfig, t_s: np.ndarray, M_site_vehicle: np.ndarray, T_cabin_gnss: np.ndarray
) -> GnssTruth:
    """The true antenna positions and baseline azimuths at ``t_s`` (site units; ``M`` the similarity)."""
    swing = sweep_swing_deg(cfg, t_s)
    R_vc = rot_z(np.radians(swing))  # (N, 3, 3) cabin in vehicle
    p_v = np.einsum("nij,j->ni", R_vc, T_cabin_gnss[:3, 3])
    d_v = np.einsum("nij,j->ni", R_vc, T_cabin_gnss[:3, 0])
    d = d_v @ M_site_vehicle[:3, :3].T  # a direction: the scale does not turn it
    heading = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0)
    return GnssTruth(t_s, swing, apply(M_site_vehicle, p_v), heading)


def random_walk(n: int, dt_s: float, std: float, period_s: float, start_s: float, rng) -> np.ndarray:
    """``n`` samples, ``dt_s`` apart, of a random walk whose std grows as ``std * sqrt(t / period_s)``,
    ``start_s`` into the walk at the first sample."""
    b0 = rng.normal() * std * math.sqrt(start_s / period_s)
    steps = rng.normal(size=n) * std * math.sqrt(dt_s / period_s)
    steps[0] = 0.0
    return b0 + np.cumsum(steps)


def stated_sigmas(geo: GeorefConfig) -> tuple[float, float, float]:
    """1-sigma each fix states: horizontal and vertical (m) and heading (deg), white and bias combined."""
    return (
        math.hypot(geo.gnss_white_horizontal_m, geo.gnss_bias_horizontal_m),
        math.hypot(geo.gnss_white_vertical_m, geo.gnss_bias_vertical_m),
        math.hypot(geo.gnss_white_heading_deg, geo.gnss_bias_heading_deg),
    )


def simulate_fixes(
    truth: GnssTruth, geo: GeorefConfig, units_per_m: float, rng: np.random.Generator, path: Path
) -> GnssFixes:
    """The receiver's fixes: ``truth`` plus white noise and random-walk biases scaled by ``placement_error``.

    The draws are the same whatever the scale (a scale of 0 gives the truth exactly), and the stated
    sigmas are the nominal ones (:func:`stated_sigmas`) so that the file stays usable.
    """
    n = truth.t_s.size
    dt = 1.0 / geo.gnss_rate_hz
    k = geo.placement_error
    white = (geo.gnss_white_horizontal_m,) * 2 + (geo.gnss_white_vertical_m, geo.gnss_white_heading_deg)
    bias = (geo.gnss_bias_horizontal_m,) * 2 + (geo.gnss_bias_vertical_m, geo.gnss_bias_heading_deg)
    noise = np.stack(
        [
            rng.normal(size=n) * w + random_walk(n, dt, b, geo.gnss_bias_period_s, geo.gnss_bias_start_s, rng)
            for w, b in zip(white, bias, strict=True)
        ],
        axis=1,
    )
    noise *= k
    s_h, s_v, s_hd = stated_sigmas(geo)
    sig = np.tile(np.array([s_h, s_h, s_v]) * units_per_m, (n, 1))
    return GnssFixes(
        path=path,
        t_s=truth.t_s,
        enh=truth.enh + noise[:, :3] * units_per_m,
        heading_deg=np.mod(truth.heading_deg + noise[:, 3], 360.0),
        fix=("rtk_fixed",) * n,
        sigma_enh=sig,
        sigma_heading_deg=np.full(n, s_hd),
    )


def write_truth(path: Path, truth: GnssTruth) -> Path:
    """truth/gnss.csv (:data:`TRUTH_COLUMNS`), coordinates to 0.1 mm as survey/gnss.csv has them."""
    rows = [
        [f"{t:.6f}", f"{s:.9f}", f"{e:.4f}", f"{n:.4f}", f"{h:.4f}", f"{a:.6f}"]
        for t, s, (e, n, h), a in zip(truth.t_s, truth.swing_deg, truth.enh, truth.heading_deg, strict=True)
    ]
    return write_table(path, TRUTH_COLUMNS, rows)
