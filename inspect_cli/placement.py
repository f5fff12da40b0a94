"""The vehicle's placement in site coordinates from the cabin's GNSS: one ``T_site_vehicle`` per sweep.

The machine stands still during a sweep while the cabin swings, so the primary antenna draws a circle
arc about the swing axis and the dual-antenna heading turns with the swing. With the antenna's place
on the cabin (``T_cabin_gnss`` in the rig: origin at the primary antenna's phase centre, x along the
baseline towards the secondary antenna) and the swing readings interpolated to each fix, the fixes
and headings are fitted by least squares for the vehicle's position and grid azimuth; with the rig's
mount sigmas (:func:`placement_of` gives them) the antenna's lever arm x, y and heading offset are fitted
too, each with its prior (:mod:`placement_mount`: what the arc determines of them, and why the readings and
the fixes' slow error are modelled there).

What a swing cannot tell apart:

- the vehicle's azimuth and the swing encoder's offset enter every cabin sensor only as their sum,
  so the offset stays the rig's and the azimuth absorbs any error of it (the survey sees the sum only);
- the tilt of the swing axis shows only as a height wave of amplitude ``radius x tilt`` over the arc
  (2 m and 2 cm of height noise: ~0.6 deg), so the tilt is taken from site.yaml's ``T_site_vehicle``
  when it has one, else level is assumed and said.

RTK errors are correlated over minutes (multipath, the reference station's corrections), so the fixes
of one sweep do not average them down, but their white noise does: a fix's stated sigma holds both, and
the fixes' differences in time give the white part (:mod:`gnss_white`: their distance from the swing axis,
their heights about the model and their headings, none of which takes the swing readings). The placement's
horizontal and vertical sigma is ``sqrt(stated^2 - white^2)`` (what stays common to the sweep; the white part
taken out capped, :func:`gnss_white.white_taken`) with the fit's formal sigma at the white noise, the
heading's the azimuth's answer to the headings' common and white parts through the fit as it was solved
(:func:`gnss_sigma_parts`, :func:`heading_link`; the error budget takes the same figures). Checked against the spread of simulated tracks in tests/test_placement_budget.py and
tests/test_gnss_white.py; docs/calibration.md, "Error budget".

The fit uses the same swing readings that fix the survey's gauge (its poses are placed on every
frame's readings), so the readings' mean error turns the fitted azimuth and the survey's vehicle
frame by opposite amounts and cancels in the survey's site-coordinate output. The stated sigmas are
the GNSS's part only: against a *true* ``T_site_vehicle`` the fitted azimuth also carries that mean
error (about 2 deg / sqrt(frames) with the simulator's encoder: 0.5 deg on 12 frames, 0.17 deg on 140).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import DegenerateCaptureError, InputDataError
from .geometry import make_T, rot_z
from .georef import SiteCRS, tilt_deg, yaw_to_azimuth_deg
from .gnss_heading import without_heading_jumps
from .gnss_white import WHITE_CAP, capped, slow_part, white_noise
from .io.gnss import GnssFixes
from .placement_model import FIT, Fixes, antenna, fix_jacobian, index, residual_scatter, rotation, theta_of
from .placement_mount import FitAnswer, MountFit, MountPriors, fit_answer, fit_mount, mount_priors

log = logging.getLogger(__name__)

MIN_FIXES = 5
"""Fewer RTK-class fixes within the sweep than this cannot place it."""


@dataclass(frozen=True)
class Placement:
    """``T_site_vehicle`` of one sweep and how well it is known."""

    T_site_vehicle: np.ndarray
    """4x4; vehicle metres to site units (see :func:`site_from_vehicle`)."""
    sigma_horizontal_m: float
    sigma_vertical_m: float
    sigma_heading_deg: float
    source: str
    """``gnss`` or ``site.yaml``."""
    fixes_used: int
    fixes_dropped: dict
    """Reason -> count: ``not_rtk``, ``outside_sweep``."""
    residual_rms: dict
    """RMS of the fit's residuals: ``horizontal_m``, ``vertical_m``, ``heading_deg``."""
    level_assumed: bool
    """No tilt was measured: the vehicle's z axis is taken as the site's vertical."""
    sigma_parts: dict = field(default_factory=dict)
    """How the GNSS sigmas were found (:func:`gnss_sigma_parts`): the fixes' median ``stated`` sigma and its
    ``white`` part (the fixes' differences in time, :mod:`gnss_white`), ``horizontal_m`` and ``vertical_m`` (m)
    and ``heading_deg`` (deg; NaN without headings) each; empty for site.yaml."""
    heights: str = "as given"
    """What the placement's heights are: ``as given`` (site.yaml's matrix, or gnss.csv not marked), ``orthometric``
    (gnss.csv marked so, or made so with site.yaml's ``geoid_separation_m``) or ``ellipsoidal`` (warned)."""
    mount: dict = field(default_factory=dict)
    """The antenna mount as the fit took it (:func:`fit_placement`'s ``mount``; empty when it held the mount):
    ``fitted`` (the names of :data:`placement_model.MOUNT` it estimated), and for ``lever_x_m``, ``lever_y_m``
    and ``heading_offset_deg`` each the ``rig`` value, the ``fitted`` one, its ``prior_sigma`` and posterior
    ``sigma`` (equal where held); the fitted ``T_cabin_gnss`` (4x4) and what the error budget needs to redo the
    fit's linearisation (:meth:`placement_mount.MountFit.record`)."""

    def summary(self) -> dict:
        return {
            "source": self.source,
            "azimuth_deg": float(
                yaw_to_azimuth_deg(math.atan2(self.T_site_vehicle[1, 0], self.T_site_vehicle[0, 0]))
            ),
            "origin": [float(v) for v in self.T_site_vehicle[:3, 3]],
            "T_site_vehicle": np.asarray(self.T_site_vehicle, float).tolist(),
            "tilt_deg": tilt_deg(self.T_site_vehicle),
            "level_assumed": self.level_assumed,
            "sigma": {
                "horizontal_m": self.sigma_horizontal_m,
                "vertical_m": self.sigma_vertical_m,
                "heading_deg": self.sigma_heading_deg,
            },
            "sigma_parts": {k: dict(v) for k, v in self.sigma_parts.items()},
            "fixes_used": self.fixes_used,
            "heights": self.heights,
            "fixes_dropped": dict(self.fixes_dropped),
            "residual_rms": dict(self.residual_rms),
            **({"mount": mount_summary(self.mount)} if self.mount else {}),
        }


def mount_summary(mount: dict) -> dict:
    """survey.json's ``placement.mount``: Placement.mount with its arrays as lists."""
    return {k: (np.asarray(v, float).tolist() if isinstance(v, np.ndarray) else v) for k, v in mount.items()}


def units_scale(crs: SiteCRS | None) -> float:
    """Site units per metre (1 for metric CRSs and the vehicle frame)."""
    return 1.0 if crs is None else 1.0 / crs.metres_per_unit


def site_from_vehicle(T_site_vehicle: np.ndarray, p_vehicle_m: np.ndarray, crs: SiteCRS | None) -> np.ndarray:
    """Points ``(N, 3)`` from vehicle metres to site coordinates: scaled to the CRS's units, then placed (float64)."""
    p = np.asarray(p_vehicle_m, np.float64) * units_scale(crs)
    return p @ T_site_vehicle[:3, :3].T + T_site_vehicle[:3, 3]


def vehicle_from_site(T_site_vehicle: np.ndarray, p_site: np.ndarray, crs: SiteCRS | None) -> np.ndarray:
    """Inverse of :func:`site_from_vehicle`."""
    d = np.asarray(p_site, np.float64) - T_site_vehicle[:3, 3]
    return (d @ T_site_vehicle[:3, :3]) / units_scale(crs)


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def fitted_fixes(fixes: GnssFixes, t_sweep_s: np.ndarray, warn: bool = False) -> GnssFixes:
    """The fixes :func:`fit_placement` fits: RTK-class, inside the sweep (``t_sweep_s``'s span), with the
    headings that jump left out (:func:`gnss_heading.without_heading_jumps`, which says so when ``warn``).
    The error budget takes the same ones."""
    t = np.asarray(t_sweep_s, np.float64)
    use = fixes.subset((fixes.t_s >= t.min()) & (fixes.t_s <= t.max()) & fixes.rtk)
    return without_heading_jumps(use, warn=warn)


def fit_placement(
    fixes: GnssFixes,
    t_sweep_s: np.ndarray,
    swing_deg: np.ndarray,
    swing_offset_deg: float,
    T_cabin_gnss: np.ndarray,
    crs: SiteCRS | None,
    R_tilt: np.ndarray | None = None,
    mount: MountPriors | None = None,
    swing_sigma_deg: float = 0.0,
) -> Placement:
    """Fit ``T_site_vehicle`` to the fixes taken during the sweep, and with ``mount`` the antenna's mount too.

    Parameters
    ----------
    fixes : gnss.csv's fixes (site units).
    t_sweep_s, swing_deg : the sweep's frame times and swing readings (frames.csv), interpolated to the fixes.
    swing_offset_deg : the rig's swing encoder offset (added to every reading, as in the kinematics).
    T_cabin_gnss : 4x4, the antenna frame in the cabin frame, m.
    crs : the site CRS (its units); None for a metric frame.
    R_tilt : 3x3 roll and pitch of the vehicle (its yaw is ignored); None assumes level.
    mount : the mount's priors (:func:`placement_mount.mount_priors`): the lever arm's x, y and the heading
        offset are then fitted with the four numbers, each with a pseudo-observation at ``T_cabin_gnss``'s
        value and that sigma (0 holds one; :func:`placement_mount.fit_mount`). None holds the whole mount at
        ``T_cabin_gnss`` (the fit of four numbers, and ``Placement.mount`` empty).
    swing_sigma_deg : 1-sigma of one swing reading, with ``mount``: each frame's reading is corrected with
        that prior (0 takes the readings as exact).
    """
    from scipy.optimize import least_squares

    t = np.asarray(t_sweep_s, np.float64)
    inside = (fixes.t_s >= t.min()) & (fixes.t_s <= t.max())
    rtk = fixes.rtk
    dropped = {"not_rtk": int(np.sum(inside & ~rtk)), "outside_sweep": int(np.sum(~inside))}
    n_use = int(np.sum(inside & rtk))
    if dropped["not_rtk"]:
        log.warning(
            "%s: %d of %d fixes during the sweep are not RTK (%s) and are left out",
            fixes.path,
            dropped["not_rtk"],
            int(inside.sum()),
            ", ".join(sorted(set(np.asarray(fixes.fix)[inside & ~rtk].tolist()))),
        )
    if n_use < MIN_FIXES:
        raise DegenerateCaptureError(
            f"{fixes.path}: {n_use} RTK fixes during the sweep ({t.min():.2f}-{t.max():.2f} s); "
            f"at least {MIN_FIXES} are needed to place it (fixes outside the sweep: {dropped['outside_sweep']}, "
            f"not RTK: {dropped['not_rtk']})"
        )
    # A heading that jumps would turn the fitted azimuth by a share of the jump, silently. Judged on the
    # fixes the fit uses (a glitch of a float fix or outside the sweep is no concern of it); the error
    # budget takes the same fixes (fitted_fixes).
    use = fitted_fixes(fixes, t, warn=True)
    k = units_scale(crs)
    # Readings that wrap at 0/360 (or +-180) are unwrapped before interpolating between them.
    swing = np.degrees(np.unwrap(np.radians(np.asarray(swing_deg, np.float64))))
    theta = np.radians(np.interp(use.t_s, t, swing) + swing_offset_deg)
    R_vc = rot_z(theta)  # (N, 3, 3) cabin in vehicle
    a_v = np.einsum("nij,j->ni", R_vc, T_cabin_gnss[:3, 3]) * k  # antenna in the vehicle frame, site units
    x_v = np.einsum("nij,j->ni", R_vc, T_cabin_gnss[:3, 0])  # baseline direction
    level = R_tilt is None
    if level:
        R_t = np.eye(3)
    else:
        # Keep roll and pitch only: the yaw is what the fit finds.
        yaw = math.atan2(R_tilt[1, 0], R_tilt[0, 0])
        R_t = rot_z(-yaw) @ R_tilt
    has_h = np.isfinite(use.heading_deg)
    if not has_h.any() and np.ptp(theta) < math.radians(10):
        raise DegenerateCaptureError(
            f"{fixes.path}: no headings and the cabin swung only {math.degrees(np.ptp(theta)):.1f} deg: "
            "the vehicle's azimuth cannot be found from so short an arc"
        )

    def model(x):
        R = rot_z(x[3]) @ R_t
        p = a_v @ R.T + x[:3]
        d = x_v @ R.T
        az = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
        return p, az

    def res(x):
        p, az = model(x)
        r_p = ((p - use.enh) / use.sigma_enh).ravel()
        r_h = _wrap_deg(az[has_h] - use.heading_deg[has_h]) / use.sigma_heading_deg[has_h]
        return np.concatenate([r_p, r_h])

    # Start: the mean position minus the mean antenna offset; azimuth from the mean heading or the arc.
    if has_h.any():
        az0 = np.degrees(np.arctan2(x_v[has_h, 0], x_v[has_h, 1]))
        yaw0 = math.radians(
            float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(az0 - use.heading_deg[has_h]))))))
        )
    else:
        c = use.enh[:, :2] - use.enh[:, :2].mean(0)
        b = a_v[:, :2] - a_v[:, :2].mean(0)
        yaw0 = math.atan2(np.sum(b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]), np.sum(b * c))
    x0 = np.r_[use.enh.mean(0) - a_v.mean(0) @ (rot_z(yaw0) @ R_t).T, yaw0]
    sol = least_squares(res, x0, method="lm", x_scale=np.r_[1.0, 1.0, 1.0, 1e-3])
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise InputDataError(f"{fixes.path}: the placement fit did not converge ({sol.message})")
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError as err:
        raise DegenerateCaptureError(f"{fixes.path}: the fixes do not determine the placement") from err
    # Residuals larger than the stated sigmas (the swing readings' own noise moves the modelled antenna)
    # widen the formal covariance by the a-posteriori variance factor; never narrow it.
    dof = max(1, J.shape[0] - J.shape[1])
    cov *= max(1.0, float(np.sum(sol.fun**2)) / dof)
    p, az = model(sol.x)
    d = p - use.enh
    rms = {
        "horizontal_m": float(np.sqrt(np.mean(np.sum(d[:, :2] ** 2, 1)))) / k,
        "vertical_m": float(np.sqrt(np.mean(d[:, 2] ** 2))) / k,
        "heading_deg": float(np.sqrt(np.mean(_wrap_deg(az[has_h] - use.heading_deg[has_h]) ** 2)))
        if has_h.any()
        else float("nan"),
    }
    T = make_T(rot_z(sol.x[3]) @ R_t, sol.x[:3])
    f = Fixes(
        np.radians(np.interp(use.t_s, t, swing)),
        np.zeros(len(use)),
        use.sigma_enh,
        np.where(has_h, use.sigma_heading_deg, np.nan),
        k,
    )
    theta4 = theta_of(T, T_cabin_gnss, swing_offset_deg)
    parts = gnss_sigma_parts(use, f, theta4)
    s_h, s_v = parts["horizontal_m"], parts["vertical_m"]
    # Without headings the arc alone gives the azimuth: its formal sigma, widened as the fit's residuals say.
    s_az = parts["heading_deg"] if has_h.any() else math.degrees(math.sqrt(cov[3, 3]))
    if level:
        log.warning(
            "no tilt of the vehicle measured: level assumed (give T_site_vehicle's tilt in site.yaml)"
        )
    sigma_parts = {"stated": parts["stated"], "white": parts["white"]}
    held = Placement(T, s_h, s_v, s_az, "gnss", len(use), dropped, rms, level, sigma_parts)
    if mount is None:
        return held
    # The mount fit weighs the fixes by what the model cannot explain about the fit of four (its residual
    # scatter: the readings' misfit between frames included, which its per-frame corrections only partly
    # take up), not by the fixes' own white noise: exact fixes would otherwise be weighed as exact.
    # The headings' error common to the sweep is what of their stated sigma does not average (gnss_white).
    misfit = {
        "stated": {key: parts["stated"][key] for key in ("horizontal_m", "vertical_m")},
        "white": residual_scatter(theta4, f, use.enh),
        "common": {"heading_deg": slow_part(parts["stated"]["heading_deg"], parts["white"]["heading_deg"])},
    }
    mf = fit_mount(use, t, swing, theta4, T_cabin_gnss, k, mount, swing_sigma_deg, misfit)
    if not mf.free:
        return replace(held, mount=mf.record())
    return _mount_placement(held, mf, use, f, t, swing, swing_offset_deg, has_h)


def _mount_placement(
    held: Placement, mf: MountFit, use: GnssFixes, f_rig: Fixes, t, swing, swing_offset_deg: float, has_h
) -> Placement:
    """The placement of a fit with the mount (:func:`placement_mount.fit_mount`): its four numbers, their
    sigmas as the fit states them (the GNSS's part; the mount's is the error budget's mount links). The
    azimuth's from the headings through the mount fit's answer (:func:`heading_link`), linearised as the error
    budget linearises it (``f_rig``: the readings without the fit's corrections), so the two are one figure."""
    T = mf.T_site_vehicle
    f = replace(f_rig, swing_reading_rad=f_rig.swing_reading_rad + mf.swing_correction_rad)
    record = mf.record()
    answer = fit_answer(use, f_rig, theta_of(T, mf.T_cabin_gnss, swing_offset_deg), t, record)
    parts = gnss_sigma_parts(use, f, mf.theta, answer)
    s_az = parts["heading_deg"] if has_h.any() else math.degrees(math.sqrt(mf.cov_fixes[3, 3]))
    return replace(
        held,
        T_site_vehicle=T,
        sigma_horizontal_m=parts["horizontal_m"],
        sigma_vertical_m=parts["vertical_m"],
        sigma_heading_deg=s_az,
        residual_rms=mf.residual_rms,
        sigma_parts={"stated": parts["stated"], "white": parts["white"]},
        mount=record,
    )


def gnss_sigma_parts(use: GnssFixes, f: Fixes, theta: np.ndarray, answer: FitAnswer | None = None) -> dict:
    """The GNSS placement's horizontal (per axis), vertical (m) and heading (deg) 1-sigma, the white noise taken out.

    A fix's stated sigma covers its white noise and its slowly varying error (multipath, the
    corrections) together. The white part is measured from the fixes' differences in time
    (:func:`gnss_white.white_noise`: no swing reading enters, so their noise is not taken for the fixes'), and it
    averages out over the sweep's fixes: what stays is ``sqrt(stated^2 - white^2)``
    (:func:`gnss_white.slow_part`: the white part taken out capped at 0.9 of the stated sigma, none when
    unknown; why a cap: :func:`gnss_white.white_taken`), with the fit's formal sigma at the white noise
    measured. The heading's is the azimuth's part of :func:`heading_link`, the error budget's heading link:
    the fit's answer to an error common to every heading (the slow part) and to each heading's own (the white
    part), through the fit as it was solved (``answer``): with the mount fitted, the heading offset takes up a
    share of a common heading error (0.19 of it with the CAD priors on the standard sweep), which a figure of
    ``sqrt(formal^2 + slow^2)`` missed (survey.json stated 0.046 deg where the budget's link had 0.037).

    Parameters
    ----------
    use : the fixes the fit used (:func:`fitted_fixes`).
    f : the same as :class:`placement_model.Fixes` (swing readings at each fix, without the offset).
    theta : (11,) the fit's solution as :func:`placement_model.theta_of` gives it.
    answer : the fit linearised as it was solved (:func:`placement_mount.fit_answer`); None: the fit of four
        at ``theta`` and ``f``.

    Returns
    -------
    dict
        ``horizontal_m``, ``vertical_m``, ``heading_deg`` (NaN without headings) and the ``stated`` / ``white``
        figures behind them (each a dict of the same three keys).
    """
    k = f.units_per_m
    p, _ = antenna(theta, f)
    # The antenna circles the swing axis at its own height: on a tilted machine that centre is off the
    # vehicle origin by the mast's height times the tilt (3.1 m and 1 deg: 5.4 cm), which would put the arc's
    # centripetal change into the radial distance's differences at 1-2 Hz.
    centre = theta[:3] + k * rotation(theta) @ np.array([0.0, 0.0, theta[index("lever_z")]])
    white = white_noise(use, centre[:2], p[:, 2], k)
    has_h = np.isfinite(f.sigma_heading_deg)
    stated = {
        "horizontal_m": float(np.median(use.sigma_enh[:, :2])) / k,
        "vertical_m": float(np.median(use.sigma_enh[:, 2])) / k,
        "heading_deg": float(np.median(f.sigma_heading_deg[has_h])) if has_h.any() else float("nan"),
    }
    # The formal part with each fix's white noise as its weight (the swing readings' noise, which an
    # a-posteriori factor would also hold, is the error budget's swing links). Rows are normalised by
    # the stated sigmas: scaled by stated / white, they are at the white noise measured, capped or not (the
    # fit's answer to the noise there is; only what is taken out of the stated sigma is capped), so the
    # weights are as continuous in it as the slow part. Unknown (or none, noise-free fixes): at the stated.
    ratio = {
        key: stated[key] / white[key] if math.isfinite(white[key]) and white[key] > 0 else 1.0
        for key in stated
    }
    n = len(use)
    scale = np.r_[
        np.tile([ratio["horizontal_m"], ratio["horizontal_m"], ratio["vertical_m"]], n),
        np.full(int(has_h.sum()), ratio["heading_deg"]),
    ]
    Jx = fix_jacobian(theta, f)[:, list(FIT)] * scale[:, None]
    cov = np.linalg.inv(Jx.T @ Jx)
    formal2 = {
        "horizontal_m": (cov[0, 0] + cov[1, 1]) / 2 / k**2,
        "vertical_m": cov[2, 2] / k**2,
        "heading_deg": 0.0,  # in heading_link (below)
    }
    out = {}
    for key in formal2:
        if not math.isfinite(stated[key]):
            out[key] = float("nan")
            continue
        slow = slow_part(stated[key], white[key])
        if capped(stated[key], white[key]):
            # The fixes scatter about as much as (or more than) their stated sigma, or too few tell: the
            # receiver states its precision only, or is optimistic, and what does not average out cannot be told
            # from what does. The white part taken out stops at the cap (none when unknown).
            u, unit = (1.0, "deg") if key.endswith("_deg") else (100.0, "cm")
            log.warning(
                "GNSS fixes: their %s white noise (from their differences in time) is %s, their stated sigma "
                "%.3g %s: the placement sigma keeps %s (the receiver's figure may not cover its errors)",
                key.split("_")[0],
                f"{u * white[key]:.3g} {unit}"
                if math.isfinite(white[key])
                else "not measured (too few fixes)",
                u * stated[key],
                unit,
                f"{u * slow:.3g} {unit} of it as not averaging (the white part taken out capped at {WHITE_CAP:g} "
                "of the stated)"
                if math.isfinite(white[key])
                else "the stated one whole",
            )
        out[key] = math.sqrt(formal2[key] + slow**2)
    if math.isfinite(stated["heading_deg"]):
        answer = fit_answer(use, f, theta, (), {}) if answer is None else answer
        C = heading_link(answer, f, stated["heading_deg"], white["heading_deg"])
        out["heading_deg"] = math.degrees(math.sqrt(C[3, 3]))
    return {**out, "stated": stated, "white": white}


def heading_link(answer: FitAnswer, f: Fixes, stated_deg: float, white_deg: float) -> np.ndarray:
    """``(4, 4)`` covariance of the fitted dE, dN, dH (site units) and dyaw (rad) from the headings' errors: the
    error budget's GNSS heading link, and placement.py's azimuth sigma its dyaw's.

    The headings' stated sigma splits into the white part measured from their differences (``white_deg``,
    :mod:`gnss_white`), independent per heading, and an error common to the sweep
    (:func:`gnss_white.slow_part`), each carried through the fit's answer (``answer``: the fit of four, or the
    mount fit, where a common heading error is shared between the azimuth and the heading offset, and through
    the arc moves the origin a little). The white part at the one measured, capped or not (the fit's answer to
    the noise there); none when not measured (the stated sigma then common whole).
    """
    j = answer.J[:, index("heading_offset")]  # the headings' column: their azimuth, the positions untouched
    common = answer.through_fixes(j, f)
    each = answer.each_heading(j, f)
    w = white_deg if math.isfinite(white_deg) else 0.0
    return (
        np.outer(common, common) * math.radians(slow_part(stated_deg, white_deg)) ** 2
        + (each @ each.T) * math.radians(w) ** 2
    )


def placement_of(
    site, rig, t_s: np.ndarray | None = None, swing_deg: np.ndarray | None = None
) -> Placement | None:
    """The vehicle's placement for a site with a CRS (None for a vehicle-frame site).

    survey/gnss.csv wins when present (fitted with the rig's ``T_cabin_gnss`` against the swing readings
    ``t_s``/``swing_deg``, by default the sweep's frames.csv; the mount's lever arm x, y and heading offset
    fitted with the rig's sigmas as priors and its swing sigma for the readings); a disagreement with site.yaml's
    ``T_site_vehicle`` beyond the stated sigmas is a warning. Otherwise site.yaml's matrix is the
    placement, with its stated ``T_site_vehicle_sigma`` (NaN when not stated).
    """
    crs = site.site_crs
    if crs is None:
        return None
    where = site.root / "site.yaml"
    if not site.gnss_csv.is_file():
        if not site.T_site_vehicle_given:
            raise InputDataError(
                f"{where} gives crs {site.crs} but nothing places the vehicle in it: add T_site_vehicle "
                f"to site.yaml or the machine's GNSS fixes as {site.gnss_csv}"
            )
        s = site.T_site_vehicle_sigma or {}
        nan = float("nan")
        return Placement(
            site.T_site_vehicle,
            s.get("horizontal_m", nan),
            s.get("vertical_m", nan),
            s.get("heading_deg", nan),
            "site.yaml",
            0,
            {},
            {},
            level_assumed=False,
        )
    if "T_cabin_gnss" not in rig.transforms:
        raise InputDataError(
            f"{site.gnss_csv}: the rig '{rig.name}' has no T_cabin_gnss (the primary antenna's place on the "
            "cabin, x along the baseline); add it to rig.yaml or remove gnss.csv to use site.yaml's T_site_vehicle"
        )
    if t_s is None:
        from .io.tables import read_frames

        frames = read_frames(site.frames_csv, ())  # the readings only, whatever the cameras are called
        t_s, swing_deg = frames["timestamp_s"], frames["swing_deg"]
    tilted = site.T_site_vehicle_given and tilt_deg(site.T_site_vehicle) > 1e-9
    fixes, heights = placement_fixes(site, rig, crs)
    p = fit_placement(
        fixes,
        t_s,
        swing_deg,
        rig.arm.swing_offset_deg,
        rig.T("T_cabin_gnss"),
        crs,
        R_tilt=site.T_site_vehicle[:3, :3] if tilted else None,
        mount=mount_priors(rig),
        swing_sigma_deg=rig.joint_sigmas_deg[0],
    )
    p = replace(p, heights=heights)
    if site.T_site_vehicle_given:
        _compare(p, site, crs)
    return p


GNSS_ANTENNA = "gnss"
"""The antenna ``T_cabin_gnss`` places: the primary antenna of the cabin's dual-antenna receiver."""


def with_antenna_sigmas(fixes: GnssFixes, rig, crs: SiteCRS | None) -> GnssFixes:
    """The fixes with the sigmas the rig's antenna declares (rig.yaml v2 ``gnss.gnss``) instead of gnss.csv's.

    A sigma the antenna does not declare (None) keeps each fix's stated one; headings stay NaN where the
    receiver gave none. Sigmas are in metres in the rig and in site units in the fixes.
    """
    return with_antenna_sigmas_k(fixes, rig, units_scale(crs))


def with_antenna_sigmas_k(fixes: GnssFixes, rig, units_per_m: float) -> GnssFixes:
    """:func:`with_antenna_sigmas` for fixes in ``units_per_m`` site units per metre (the calibration's drive);
    ``rig`` None keeps the fixes' own sigmas."""
    a = None if rig is None else rig.gnss.get(GNSS_ANTENNA)
    if a is None or (a.horizontal_sigma_m, a.vertical_sigma_m, a.heading_sigma_deg) == (None, None, None):
        return fixes
    k = units_per_m
    sig = fixes.sigma_enh.copy()
    if a.horizontal_sigma_m is not None:
        sig[:, :2] = a.horizontal_sigma_m * k
    if a.vertical_sigma_m is not None:
        sig[:, 2] = a.vertical_sigma_m * k
    sh = fixes.sigma_heading_deg
    if a.heading_sigma_deg is not None:
        sh = np.where(np.isfinite(fixes.heading_deg), a.heading_sigma_deg, np.nan)
    return replace(fixes, sigma_enh=sig, sigma_heading_deg=sh)


def placement_fixes(site, rig, crs: SiteCRS) -> tuple[GnssFixes, str]:
    """survey/gnss.csv's fixes as the placement fits them, and what their heights are.

    Heights made orthometric where site.yaml says how (:func:`orthometric_fixes`), then the sigmas the
    rig's antenna declares (:func:`with_antenna_sigmas`); the error budget takes the same fixes.
    """
    from .io.gnss import read_gnss

    fixes, heights = orthometric_fixes(read_gnss(site.gnss_csv), site, crs)
    return with_antenna_sigmas(fixes, rig, crs), heights


def orthometric_fixes(fixes: GnssFixes, site, crs: SiteCRS) -> tuple[GnssFixes, str]:
    """gnss.csv's fixes with orthometric heights where site.yaml says how, and what the heights are.

    site.yaml's ``gnss.heights`` (written by ``inspect ingest``) marks gnss.csv's heights ``ellipsoidal`` or
    ``orthometric``. Ellipsoidal heights are made orthometric with the site's ``geoid_separation_m``
    (``H = h - N``); without it they stay ellipsoidal, which puts the survey tens of metres off an orthometric
    design, so that is a warning naming the key to add. Unmarked heights are taken as given (the simulator's
    and a hand-written gnss.csv are in the design's datum).
    """
    g = site.meta.get("gnss") if isinstance(site.meta, dict) else None
    marked = g.get("heights") if isinstance(g, dict) else None
    if marked != "ellipsoidal":
        return fixes, (marked if marked == "orthometric" else "as given")
    where = site.root / "site.yaml"
    if site.geoid_separation_m is None:
        log.warning(
            "%s: the heights are ellipsoidal (%s gnss.heights) and the site states no geoid_separation_m: "
            "the survey's heights stay ellipsoidal, typically 20-60 m off an orthometric design; add the geoid "
            "separation N of the site (orthometric = ellipsoidal - N) to %s",
            site.gnss_csv,
            where,
            where,
        )
        return fixes, "ellipsoidal"
    N = site.geoid_separation_m / crs.metres_per_vertical_unit
    log.info(
        "%s: ellipsoidal heights made orthometric with geoid_separation_m %.3f m (%s)",
        site.gnss_csv,
        site.geoid_separation_m,
        where,
    )
    enh = fixes.enh.copy()
    enh[:, 2] -= N
    return replace(fixes, enh=enh), "orthometric"


def _compare(p: Placement, site, crs: SiteCRS) -> None:
    """Warn when gnss.csv's placement and site.yaml's differ beyond their combined sigmas (3 sigma)."""
    T0, T1 = site.T_site_vehicle, p.T_site_vehicle
    s = site.T_site_vehicle_sigma or {}
    d_h = float(np.hypot(*(T1[:2, 3] - T0[:2, 3]))) * crs.metres_per_unit
    d_v = abs(float(T1[2, 3] - T0[2, 3])) * crs.metres_per_vertical_unit
    d_az = abs(
        float(_wrap_deg(math.degrees(math.atan2(T1[1, 0], T1[0, 0]) - math.atan2(T0[1, 0], T0[0, 0]))))
    )
    for what, d, mine, theirs, unit in (
        ("horizontal", d_h, p.sigma_horizontal_m, s.get("horizontal_m"), "m"),
        ("vertical", d_v, p.sigma_vertical_m, s.get("vertical_m"), "m"),
        ("heading", d_az, p.sigma_heading_deg, s.get("heading_deg"), "deg"),
    ):
        if theirs is None:
            continue
        bound = 3 * math.hypot(mine, theirs)
        if d > bound:
            log.warning(
                "GNSS placement and site.yaml's T_site_vehicle differ by %.3g %s %s (3 sigma: %.3g %s); "
                "using the GNSS (%s)",
                d,
                unit,
                what,
                bound,
                unit,
                site.gnss_csv,
            )
