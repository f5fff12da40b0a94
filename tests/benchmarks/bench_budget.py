"""The placement error budget checked by Monte Carlo (issue 19): what survey.json's ``placement_budget`` says
each link costs, against the as-is error of the same survey placed by K fits of freshly drawn errors.

bench_placement.py compares the budget with 8 surveys, but the budget's largest links are errors drawn once
per site (the sweep's RTK bias, the antenna mount), so 8 surveys hold about 2 independent draws of them.
Here one survey per site is placed K times instead, each time with a fresh draw of what the budget says it
covers, and nothing is surveyed again:

- the sweep's RTK fixes: the noise-free fixes (simulate/gnss.py's ``antenna_truth`` at the site's true
  placement and antenna mount) plus white noise and random-walk bias as ``simulate_fixes`` draws them, with
  a fresh generator per draw; the fixes state the site's nominal sigmas whatever is switched on;
- the antenna mount (``T_cabin_gnss``): the rig's lever arm per axis and heading offset off the true mount
  by a normal draw at the sigma the rig states (the budget's reading of it: none for the true rig, the CAD
  sigmas for a rig at CAD, the covariance `calibrate placement` writes), turned as
  ``simulate.rigs.true_T_cabin_gnss`` turns it;
- per link only, the GNSS-to-camera clock: the fixes' times shifted by a normal draw at the budget's
  assumed sigma (the simulator has no clock error, so the "all" rows leave it out).

Each draw is refitted by ``placement.fit_placement`` exactly as ``placement.placement_of`` calls it (checked
at the start: the site's own gnss.csv gives the survey's placement), the survey's cloud (cloud.ply) is moved
from the survey's own placement to that fit's and gridded again by the survey's gridder onto its DEM's grid
(through the gridder's linear response to a horizontal motion; a vertical shift adds as it is), and the
as-is elevation error is taken at the DEM's cells against truth/asbuilt.tif, as ``inspect evaluate`` takes it
(:func:`elevation_error_cm`).
``e_0`` is the same at the fit of the noise-free fixes with the true mount: the survey's own error (its
shape, and the swing readings it was placed on, one draw); the drawn part of a draw's error is ``e - e_0``.
The antenna mount's rows alone are paired draws (``Sources.paired``): the GNSS noise on, and ``e_0`` the fit of
the same fixes with the true mount, because a fit that estimates the mount weighs noise-free fixes as exact and
then answers a mount error otherwise than with the survey's. The RMS over cells and draws of that part is
compared with the root-sum-square of the budget links the draw covers (placement_budget.placement_budget for that rig, on the
survey's DEM), with a 90 % bootstrap interval over the draws.

Rigs: ``true`` (truth/rig.yaml: exact mount), ``cad`` (the true rig with rig.yaml's CAD ``T_cabin_gnss``: the
budget's CAD sigmas) and ``tape`` (``cad`` after ``calibrate placement`` with a tape of the antenna's
height, 1 cm noise as simulate/drive.py draws it, and no drive). The camera chain is the true rig's in all
three, so their vehicle-frame surveys are one survey.

    .venv/bin/python tests/benchmarks/bench_budget.py [--preset tiny|standard] [--scenes ...] [--seeds 0] [--draws 200]

Writes docs/benchmarks/budget.md. The sites (simulated without calibration captures: the library's
``SimConfig.calibration=False``, which the CLI has no flag for), their priors and surveys are made once under
--work and reused (a standard site takes ~5-10 min to simulate); the draws run every time (seconds).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import yaml
from sites import inspect_json, simulated_once
from stamp import commit, header, stamped

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "benchmarks" / "budget.md"
WORK = Path("/work/tmp-budgetmc")
SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat")
ORIGIN = "674000,6580000,30,37"
DRAWS = 200
BOOTSTRAP = 2000
GNSS_PARTS = ("horizontal", "vertical", "heading")
RIGS = ("true", "cad", "tape")


@dataclass(frozen=True)
class McSite:
    """What every draw of one survey needs, read once."""

    truth: object
    """simulate.gnss.GnssTruth: the noise-free fixes at the true placement and antenna mount."""
    geo: object
    """simulate.config.GeorefConfig the site was simulated with (its GNSS noise figures)."""
    crs: object
    """georef.SiteCRS of the site."""
    t_s: np.ndarray
    """(F,) the sweep's frame times, s (what the survey fits the placement against)."""
    swing_deg: np.ndarray
    """(F,) the sweep's swing readings, deg."""
    swing_offset_deg: float
    """The rig's swing encoder offset."""
    R_tilt: np.ndarray | None
    """site.yaml's tilt when it states one (as ``placement_of`` passes it), else None."""
    T_site_vehicle_true: np.ndarray
    """4x4 true placement (truth/placement.yaml), level."""
    T_cabin_gnss_true: np.ndarray
    """4x4 true antenna mount."""
    rig: object
    """The rig whose antenna sigmas the fixes take (``placement.with_antenna_sigmas``)."""
    survey_dem: object
    """io.dem.Dem: the survey's dem.tif (site coordinates, at the survey's own placement)."""
    T_site_vehicle_survey: np.ndarray
    """4x4 the survey's own placement (survey.json), the one ``survey_dem`` and ``cloud`` were made at."""
    cells: np.ndarray
    """(ny, nx) bool: the survey DEM's valid cells, the cells every error is taken over."""
    truth_z: np.ndarray
    """(N,) truth/asbuilt.tif at the valid cells' centres (site units)."""
    cloud: np.ndarray
    """(P, 3) the survey's dense cloud (cloud.ply), site coordinates."""
    cloud_sigma: np.ndarray
    """(P,) its vertical sigmas, site units."""
    response: np.ndarray | None = None
    """(N, 3) change of the valid cells' elevation per unit of (shift east, shift north, site units; turn
    about the survey's vehicle origin, rad) of the cloud, regridded (:func:`regrid_response`)."""


@dataclass(frozen=True)
class Sources:
    """Which error sources one set of draws holds."""

    name: str
    """Row label."""
    gnss: tuple[str, ...] = ()
    """GNSS components with error: some of ``horizontal`` (easting and northing), ``vertical``, ``heading``."""
    parts: tuple[str, ...] = ("white", "bias")
    """Which part of the GNSS error: ``white`` noise, random-walk ``bias``, or both."""
    lever_sigma_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """1-sigma of the antenna lever arm's error per axis (cabin x, y, z), m."""
    heading_offset_sigma_deg: float = 0.0
    """1-sigma of the baseline's heading offset error, deg."""
    sync_sigma_s: float = 0.0
    """1-sigma of a clock offset of the fixes against the frames, s (one per draw)."""
    links: tuple[str, ...] = ()
    """The budget links (``BudgetLink.name``) these draws are what of."""
    mount: object = None
    """``placement_mount.MountPriors`` of the rig evaluated: the fit takes the mount with these priors, as
    ``placement_of`` does for that rig, whatever is drawn (None: the mount held)."""
    paired: bool = False
    """Each draw's error is taken against the fit of the same draw's fixes with the true mount instead of
    ``e_0``: the mount's share alone with the GNSS noise on, so that a fit that estimates the mount weighs the
    fixes as it does the survey's (noise-free fixes would be weighed as exact, and answer a mount error
    otherwise than the budget, which is linearised at the survey's own fixes)."""


@dataclass(frozen=True)
class McResult:
    """K draws of one ``Sources``: the drawn part of the as-is error and the placement errors behind it."""

    sources: Sources
    ms_drawn_cm2: np.ndarray
    """(K,) mean over the survey's cells of ``(e - e_0)^2``, cm^2."""
    ms_asis_cm2: np.ndarray
    """(K,) mean over the cells of ``e^2`` (the whole as-is error), cm^2."""
    mean_drawn_cm: np.ndarray
    """(K,) mean over the cells of ``e - e_0``, cm."""
    d_enh_m: np.ndarray
    """(K, 3) fitted origin minus the noise-free fit's, m."""
    d_yaw_deg: np.ndarray
    """(K,) fitted azimuth minus the noise-free fit's, deg."""
    stated: dict = field(default_factory=dict)
    """Median over the draws of the fit's own sigmas (``Placement.sigma_*``)."""
    white_h_m: np.ndarray | None = None
    """(K, 2) per draw: the white part of the horizontal GNSS error as the fit finds it
    (``Placement.sigma_parts``: the fixes' differences in time, ``gnss_white``), and as
    :func:`detrended_white_m` finds it from the fit's residuals."""
    white_sd: np.ndarray | None = None
    """(K, 3) per draw: the fixes' white noise as the fit finds it (``Placement.sigma_parts["white"]``):
    horizontal per axis and vertical (m), heading (deg)."""

    def rms_cm(self, which: str = "drawn") -> float:
        ms = self.ms_drawn_cm2 if which == "drawn" else self.ms_asis_cm2
        return float(math.sqrt(np.mean(ms)))

    def interval_cm(self, which: str = "drawn", level: float = 0.9, seed: int = 0) -> tuple[float, float]:
        """Bootstrap interval (over the draws) of :meth:`rms_cm`."""
        return bootstrap_rms(self.ms_drawn_cm2 if which == "drawn" else self.ms_asis_cm2, level, seed)


def bootstrap_rms(
    ms: np.ndarray, level: float = 0.9, seed: int = 0, n: int = BOOTSTRAP
) -> tuple[float, float]:
    """``level`` bootstrap interval of ``sqrt(mean(ms))`` over resamples of the draws ``ms`` (K,)."""
    ms = np.asarray(ms, float)
    idx = np.random.default_rng(seed).integers(0, len(ms), size=(n, len(ms)))
    r = np.sqrt(ms[idx].mean(1))
    a = (1 - level) / 2
    return float(np.quantile(r, a)), float(np.quantile(r, 1 - a))


def ratio_range(
    ms: np.ndarray, n: int, budget_cm: float, level: float = 0.9, seed: int = 0, resamples: int = 5000
) -> tuple[float, float]:
    """``level`` range of ``sqrt(mean of n draws' ms) / budget_cm`` over resamples of ``n`` of the draws ``ms``."""
    idx = np.random.default_rng(seed).integers(0, len(ms), size=(resamples, n))
    r = np.sqrt(np.asarray(ms, float)[idx].mean(1)) / budget_cm
    return float(np.quantile(r, (1 - level) / 2)), float(np.quantile(r, (1 + level) / 2))


def draw_fixes(site: McSite, src: Sources, rng: np.random.Generator):
    """One draw of the sweep's fixes with the GNSS error of ``src`` switched on (the rest exact).

    ``simulate_fixes`` takes the same normal draws whatever the sigmas, so the same generator gives the same
    noise to every ``Sources``: the rows of one survey are common random numbers. The fixes state the site's
    nominal sigmas (``stated_sigmas`` of the full configuration), as gnss.csv does.
    """
    from inspect_cli.placement import units_scale
    from inspect_cli.simulate.gnss import simulate_fixes, stated_sigmas

    g = site.geo
    off = {}
    for comp, keys in (
        ("horizontal", ("horizontal",)),
        ("vertical", ("vertical",)),
        ("heading", ("heading",)),
    ):
        for key in keys:
            unit = "deg" if key == "heading" else "m"
            if comp not in src.gnss or "white" not in src.parts:
                off[f"gnss_white_{key}_{unit}"] = 0.0
            if comp not in src.gnss or "bias" not in src.parts:
                off[f"gnss_bias_{key}_{unit}"] = 0.0
    k = units_scale(site.crs)
    f = simulate_fixes(site.truth, replace(g, **off), k, rng, Path("mc/gnss.csv"))
    s_h, s_v, s_hd = stated_sigmas(g)
    n = len(f.t_s)
    f = replace(
        f, sigma_enh=np.tile(np.array([s_h, s_h, s_v]) * k, (n, 1)), sigma_heading_deg=np.full(n, s_hd)
    )
    return f


def draw_mount(site: McSite, src: Sources, rng: np.random.Generator) -> np.ndarray:
    """The mount the fit takes: the true one off by ``src``'s lever arm and heading offset sigmas.

    Four normal draws whatever the sigmas, as ``simulate.rigs.true_T_cabin_gnss`` draws them."""
    from inspect_cli.geometry import make_T, rot_z

    dt, dh = rng.normal(size=3), rng.normal()
    T = site.T_cabin_gnss_true
    R = rot_z(math.radians(src.heading_offset_sigma_deg * dh)) @ T[:3, :3]
    return make_T(R, T[:3, 3] + np.asarray(src.lever_sigma_m) * dt)


def refit(site: McSite, fixes, T_cabin_gnss: np.ndarray, mount=None):
    """``placement.fit_placement`` as ``placement.placement_of`` calls it (the rig antenna's sigmas; ``mount``:
    the evaluated rig's ``MountPriors``, the mount fitted with them; None: held)."""
    from inspect_cli.placement import fit_placement, with_antenna_sigmas

    return fit_placement(
        with_antenna_sigmas(fixes, site.rig, site.crs),
        site.t_s,
        site.swing_deg,
        site.swing_offset_deg,
        T_cabin_gnss,
        site.crs,
        R_tilt=site.R_tilt,
        mount=mount,
        swing_sigma_deg=site.rig.joint_sigmas_deg[0] if mount is not None else 0.0,
    )


def detrended_white_m(site: McSite, fixes, T_site_vehicle: np.ndarray, T_cabin_gnss: np.ndarray) -> float:
    """RMS of the fit's radial residuals once a shift of the circle's centre and of its radius is taken out, m.

    ``placement.gnss_sigma_parts`` took the RMS of the radial residuals (about the fitted origin) as the
    fixes' white noise until it took the fixes' differences in time (``gnss_white``). The swing readings'
    noise moves the fitted origin off the arc's centre (the tangential residuals are not symmetric), which
    puts a ``u . c`` term into every radial residual; the least-squares fit of ``c`` (2) and a radius error
    (1) to them removes it: an estimator from the residuals, measured here beside the library's.
    """
    from inspect_cli.placement import units_scale
    from inspect_cli.placement_model import Fixes, antenna, theta_of

    k = units_scale(site.crs)
    use = fixes.subset((fixes.t_s >= site.t_s.min()) & (fixes.t_s <= site.t_s.max()) & fixes.rtk)
    sw = np.degrees(np.unwrap(np.radians(site.swing_deg)))
    f = Fixes(
        np.radians(np.interp(use.t_s, site.t_s, sw)),
        np.zeros(len(use)),
        use.sigma_enh,
        use.sigma_heading_deg,
        k,
    )
    theta = theta_of(T_site_vehicle, T_cabin_gnss, site.swing_offset_deg)
    p, _ = antenna(theta, f)
    u = p[:, :2] - theta[:2]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rad = np.sum((p - use.enh)[:, :2] * u, 1) / k
    A = np.c_[u, np.ones(len(u))]
    res = rad - A @ np.linalg.lstsq(A, rad, rcond=None)[0]
    return float(np.sqrt(np.mean(res**2)))


def regrid(site: McSite, M: np.ndarray) -> np.ndarray:
    """(N,) the valid cells' elevation of the survey's cloud moved by ``M`` (4x4, site to site) and gridded
    again by the survey's own gridder (``gridding.grid_points``) onto its DEM's grid."""
    from inspect_cli.survey.gridding import grid_points

    q = site.cloud @ M[:3, :3].T + M[:3, 3]
    return grid_points(q, site.cloud_sigma, site.survey_dem.grid).elevation[site.cells]


def _turn_about(o: np.ndarray, psi: float, t: np.ndarray) -> np.ndarray:
    """4x4: a turn by ``psi`` (rad) about the vertical through ``o``, then a shift ``t`` (site units)."""
    from inspect_cli.geometry import make_T, rot_z

    R = rot_z(psi)
    return make_T(R, o - R @ o + t)


def motion_of(site: McSite, T_site_vehicle: np.ndarray) -> np.ndarray:
    """(shift east, north, up, site units; turn about the vertical through the survey's vehicle origin, rad)
    that takes the survey placed at its own placement to ``T_site_vehicle``."""
    M = np.asarray(T_site_vehicle, float) @ np.linalg.inv(site.T_site_vehicle_survey)
    if abs(M[2, 2] - 1.0) > 1e-12:
        raise ValueError(
            "motion_of: the placements differ by a tilt; only a turn about the vertical is handled"
        )
    psi = math.atan2(M[1, 0], M[0, 0])
    o = site.T_site_vehicle_survey[:3, 3]
    t = M[:3, 3] - (o - M[:3, :3] @ o)
    return np.r_[t, psi]


def regrid_response(site: McSite, shift: float = 0.01, turn_rad: float = 0.002) -> np.ndarray:
    """(N, 3) the valid cells' elevation change per unit of (shift east, north; turn), by central differences
    of :func:`regrid` (1 cm, 0.11 deg): the gridder's own answer to a horizontal motion, which a draw scales.
    A vertical shift needs none: the gridder's planes are linear in the heights.

    A cell at the DEM's edge that loses its points one way takes the one-sided difference, and one that
    loses them both ways none (0: it keeps its elevation), so that every valid cell is evaluated, as
    ``inspect evaluate`` evaluates them."""
    o = site.T_site_vehicle_survey[:3, 3]
    base = site.survey_dem.elevation[site.cells].astype(np.float64)
    cols = []
    for t, psi, h in (
        ([shift, 0, 0], 0.0, shift),
        ([0, shift, 0], 0.0, shift),
        ([0, 0, 0], turn_rad, turn_rad),
    ):
        up = regrid(site, _turn_about(o, psi, np.asarray(t, float)))
        down = regrid(site, _turn_about(o, -psi, -np.asarray(t, float)))
        c = (up - down) / (2 * h)
        c = np.where(np.isfinite(c), c, (up - base) / h)
        c = np.where(np.isfinite(c), c, (base - down) / h)
        cols.append(np.nan_to_num(c, nan=0.0))
    return np.stack(cols, axis=1)


def elevation_error_cm(site: McSite, T_site_vehicle: np.ndarray, exact: bool = False) -> np.ndarray:
    """(N,) as-is elevation error (cm) at the survey DEM's valid cells of the survey placed by
    ``T_site_vehicle``, against truth/asbuilt.tif at the cells' centres (as ``inspect evaluate`` takes it).

    The survey placed otherwise is its cloud moved (:func:`motion_of`) and gridded again: with ``exact`` by
    :func:`regrid` (0.03-0.1 s), else by the linear response ``site.response`` (:func:`regrid_response`)
    to the horizontal motion plus the vertical shift, what every draw uses (the script checks it against
    ``exact`` on some draws). Moving the DEM's cells instead and reading the truth where they land has the
    same RMS, but its change between two placements holds the truth's fine roughness, which ``e_0`` cancels.
    """
    m = motion_of(site, T_site_vehicle)
    if exact:
        z = regrid(site, np.asarray(T_site_vehicle, float) @ np.linalg.inv(site.T_site_vehicle_survey))
    else:
        z = site.survey_dem.elevation[site.cells] + site.response @ m[[0, 1, 3]] + m[2]
    return 100.0 * site.crs.metres_per_vertical_unit * (z - site.truth_z)


def _yaw_deg(T: np.ndarray) -> float:
    return math.degrees(math.atan2(T[1, 0], T[0, 0]))


def reference_fit(site: McSite):
    """The fit of the noise-free fixes with the true mount: its placement and the error ``e_0`` (cm)."""
    from inspect_cli.io.gnss import GnssFixes
    from inspect_cli.placement import units_scale
    from inspect_cli.simulate.gnss import stated_sigmas

    k = units_scale(site.crs)
    s_h, s_v, s_hd = stated_sigmas(site.geo)
    n = len(site.truth.t_s)
    exact = GnssFixes(
        Path("mc/gnss-exact.csv"),
        site.truth.t_s,
        site.truth.enh,
        site.truth.heading_deg,
        ("rtk_fixed",) * n,
        np.tile(np.array([s_h, s_h, s_v]) * k, (n, 1)),
        np.full(n, s_hd),
    )
    p0 = refit(site, exact, site.T_cabin_gnss_true)
    return p0, elevation_error_cm(site, p0.T_site_vehicle)


def run_draws(
    site: McSite,
    src: Sources,
    draws: int,
    stream: tuple[int, ...] = (0,),
    reference=None,
    pairs: dict | None = None,
) -> McResult:
    """``draws`` fresh draws of ``src``: refit, place the survey, its error against truth.

    Draw ``i`` takes the generators ``[*stream, i, 0]`` (the fixes) and ``[*stream, i, 1]`` (mount and
    clock): the same ``stream`` gives every ``Sources`` the same normal draws (common random numbers).
    ``pairs`` (draw -> its paired reference fit and error, :attr:`Sources.paired`) is filled and reused across
    the calls of one rig whose sources draw the same fixes."""
    from inspect_cli.placement import units_scale

    p00, e00 = reference if reference is not None else reference_fit(site)
    pairs = {} if pairs is None else pairs
    k = units_scale(site.crs)
    ms_d, ms_a, mean_d, d_yaw = (np.zeros(draws) for _ in range(4))
    d_enh = np.zeros((draws, 3))
    sig = {"horizontal_m": [], "vertical_m": [], "heading_deg": []}
    white = np.zeros((draws, 2))
    white_sd = np.zeros((draws, 3))
    for i in range(draws):  # one least-squares fit per draw: the loop is over fits, not points
        fixes = draw_fixes(site, src, np.random.default_rng([*stream, i, 0]))
        rng = np.random.default_rng([*stream, i, 1])
        T_mount = draw_mount(site, src, rng)
        if src.sync_sigma_s:
            fixes = replace(fixes, t_s=fixes.t_s + src.sync_sigma_s * rng.normal())
        p = refit(site, fixes, T_mount, src.mount)
        e = elevation_error_cm(site, p.T_site_vehicle)
        p0, e0 = p00, e00
        if src.paired:
            key = (i, src.gnss, src.parts)
            if key not in pairs:
                pr = refit(site, fixes, site.T_cabin_gnss_true, src.mount)
                pairs[key] = (pr, elevation_error_cm(site, pr.T_site_vehicle))
            p0, e0 = pairs[key]
        ok = np.isfinite(e) & np.isfinite(e0)
        d = e[ok] - e0[ok]
        ms_d[i], ms_a[i], mean_d[i] = np.mean(d**2), np.mean(e[ok] ** 2), np.mean(d)
        d_enh[i] = (p.T_site_vehicle[:3, 3] - p0.T_site_vehicle[:3, 3]) / k
        d_yaw[i] = (_yaw_deg(p.T_site_vehicle) - _yaw_deg(p0.T_site_vehicle) + 180.0) % 360.0 - 180.0
        sig["horizontal_m"].append(p.sigma_horizontal_m)
        sig["vertical_m"].append(p.sigma_vertical_m)
        sig["heading_deg"].append(p.sigma_heading_deg)
        white_sd[i] = [p.sigma_parts["white"][k_] for k_ in ("horizontal_m", "vertical_m", "heading_deg")]
        white[i] = (
            p.sigma_parts["white"]["horizontal_m"],
            detrended_white_m(site, fixes, p.T_site_vehicle, T_mount),
        )
    stated = {k_: float(np.median(v)) for k_, v in sig.items()}
    return McResult(src, ms_d, ms_a, mean_d, d_enh, d_yaw, stated, white, white_sd)


def linearity_check(site: McSite, src: Sources, draws: int, stream: tuple[int, ...]) -> dict:
    """The first ``draws`` draws of ``src`` (run_draws' generators) with the cloud gridded again for each
    (``exact``) against the linear response: the largest difference of a draw's RMS and of a cell, cm."""
    d_rms = d_cell = 0.0
    for i in range(draws):
        fixes = draw_fixes(site, src, np.random.default_rng([*stream, i, 0]))
        T = refit(
            site, fixes, draw_mount(site, src, np.random.default_rng([*stream, i, 1])), src.mount
        ).T_site_vehicle
        a, b = elevation_error_cm(site, T), elevation_error_cm(site, T, exact=True)
        ok = np.isfinite(a) & np.isfinite(b)
        d_rms = max(d_rms, abs(math.sqrt(np.mean(a[ok] ** 2)) - math.sqrt(np.mean(b[ok] ** 2))))
        d_cell = max(d_cell, float(np.max(np.abs(a[ok] - b[ok]))))
    return {"draws": draws, "rms_cm": d_rms, "cell_cm": d_cell}


# --- the sites, their surveys and the rigs evaluated -------------------------------------------------------


def simulate_site(site: Path, scene: str, preset: str, seed: int) -> float:
    """The georeferenced site, without calibration captures (the library's ``SimConfig.calibration``)."""
    from inspect_cli.simulate.run import config_for, georef_for, simulate

    t0 = time.perf_counter()
    cfg = config_for(scene, preset, seed, calibration=False)
    simulate(site, cfg, georef=georef_for("EPSG:3006", ORIGIN, None, 1.0, None))
    return time.perf_counter() - t0


def provision(w: Path, scene: str, preset: str, seed: int, resurvey: bool = False) -> dict:
    """The site, its true-rig prior and survey under ``w``, each made once (cache.json: seconds, commit)."""
    cache_file = w / "cache.json"
    site, cache = simulated_once(
        w, f"{scene} {preset} seed {seed}", lambda site: simulate_site(site, scene, preset, seed)
    )
    cache.setdefault("simulate", {"seconds": None, "commit": "?"})
    rig = site / "truth" / "rig.yaml"
    if resurvey or not (w / "survey" / "survey.json").is_file():
        print(f"{scene} {preset} seed {seed}: prior and survey (true rig) ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        inspect_json("prior", site, "--rig", rig, "-o", w / "prior.tif")
        inspect_json("survey", site, "--rig", rig, "--prior", w / "prior.tif", "-o", w / "survey", "--force")
        cache["survey"] = {
            "seconds": round(time.perf_counter() - t0, 1),
            "commit": commit(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        cache_file.write_text(json.dumps(cache, indent=1) + "\n")
    return cache


def write_tape(path: Path, T_cabin_gnss_true: np.ndarray, seed: int) -> Path:
    """antenna_tape.yaml as simulate/drive.py writes it: the true height plus the tape's noise."""
    from inspect_cli.simulate.drive import TAPE_SIGMA_M

    taped = float(T_cabin_gnss_true[2, 3]) + TAPE_SIGMA_M * float(np.random.default_rng([seed, 7]).normal())
    path.write_text(
        yaml.safe_dump(
            {"antenna": "gnss", "height_m": round(taped, 4), "height_sigma_m": TAPE_SIGMA_M}, sort_keys=False
        )
    )
    return path


def rigs_of(w: Path, site_dir: Path, seed: int) -> dict:
    """The rigs evaluated: ``true``, ``cad`` (rig.yaml's CAD mount on the true rig), ``tape``."""
    from inspect_cli.calibrate.placement import run as calibrate_placement
    from inspect_cli.rig import load_rig
    from inspect_cli.site import load_site

    true = load_rig(site_dir / "truth" / "rig.yaml")
    cad = true.with_transform(load_rig(site_dir / "rig.yaml").transforms["T_cabin_gnss"])
    tp = yaml.safe_load((site_dir / "truth" / "placement.yaml").read_text())
    tape_file = write_tape(w / "antenna_tape.yaml", np.asarray(tp["T_cabin_gnss"], float), seed)
    crs = load_site(site_dir).site_crs
    tape = calibrate_placement(site_dir / "calibration", cad, crs, tape=tape_file).rig
    return {"true": true, "cad": cad, "tape": tape}


def mount_sigmas(rig) -> tuple[tuple[float, float, float], float]:
    """The lever arm (per axis, m) and heading offset (deg) sigmas the rig states, as the budget reads them:
    none for a true mount, the covariance when it has one, else the CAD sigmas."""
    from inspect_cli.placement_model import CAD_HEADING_OFFSET_DEG, CAD_LEVER_ARM_M

    tr = rig.transforms["T_cabin_gnss"]
    if tr.source == "truth":
        return (0.0, 0.0, 0.0), 0.0
    if tr.covariance is not None:
        d = np.sqrt(np.clip(np.diag(np.asarray(tr.covariance)), 0, None))
        return (float(d[3]), float(d[4]), float(d[5])), math.degrees(float(d[2]))
    return (CAD_LEVER_ARM_M,) * 3, CAD_HEADING_OFFSET_DEG


def read_cloud_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """cloud.ply as survey/outputs.py writes it (x y z float64, sigma_z float32): points (P, 3), sigmas (P,)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    rec = np.frombuffer(raw[end:], dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("sigma_z", "<f4")])
    return np.c_[rec["x"], rec["y"], rec["z"]], rec["sigma_z"].astype(np.float64)


def load_mc_site(site_dir: Path, survey_dir: Path, rig) -> tuple[McSite, dict]:
    """The ``McSite`` of a survey and what the check at the start found (the mirror of placement_of)."""
    from inspect_cli.georef import tilt_deg
    from inspect_cli.io.dem import read_dem
    from inspect_cli.placement import placement_of, units_scale
    from inspect_cli.simulate.config import GeorefConfig, SimConfig
    from inspect_cli.simulate.gnss import antenna_truth, fix_times_s
    from inspect_cli.site import load_site
    from inspect_cli.site_frame import similarity
    from inspect_cli.survey.sweep import load_sweep

    site = load_site(site_dir)
    crs = site.site_crs
    sim = site.meta["simulated"]
    tup = lambda v: tuple(v) if isinstance(v, list) else v  # noqa: E731
    cfg = SimConfig(**{f.name: tup(sim[f.name]) for f in fields(SimConfig) if f.name in sim})
    geo = GeorefConfig(
        **{f.name: tup(sim["georef"][f.name]) for f in fields(GeorefConfig) if f.name in sim["georef"]}
    )
    tp = yaml.safe_load((site_dir / "truth" / "placement.yaml").read_text())
    T_true = np.asarray(tp["T_site_vehicle"], float)
    T_gnss = np.asarray(tp["T_cabin_gnss"], float)
    k = units_scale(crs)
    truth = antenna_truth(cfg, fix_times_s(cfg, geo), similarity(T_true, k), T_gnss)
    # The recomputed noise-free fixes are truth/gnss.csv's (written to 0.1 mm).
    tg = np.genfromtxt(site_dir / "truth" / "gnss.csv", delimiter=",", names=True)
    gap_m = float(np.max(np.abs(np.c_[tg["easting"], tg["northing"], tg["height"]] - truth.enh))) / k
    lr = rig.stereo_as_left_right()
    sweep = load_sweep(site, lr)
    doc = json.loads((survey_dir / "survey.json").read_text())
    T_s = np.asarray(doc["placement"]["T_site_vehicle"], float)
    dem = read_dem(survey_dir / "dem.tif")
    X, Y = dem.grid.centers()
    ok = np.isfinite(dem.elevation)
    cloud, cloud_sigma = read_cloud_ply(survey_dir / "cloud.ply")
    tilted = site.T_site_vehicle_given and tilt_deg(site.T_site_vehicle) > 1e-9
    ref = read_dem(site_dir / "truth" / "asbuilt.tif")
    mc = McSite(
        truth,
        geo,
        crs,
        np.asarray(sweep.timestamps_s, float),
        np.asarray(sweep.readings_deg[:, 0], float),
        float(lr.arm.swing_offset_deg),
        site.T_site_vehicle[:3, :3] if tilted else None,
        T_true,
        T_gnss,
        lr,
        dem,
        T_s,
        ok,
        ref.grid.sample(ref.elevation, X[ok], Y[ok]),
        cloud,
        cloud_sigma,
    )
    # The cloud gridded again at the survey's own placement is its dem.tif (float32).
    same = float(np.nanmax(np.abs(regrid(mc, np.eye(4)) - dem.elevation[ok])))
    mc = replace(mc, response=regrid_response(mc))
    # The mirror of placement_of: the site's own gnss.csv through refit gives the survey's placement.
    from inspect_cli.placement import placement_fixes
    from inspect_cli.placement_mount import mount_priors

    own = refit(mc, placement_fixes(site, lr, crs)[0], lr.T("T_cabin_gnss"), mount_priors(lr)).T_site_vehicle
    lib = placement_of(site, lr, sweep.timestamps_s, sweep.readings_deg[:, 0]).T_site_vehicle
    check = {
        "regrid_gap_m": same,
        "truth_gnss_gap_m": gap_m,
        "mirror_gap": float(np.max(np.abs(own - lib))),
        "survey_gap": float(np.max(np.abs(lib - T_s))),
        "cells": int(ok.sum()),
    }
    return mc, check


def budget_of(site_dir: Path, survey_dir: Path, rig):
    """placement_budget.placement_budget for ``rig`` on the survey's DEM, as survey_budget calls it."""
    from inspect_cli.io.dem import read_dem
    from inspect_cli.placement import placement_fixes, placement_of
    from inspect_cli.site import load_site
    from inspect_cli.survey.placement_budget import placement_budget
    from inspect_cli.survey.sweep import load_sweep

    site = load_site(site_dir)
    lr = rig.stereo_as_left_right()
    sweep = load_sweep(site, lr)
    p = placement_of(site, lr, sweep.timestamps_s, sweep.readings_deg[:, 0])
    fixes = placement_fixes(site, lr, site.site_crs)[0]
    return placement_budget(
        lr, sweep.readings_deg, sweep.timestamps_s, read_dem(survey_dir / "dem.tif"), p, site.site_crs, fixes
    )


H, V, HD = "GNSS placement, horizontal", "GNSS placement, vertical", "GNSS placement, heading"
LEVER, HOFF, SYNC = "antenna lever arm", "antenna heading offset", "GNSS-camera time sync"


def sources_for(rig_name: str, rig, sync_s: float) -> list[Sources]:
    """The draws made for one rig: everything the budget covers and the simulator draws, then one link at a
    time (the GNSS links and the clock with the true rig only: they do not depend on the mount's sigma)."""
    lever, hoff = mount_sigmas(rig)
    mount_links = (LEVER, HOFF) if rig_name != "true" else ()
    out = [Sources("all drawn", GNSS_PARTS, ("white", "bias"), lever, hoff, 0.0, (H, V, HD, *mount_links))]
    if rig_name == "true":
        out += [
            Sources("GNSS horizontal", ("horizontal",), links=(H,)),
            Sources("GNSS vertical", ("vertical",), links=(V,)),
            Sources("GNSS heading", ("heading",), links=(HD,)),
            Sources("GNSS white noise only", GNSS_PARTS, ("white",)),
            Sources("GNSS bias only", GNSS_PARTS, ("bias",)),
            Sources("clock offset (not simulated)", sync_sigma_s=sync_s, links=(SYNC,)),
        ]
    else:
        # Paired draws, the GNSS noise on: the mount's share as the fit that estimates it answers it.
        gnss = {"gnss": GNSS_PARTS, "paired": True}
        out += [
            Sources("lever arm", lever_sigma_m=lever, links=(LEVER,), **gnss),
            Sources("lever arm x, y", lever_sigma_m=(lever[0], lever[1], 0.0), **gnss),
            Sources("lever arm z", lever_sigma_m=(0.0, 0.0, lever[2]), **gnss),
            Sources("heading offset", heading_offset_sigma_deg=hoff, links=(HOFF,), **gnss),
        ]
    from inspect_cli.placement_mount import mount_priors

    priors = mount_priors(rig)
    return [replace(s, mount=priors) for s in out]


@dataclass(frozen=True)
class SiteResult:
    """Every rig's draws on one survey."""

    scene: str
    seed: int
    check: dict
    """What the start's checks found (``load_mc_site``)."""
    e0_rms_cm: float
    """RMS of ``e_0``, the survey's own error at the noise-free placement."""
    asis_survey_cm: float
    """RMS of the survey's error at its own placement (its gnss.csv draw)."""
    budgets: dict
    """Rig -> PlacementBudget."""
    results: dict
    """Rig -> [McResult]."""
    seconds: dict
    geo: object = None
    """The site's GeorefConfig (its GNSS noise figures)."""
    sweep_t_s: np.ndarray | None = None
    """(F,) the sweep's frame times, s."""


def measure_site(w: Path, scene: str, preset: str, seed: int, draws: int, resurvey: bool) -> SiteResult:
    cache = provision(w, scene, preset, seed, resurvey)
    site_dir, survey_dir = w / "site", w / "survey"
    t0 = time.perf_counter()
    rigs = rigs_of(w, site_dir, seed)
    budgets, results, check = {}, {}, {}
    e0_rms = asis = float("nan")
    for name in RIGS:
        rig = rigs[name]
        budgets[name] = budget_of(site_dir, survey_dir, rig)
        mc, chk = load_mc_site(site_dir, survey_dir, rig)
        check[name] = chk
        ref = reference_fit(mc)
        if name == "true":
            e0 = ref[1]
            e0_rms = float(np.sqrt(np.nanmean(e0**2)))
            doc = json.loads((survey_dir / "survey.json").read_text())
            e_s = elevation_error_cm(mc, np.asarray(doc["placement"]["T_site_vehicle"], float))
            asis = float(np.sqrt(np.nanmean(e_s**2)))
            check["survey_json_budget_cm"] = doc.get("placement_sigma_cm")
            check["asis_cells"] = int(np.isfinite(e_s).sum())
            ev = inspect_json("evaluate", survey_dir, "--reference", site_dir / "truth" / "asbuilt.tif")[0]
            check["evaluate"] = {"rmse_cm": ev.get("rmse_cm"), "count": ev.get("count")}
        sync_s = next(ln.sigma for ln in budgets[name].links if ln.name == SYNC)
        stream = (seed, SCENES.index(scene))  # independent draws on every site
        srcs = sources_for(name, rig, sync_s)
        pairs: dict = {}  # the paired rows of one rig share their reference fits
        results[name] = [run_draws(mc, s, draws, stream, ref, pairs) for s in srcs]
        if name == "cad":  # the largest motions: GNSS, lever arm and heading offset at CAD
            check["linearity"] = linearity_check(mc, srcs[0], min(10, draws), stream)
        print(
            f"{scene} seed {seed} {name}: "
            + "; ".join(f"{r.sources.name} {r.rms_cm():.3f}" for r in results[name]),
            file=sys.stderr,
            flush=True,
        )
    sec = {
        "simulate": cache["simulate"]["seconds"],
        "survey": (cache.get("survey") or {}).get("seconds"),
        "survey_commit": (cache.get("survey") or {}).get("commit"),
        "draws": round(time.perf_counter() - t0, 1),
    }
    return SiteResult(scene, seed, check, e0_rms, asis, budgets, results, sec, mc.geo, mc.t_s)


# --- the doc -------------------------------------------------------------------------------------------------


def _f(v, d: int = 2) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def link_rss(budget, names) -> float:
    """Root-sum-square of the budget links ``names`` (their RMS over the cells), cm."""
    by = {ln.name: ln.rms_cm for ln in budget.links}
    return float(math.sqrt(sum(by[n] ** 2 for n in names if np.isfinite(by.get(n, float("nan"))))))


def drawn_in_budget(budget) -> tuple[str, ...]:
    """The links of ``budget`` that no draw holds (they stay in its total)."""
    drawn = {H, V, HD, LEVER, HOFF}
    return tuple(
        ln.name
        for ln in budget.links
        if ln.name not in drawn and ln.sigma and np.isfinite(ln.rms_cm) and ln.rms_cm > 0
    )


def verdict(rms: float, lo: float, hi: float, budget: float) -> str:
    """The budget against the MC interval: ``agrees`` inside it, else which way and by how much."""
    if not budget > 0:
        return "-"
    if lo <= budget <= hi:
        return "agrees"
    return f"over-predicts {budget / rms:.2f}x" if budget > hi else f"under-predicts {rms / budget:.2f}x"


def findings(r: SiteResult) -> list[str]:
    """Which links the budget over- or under-predicts on this survey (outside the MC's 90 % interval), and why
    for the GNSS horizontal and heading links, with the figures behind it."""
    from inspect_cli.simulate.gnss import stated_sigmas

    out = ["Findings (a budget outside the MC's 90 % interval):", ""]
    for rig in RIGS:
        for m in r.results[rig]:
            if not m.sources.links:
                continue
            bud = link_rss(r.budgets[rig], m.sources.links)
            v = verdict(m.rms_cm(), *m.interval_cm(), bud)
            if v not in ("agrees", "-"):
                out.append(
                    f"- {rig} rig, {m.sources.name}: budget {_f(bud)} cm, MC {_f(m.rms_cm())} cm: {v}."
                )
    ok = [
        f"{rig}"
        for rig in RIGS
        if verdict(
            r.results[rig][0].rms_cm(),
            *r.results[rig][0].interval_cm(),
            link_rss(r.budgets[rig], r.results[rig][0].sources.links),
        )
        == "agrees"
    ]
    out.append(f"- Everything drawn at once agrees for the rigs: {', '.join(ok) or 'none'}.")
    g = next(m for m in r.results["true"] if m.sources.name == "GNSS horizontal")
    a = next(m for m in r.results["true"] if m.sources.name == "all drawn")
    v_only = next(m for m in r.results["true"] if m.sources.name == "GNSS vertical")
    s_h = stated_sigmas(r.geo)[0]
    w_fit, w_det = (float(np.median(a.white_h_m[:, j])) for j in (0, 1))
    per_axis = float(np.sqrt(np.mean(g.d_enh_m[:, :2] ** 2)))
    from inspect_cli.gnss_white import WHITE_CAP, capped, white_taken

    how = (
        f"`sqrt(stated^2 - white^2)` with each fix's stated {_f(100 * s_h)} cm and the white part capped at "
        f"{WHITE_CAP:g} of it (`gnss_white.white_taken`: it finds {_f(100 * w_fit)} cm, takes out "
        f"{_f(100 * white_taken(s_h, w_fit))} cm)"
        if capped(s_h, w_fit)
        else f"`sqrt(stated^2 - white^2)` with each fix's stated {_f(100 * s_h)} cm and the white part it finds, "
        f"{_f(100 * w_fit)} cm"
    )
    s_hd = stated_sigmas(r.geo)[2]
    w_hd = float(np.median(a.white_sd[:, 2]))
    out += [
        f"- GNSS horizontal: the fit states {_f(100 * a.stated['horizontal_m'])} cm per axis (median), its error is "
        f"{_f(100 * per_axis)} cm per axis (MC). The stated figure is {how}; the simulated white noise is "
        f"{_f(100 * r.geo.gnss_white_horizontal_m)} cm. The white part is measured from the fixes' differences in "
        "time (`gnss_white`: the second differences of each fix's distance from the swing axis), which no swing "
        "reading enters. The fit's radial residuals, the estimate before, also hold the readings' misfit: with no "
        "horizontal GNSS error at all (the `GNSS vertical` draws) the fit finds "
        f"{_f(100 * float(np.median(v_only.white_h_m[:, 0])))} cm of white noise now, and the residuals "
        f"(`detrended_white_m`, their origin's misfit taken out) {_f(100 * float(np.median(v_only.white_h_m[:, 1])))} "
        f"cm; on the `all drawn` draws {_f(100 * w_fit)} and {_f(100 * w_det)} cm.",
        f"- GNSS heading: the fit states {_f(a.stated['heading_deg'], 3)} deg, its azimuth error is "
        f"{_f(float(np.sqrt(np.mean(a.d_yaw_deg**2))), 3)} deg (MC): each fix states {_f(s_hd, 3)} deg, of it "
        f"{_f(w_hd, 3)} deg white noise (median; the headings' third differences, `gnss_white`; the simulator's "
        f"{_f(r.geo.gnss_white_heading_deg, 3)}), which averages out. The budget's heading link takes the rest, "
        f"{_f(math.sqrt(max(s_hd**2 - w_hd**2, 0.0)), 3)} deg common to the sweep, through the fit's answer to it "
        "(its azimuth, and the origin the arc moves with it), as its other links.",
    ]
    g = r.geo
    span_s = float(np.ptp(r.sweep_t_s)) if r.sweep_t_s is not None else float("nan")
    drift = math.sqrt(g.gnss_bias_start_s / g.gnss_bias_period_s + span_s / g.gnss_bias_period_s / 3)
    dh = float(np.sqrt(np.mean(v_only.d_enh_m[:, 2] ** 2)))
    out.append(
        f"- GNSS vertical: the fit states {_f(100 * a.stated['vertical_m'])} cm (median; survey.json's draw "
        f"{_f(100 * _link(r.budgets['true'], V).sigma)}), its height error is {_f(100 * dh)} cm (MC). The simulator's "
        f"bias is a random walk started {g.gnss_bias_start_s:.0f} s before the sweep: over the sweep's "
        f"{span_s:.0f} s its mean has a std of {_f(100 * g.gnss_bias_vertical_m)} cm x sqrt(start / period + "
        f"sweep / (3 period)) = {_f(100 * g.gnss_bias_vertical_m * drift)} cm, where each fix states "
        f"{_f(100 * g.gnss_bias_vertical_m)} cm of bias (with its white noise): the walk's drift over the sweep is in "
        "no stated sigma (the simulator's convention, not the budget's propagation)."
    )
    out += white_parts(r)
    return out


def _link(budget, name: str):
    return next(ln for ln in budget.links if ln.name == name)


def white_parts(r: SiteResult) -> list[str]:
    """The GNSS links' white parts as the fit measures them (``gnss_white``, the median over the ``all drawn``
    draws of the true rig) against the simulator's, and the sigma left, against the MC's error."""
    from inspect_cli.simulate.gnss import stated_sigmas

    res = {m.sources.name: m for m in r.results["true"]}
    a = res["all drawn"]
    w = np.median(a.white_sd, 0)
    g = r.geo
    sim = (g.gnss_white_horizontal_m, g.gnss_white_vertical_m, g.gnss_white_heading_deg)
    stated = stated_sigmas(g)
    b = r.budgets["true"]
    mc = {
        "horizontal": float(np.sqrt(np.mean(res["GNSS horizontal"].d_enh_m[:, :2] ** 2))),
        "vertical": float(np.sqrt(np.mean(res["GNSS vertical"].d_enh_m[:, 2] ** 2))),
        "heading": float(np.sqrt(np.mean(res["GNSS heading"].d_yaw_deg ** 2))),
    }
    out = [
        "",
        "The GNSS links' white part, as the fit measures it from the fixes' differences in time (`gnss_white`;",
        "median over the `all drawn` draws of the true rig), against the simulator's, and the placement sigma",
        "the fit states (survey.json's draw, the budget's link) against the MC's error of that component alone:",
        "",
        "| GNSS link | unit | fix stated | white, measured | white, simulated | sigma stated | MC error | budget cm | "
        "MC cm | 90 % |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for j, (name, link, unit, u) in enumerate(
        (("horizontal", H, "cm per axis", 100.0), ("vertical", V, "cm", 100.0), ("heading", HD, "deg", 1.0))
    ):
        d = 3 if unit == "deg" else 2
        ln = _link(b, link)
        m = res[f"GNSS {name}"]
        lo, hi = m.interval_cm()
        out.append(
            f"| {name} | {unit} | {_f(u * stated[j], d)} | {_f(u * w[j], d)} | {_f(u * sim[j], d)} | "
            f"{_f(u * ln.sigma, d)} | {_f(u * mc[name], d)} | {_f(ln.rms_cm)} | {_f(m.rms_cm())} | {_f(lo)}-{_f(hi)} |"
        )
    return out


def render(args, head: str, done: list[SiteResult], asked) -> str:
    lines = stamped(
        "## Placement error budget against a Monte Carlo of its sources (`bench_budget.py`)", head
    )
    lines += [
        f"Measured by `.venv/bin/python tests/benchmarks/bench_budget.py --preset {args.preset} --scenes "
        f"{' '.join(args.scenes)} --seeds {' '.join(map(str, args.seeds))} --draws {args.draws}`. One survey per site",
        f"(`--crs EPSG:3006 --site-origin {ORIGIN} --placement-error 1`, no calibration captures, true rig's camera",
        f"chain), placed {args.draws} times by `placement.fit_placement` on fresh draws of the sweep's RTK fixes (white",
        "noise and random-walk bias as simulate/gnss.py draws them) and of the antenna mount at the sigma the rig",
        "states; nothing is surveyed again. Error: the survey's cloud moved from its own placement to each fit's and",
        "gridded again onto its DEM's grid by the survey's gridder (through its linear response to a horizontal",
        "motion, checked below), against truth/asbuilt.tif at the valid cells, as `inspect evaluate` takes it. `drawn` is",
        "`e - e_0`, `e_0` the error at the fit of the noise-free fixes with the true mount (the survey's own shape and",
        "swing-reading error, one draw, not redrawn); for the antenna mount's own rows (lever arm, heading offset)",
        "`e_0` is the fit of the same draw's fixes (GNSS noise on) with the true mount, so that the fit weighs the",
        "fixes as the survey's. MC RMS: over cells and draws, cm, with a 90 % bootstrap interval",
        "over the draws; budget: root-sum-square of the links the draws cover (`placement_budget` for that rig on the",
        "survey's DEM, what survey.json writes); ratio MC / budget (the issue's target for the whole chain: within 1.2x).",
        "Rigs: `true` (truth/rig.yaml, exact mount), `cad` (the true rig with rig.yaml's CAD `T_cabin_gnss`, the",
        "budget's CAD sigmas), `tape` (`cad` after `calibrate placement` with a tape of the antenna height, 1 cm,",
        "no drive). The draws of one site share their generators across rows (common random numbers: rows differ",
        "by the sources switched on, not by luck); each site has its own.",
        "",
        f"Sites done ({len(done)} of {len(asked)}): "
        + ", ".join(f"{r.scene} seed {r.seed}" for r in done)
        + ".",
    ]
    for r in done:
        chk = r.check["true"]
        lines += [
            "",
            f"### {r.scene}, {args.preset}, seed {r.seed}",
            "",
            f"{chk['cells']} DEM cells ({r.check['asis_cells']} evaluated). Survey "
            f"as-is RMS at its own placement (its gnss.csv): {_f(r.asis_survey_cm)} cm (`inspect evaluate`: "
            f"{_f(r.check['evaluate']['rmse_cm'])} cm on {r.check['evaluate']['count']} cells); "
            f"`e_0` RMS: {_f(r.e0_rms_cm)} cm. survey.json `placement_sigma_cm` {r.check.get('survey_json_budget_cm')} "
            f"(this script's budget for the true rig: {_f(r.budgets['true'].total_cm, 4)}). Checks: the refit mirrors",
            f"`placement_of` to {chk['mirror_gap']:.1e}, which gives the survey's placement to {chk['survey_gap']:.1e}; the",
            f"recomputed noise-free fixes match truth/gnss.csv to {chk['truth_gnss_gap_m'] * 1000:.2f} mm; the cloud gridded",
            f"again at the survey's placement is its dem.tif to {chk['regrid_gap_m'] * 1000:.4f} mm; the linear response against",
            f"gridding the moved cloud again, on the first {r.check['linearity']['draws']} `all drawn` draws of the cad rig: "
            f"{r.check['linearity']['rms_cm']:.4f} cm of a draw's RMS, {r.check['linearity']['cell_cm']:.3f} cm on a cell at most.",
            "",
            "| rig | draws of | budget links | budget cm | MC RMS cm | 90 % | ratio | budget | mean over cells, RMS cm |",
            "|---|---|---|---:|---:|---|---:|---|---:|",
        ]
        for rig in RIGS:
            b = r.budgets[rig]
            for m in r.results[rig]:
                bud = link_rss(b, m.sources.links) if m.sources.links else float("nan")
                lo, hi = m.interval_cm()
                rms = m.rms_cm()
                lines.append(
                    f"| {rig} | {m.sources.name} | {', '.join(m.sources.links) or '-'} | {_f(bud)} | {_f(rms)} | "
                    f"{_f(lo)}-{_f(hi)} | {_f(rms / bud) if bud > 0 else '-'} | {verdict(rms, lo, hi, bud)} | "
                    f"{_f(float(np.sqrt(np.mean(m.mean_drawn_cm**2))))} |"
                )
        lines += [
            "",
            "The whole chain (the issue's comparison): as-is RMS `e` over the draws (with the survey's own `e_0`)",
            "against the budget's total, which also holds links no draw makes (listed). The last two columns: the 90 %",
            "range of that ratio when only 2 or 8 independent draws are pooled (resampled from these draws): what a",
            "comparison over a few surveys, whose site-level errors are drawn once per site (bench_placement.py: 8",
            "runs, about 2 independent draws of the antenna mount), can tell.",
            "",
            "| rig | budget total cm | MC as-is RMS cm | 90 % | ratio | ratio from 2 draws | from 8 | links in the total, not drawn |",
            "|---|---:|---:|---|---:|---|---|---|",
        ]
        for rig in RIGS:
            b, m = r.budgets[rig], r.results[rig][0]
            lo, hi = m.interval_cm("asis")
            extra = ", ".join(
                f"{n} {ln.rms_cm:.2f}" for n in drawn_in_budget(b) for ln in b.links if ln.name == n
            )
            few = [ratio_range(m.ms_asis_cm2, n, b.total_cm) for n in (2, 8)]
            lines.append(
                f"| {rig} | {_f(b.total_cm)} | {_f(m.rms_cm('asis'))} | {_f(lo)}-{_f(hi)} | "
                f"{_f(m.rms_cm('asis') / b.total_cm)} | {_f(few[0][0])}-{_f(few[0][1])} | "
                f"{_f(few[1][0])}-{_f(few[1][1])} | {extra or '-'} |"
            )
        lines += [
            "",
            "Placement errors of the fits: origin and azimuth minus the noise-free fit's, RMS over the draws, beside",
            "the sigmas the fit states (median over the draws; `Placement.sigma_*`, horizontal per axis):",
            "",
            "The last two columns: the white part of the horizontal GNSS error (median over the draws), as the fit",
            "finds it (`sigma_parts`: the fixes' differences in time) and from the fit's radial residuals with the",
            "origin's misfit taken out (`detrended_white_m`); the simulator's white noise is "
            f"{100 * r.geo.gnss_white_horizontal_m:.2f} cm per axis.",
            "",
            "| rig | draws of | dE cm | dN cm | dH cm | azimuth deg | stated horizontal cm | vertical cm | heading deg | white h, fit cm | white h, detrended cm |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for rig in RIGS:
            for m in r.results[rig]:
                rms = np.sqrt(np.mean(m.d_enh_m**2, 0)) * 100
                az = float(np.sqrt(np.mean(m.d_yaw_deg**2)))
                lines.append(
                    f"| {rig} | {m.sources.name} | {_f(rms[0])} | {_f(rms[1])} | {_f(rms[2])} | {_f(az, 3)} | "
                    f"{_f(100 * m.stated['horizontal_m'])} | {_f(100 * m.stated['vertical_m'])} | "
                    f"{_f(m.stated['heading_deg'], 3)} | {_f(100 * float(np.median(m.white_h_m[:, 0])))} | "
                    f"{_f(100 * float(np.median(m.white_h_m[:, 1])))} |"
                )
        lines += ["", *findings(r)]
        lines += [
            "",
            f"Seconds: simulate {_f(r.seconds['simulate'], 0)}, prior and survey {_f(r.seconds['survey'], 0)} (commit "
            f"{r.seconds['survey_commit']}), rigs, budgets and draws {_f(r.seconds['draws'], 0)}.",
        ]
    if len(done) > 1:
        lines += ["", *pooled(done)]
    return "\n".join(lines) + "\n"


def pooled(done: list[SiteResult]) -> list[str]:
    """Every row with budget links, pooled over the sites: the MC's RMS over all their draws (bootstrap
    interval over them) against the RMS over the sites of the budget; and the whole chain the same way."""
    out = [
        f"### Pooled over the {len(done)} sites",
        "",
        "MC: RMS over every site's draws (90 % bootstrap interval); budget: RMS over the sites of each one's budget.",
        "",
        "| rig | draws of | budget cm | MC RMS cm | 90 % | ratio | budget |",
        "|---|---|---:|---:|---|---:|---|",
    ]
    for rig in RIGS:
        for j, m0 in enumerate(done[0].results[rig]):
            if not m0.sources.links:
                continue
            ms = np.concatenate([r.results[rig][j].ms_drawn_cm2 for r in done])
            bud = math.sqrt(np.mean([link_rss(r.budgets[rig], m0.sources.links) ** 2 for r in done]))
            rms, (lo, hi) = math.sqrt(ms.mean()), bootstrap_rms(ms)
            out.append(
                f"| {rig} | {m0.sources.name} | {_f(bud)} | {_f(rms)} | {_f(lo)}-{_f(hi)} | {_f(rms / bud)} | "
                f"{verdict(rms, lo, hi, bud)} |"
            )
    out += [
        "",
        "| rig | budget total cm | MC as-is RMS cm | 90 % | ratio | budget |",
        "|---|---:|---:|---|---:|---|",
    ]
    for rig in RIGS:
        ms = np.concatenate([r.results[rig][0].ms_asis_cm2 for r in done])
        bud = math.sqrt(np.mean([r.budgets[rig].total_cm ** 2 for r in done]))
        rms, (lo, hi) = math.sqrt(ms.mean()), bootstrap_rms(ms)
        out.append(
            f"| {rig} | {_f(bud)} | {_f(rms)} | {_f(lo)}-{_f(hi)} | {_f(rms / bud)} | {verdict(rms, lo, hi, bud)} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=("tiny", "standard"))
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--draws", type=int, default=DRAWS)
    ap.add_argument("--work", type=Path, default=WORK)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--resurvey", action="store_true", help="Run the prior and the survey again (else cached)."
    )
    ap.add_argument("--dry-run", action="store_true", help="Print which sites are cached; measure nothing.")
    args = ap.parse_args()
    asked = [(scene, seed) for seed in args.seeds for scene in args.scenes]
    if args.dry_run:
        for scene, seed in asked:
            w = args.work / f"{scene}-{args.preset}-seed{seed}"
            print(
                f"{w}: site {'cached' if (w / 'site' / 'site.yaml').is_file() else 'to simulate'}, survey "
                f"{'cached' if (w / 'survey' / 'survey.json').is_file() else 'to run'}"
            )
        print(f"write {args.out}")
        return
    # Every draw's fit logs the level assumption (and a floor warning): once is enough, in the doc.
    logging.getLogger("inspect_cli.placement").setLevel(logging.ERROR)
    head = header()
    done = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for scene, seed in asked:
        w = args.work / f"{scene}-{args.preset}-seed{seed}"
        done.append(measure_site(w, scene, args.preset, seed, args.draws, args.resurvey))
        args.out.write_text(render(args, head, done, asked))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
