"""The placement chain's error budget: each link's share of the as-is elevation error over the ROI.

A survey's shape comes from the images; where it sits (its gauge) comes from the joint readings through
the calibrated chain, and in site coordinates from the GNSS placement. Every link of that chain is a
small rigid motion of the whole surveyed surface, which changes the elevation of a cell at ``p`` with
slope ``g`` by ``dz = t_z + (w x (p - c))_z - g . (t_xy + (w x (p - c))_xy)``
(:func:`placement_model.elevation_change`). Each link is written as a 10x10 covariance over one basis
of such motions: the survey's own gauge ``[w, rho]`` (vehicle frame, about its origin; what
``ba.settle_gauge`` settles on) and the GNSS fit's ``[dE, dN, dH, dyaw]`` (site frame, about the
vehicle origin). So a link that moves both (a swing reading's error, which places the survey and
enters the fit) is propagated with its correlation, and the swing encoder's mean error cancels in site
coordinates as placement.py says.

- The survey's gauge: ``ba.settle_gauge`` puts the sweep where the pose priors put it, a common left
  perturbation ``G = H^-1 sum_k info_k e_k`` (``info_k`` the inverse of frame k's pose-prior covariance,
  ``e_k`` the error of its predicted pose). A sensor's error enters ``e_k`` through the joint
  Jacobian; a mount's error through the adjoint of the link it rides on.
- The GNSS fit: linearised at its solution (:mod:`placement_model`), an error ``n`` of what it holds
  fixed (the antenna's height, the clock; the whole mount and the readings when it held them) moves the
  fitted four by ``-(Jx' Jx)^-1 Jx' Jn n``. What it estimated with a prior (the lever arm x, y and the
  heading offset, each frame's swing reading: :mod:`placement_mount`) it answers through that prior,
  ``A^-1 P n`` (``A`` its whitened normal matrix, ``P`` the priors' information): a full 4-vector per link,
  so the fit's trade of the mount against the position and the azimuth stays inside the link, and the
  links are independent sources.

The links, their sigmas and where each comes from are :class:`BudgetAssumptions` (the assumed ones,
each with its reason) and the rig's and placement's own figures (docs/calibration.md, "Error budget").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..georef import SiteCRS
from ..gnss_white import WHITE_CAP, capped, slow_part, white_taken
from ..io.dem import Dem
from ..io.gnss import GnssFixes
from ..kinematics import T_vehicle_sensor, joints_from_readings, link_poses
from ..placement import Placement, fitted_fixes, heading_link, units_scale
from ..placement_model import (
    CAD_HEADING_OFFSET_DEG,
    CAD_LEVER_ARM_M,
    FIT,
    PARAMETERS,
    Fixes,
    elevation_change,
    index,
    theta_of,
)
from ..placement_mount import fit_answer, interp_weights, mount_priors
from ..rig import DEFAULT_JOINT_SENSORS, JOINTS
from .ba.gauge import pose_delta, pose_prior_covariance
from .mount_check.motion import CAD_CABIN_LEVEL_RAD, CAD_CABIN_XY_M, CAD_MOUNT_DEG, CAD_MOUNT_M, is_refined


@dataclass(frozen=True)
class BudgetAssumptions:
    """The sigmas the budget assumes where nothing measured or calibrated states one (docs/calibration.md)."""

    sync_s: float = 0.05
    """GNSS-to-camera clock offset: fixes time-stamped on arrival at the host, not by a PPS line (tens of ms);
    times the swing rate it is a heading error (50 ms at 2 deg/s: 0.1 deg)."""
    swing_sigma_deg: float = 2.0
    """Swing encoder error per reading (the paper's 2 deg; ``ba.pose_prior_covariance``'s)."""
    boom_sigma_deg: float = 0.1
    """Boom IMU error per reading (the paper's 0.1 deg; ``ba.pose_prior_covariance``'s)."""
    pose_floor_deg: float = 0.05
    """Isotropic floor of each pose prior, rotation (boom vibration, mount play; ``ba.pose_prior_covariance``'s)."""
    pose_floor_m: float = 0.002
    """The same, translation."""
    swing_offset_deg: float = 0.3
    """Swing encoder zero against the tracks, set at assembly by eye and never calibrated (CAD)."""
    antenna_lever_arm_m: float = CAD_LEVER_ARM_M
    """Primary antenna's place on the cabin, per axis, from the drawings (CAD; a tape check is ~1 cm)."""
    antenna_heading_offset_deg: float = CAD_HEADING_OFFSET_DEG
    """Baseline direction on the cabin from the drawings: 1 cm across a 1.8 m baseline is 0.3 deg (CAD)."""
    cabin_level_deg: float = math.degrees(CAD_CABIN_LEVEL_RAD)
    """Cabin frame's roll and pitch from the ground plane the cabin LiDAR sees (s2v), when the rig states none."""
    cabin_height_m: float = 0.005
    """Cabin frame's height above that ground plane (s2v), when the rig states none."""
    cabin_yaw_deg: float = 1.0
    """Cabin frame's yaw: the boom axis's azimuth kept at its CAD value (s2v's gauge), when the rig states none."""
    cabin_xy_m: float = CAD_CABIN_XY_M
    """Cabin LiDAR's x, y on the cabin kept at CAD (s2v's gauge), when the rig states none."""
    camera_mount_deg: float = CAD_MOUNT_DEG
    """An uncalibrated (CAD) camera mount on the boom, rotation (the simulator's CAD error)."""
    camera_mount_m: float = CAD_MOUNT_M
    """The same, translation."""
    tilt_deg: float = 0.1
    """A tilt given in site.yaml, per axis: an inclinometer-class reading of the machine's roll and pitch."""


@dataclass(frozen=True)
class BudgetLink:
    """One link's share of the elevation error."""

    name: str
    """What the link is, e.g. ``GNSS heading``."""
    sigma: float | None
    """1-sigma of the link's parameter, in ``unit`` (None: not stated, left out of the total)."""
    unit: str
    """Unit of ``sigma``, e.g. ``m``, ``deg``, ``deg per reading``, ``s``."""
    source: str
    """``measured``, ``calibrated``, ``assumed CAD``, ``assumed``, ``truth`` (a simulator's true rig), or for the
    antenna mount ``fitted (sweep); ...`` (the GNSS fit estimated it, with the prior's source after the ``;``)."""
    rms_cm: float
    """RMS over the ROI's cells of the elevation error it causes (1-sigma), cm."""
    bias_cm: float
    """The part common to every cell (the ROI mean's 1-sigma), cm."""
    varying_cm: float
    """The part that varies over the ROI, ``sqrt(rms^2 - bias^2)``, cm."""
    nonplanar_cm: float = float("nan")
    """The part no plane over the DEM takes up (an offset and two tilts, what control points fit): the RMS
    over the cells of what is left of the link's elevation change once its best plane is taken out, cm."""
    note: str = ""
    """Why the sigma is what it is, or what the link does here."""


@dataclass(frozen=True)
class PlacementBudget:
    """The error budget of one survey's placement chain."""

    links: tuple[BudgetLink, ...]
    total_cm: float
    """Root-sum-square of the links' RMS (they are independent), cm."""
    coordinates: str
    """``site`` or ``vehicle``: the frame the survey was written in."""
    placement_applicable: bool
    """False for a vehicle-frame survey: only the calibration and joint-reading links apply."""
    placement_source: str | None
    """``gnss``, ``site.yaml`` or None."""
    cells: int
    """ROI cells the RMS is taken over (the DEM's valid cells)."""
    nonplanar_cm: float = float("nan")
    """Root-sum-square of the links' ``nonplanar_cm``: what a placement corrected to control points keeps."""

    @property
    def largest(self) -> BudgetLink:
        return max(self.links, key=lambda ln: ln.rms_cm)

    def summary(self) -> dict:
        """survey.json's ``placement_budget``."""
        return {
            "total_cm": round(self.total_cm, 4),
            "coordinates": self.coordinates,
            "placement_applicable": self.placement_applicable,
            "placement": self.placement_source or "not applicable (vehicle frame)",
            "cells": self.cells,
            "nonplanar_cm": round(self.nonplanar_cm, 4),
            "largest": self.largest.name,
            "links": [
                {
                    **{
                        k: v
                        for k, v in asdict(ln).items()
                        if k not in ("rms_cm", "bias_cm", "varying_cm", "nonplanar_cm")
                    },
                    "elevation_rms_cm": round(ln.rms_cm, 4),
                    "bias_cm": round(ln.bias_cm, 4),
                    "varying_cm": round(ln.varying_cm, 4),
                    "nonplanar_cm": round(ln.nonplanar_cm, 4),
                }
                for ln in self.links
            ],
        }


def _joint_jacobian(rig, readings_deg: np.ndarray, step_deg: float = 1e-3) -> np.ndarray:
    """``(F, 6, 4)`` left-perturbation change of each frame's ``T_vehicle_left`` per degree of each reading
    (as ``ba.pose_prior_covariance`` takes it)."""

    def pose(r):
        return T_vehicle_sensor(rig, joints_from_readings(rig, *r.T), "left")

    T0 = pose(readings_deg)
    J = np.zeros((len(readings_deg), 6, 4))
    for j in range(4):  # four joints, each for every frame at once
        e = np.zeros(4)
        e[j] = step_deg
        J[:, :, j] = (pose_delta(pose(readings_deg + e), T0) - pose_delta(pose(readings_deg - e), T0)) / (
            2 * step_deg
        )
    return J


def _adjoint(T: np.ndarray) -> np.ndarray:
    """``(F, 6, 6)``: a left perturbation ``[w, rho]`` in a link's frame to the vehicle frame."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    A = np.zeros((len(T), 6, 6))
    A[:, :3, :3] = R
    A[:, 3:, 3:] = R
    A[:, 3:, :3] = np.cross(t[:, :, None], R, axisa=1, axisb=1, axisc=1)  # [t]x R
    return A


@dataclass(frozen=True)
class _Gauge:
    """How the survey's gauge answers per-frame pose errors: ``G = sum_k W_k e_k``."""

    W: np.ndarray
    """(F, 6, 6) ``H^-1 info_k``."""
    J: np.ndarray
    """(F, 6, 4) joint Jacobians per degree."""
    T_cabin: np.ndarray
    """(F, 4, 4) ``T_vehicle_cabin``."""
    T_boom: np.ndarray
    """(F, 4, 4) ``T_vehicle_boom``."""


def joint_sigmas(rig, a: BudgetAssumptions) -> tuple[tuple[float, ...], tuple[str, ...]]:
    """1-sigma per reading of the swing, boom, stick and bucket sensors, deg, and where each comes from.

    A joint sensor the rig declares (rig.yaml v2 ``joint_sensors``) gives its ``sigma_deg`` (``rig``);
    a rig that declares none (version 1, or the defaults written back) takes the assumption
    (``swing_sigma_deg``, ``boom_sigma_deg`` for the three arm joints: ``assumed``). The survey's pose
    priors take the same figures (``Rig.joint_sigmas_deg``, whose defaults are these assumptions').
    """
    fallback = (a.swing_sigma_deg, a.boom_sigma_deg, a.boom_sigma_deg, a.boom_sigma_deg)
    declared: dict[str, float] = {}
    for j in rig.joint_sensors.values():
        if j not in DEFAULT_JOINT_SENSORS:
            declared.setdefault(j.joint, float(j.sigma_deg))
    sig = tuple(declared.get(n, d) for n, d in zip(JOINTS, fallback, strict=True))
    src = tuple("rig" if n in declared else "assumed" for n in JOINTS)
    return sig, src


def _gauge(rig, readings_deg: np.ndarray, a: BudgetAssumptions) -> _Gauge:
    sig = joint_sigmas(rig, a)[0]
    cov = pose_prior_covariance(rig, readings_deg, sig, a.pose_floor_deg, a.pose_floor_m)
    info = np.linalg.inv(cov)
    W = np.linalg.solve(info.sum(0), info)  # H^-1 info_k, (F, 6, 6)
    links = link_poses(rig, joints_from_readings(rig, *readings_deg.T))
    return _Gauge(W, _joint_jacobian(rig, readings_deg), links["cabin"], links["boom"])


@dataclass(frozen=True)
class _Fit:
    """How the GNSS fit answers what it holds fixed, per unit of each (rows: dE, dN, dH site units, dyaw rad)."""

    lever: np.ndarray
    """(4, 3) per metre of lever arm x, y, z."""
    heading_offset: np.ndarray
    """(4,) per rad of the baseline's heading offset."""
    swing_offset: np.ndarray
    """(4,) per rad of the swing offset."""
    frames: np.ndarray
    """(4, F) per rad of each frame's swing reading."""
    sync: np.ndarray
    """(4,) per second of the fixes' clock offset."""
    heading: np.ndarray | None
    """(4, 4) covariance (site units, rad) from the headings' errors (:func:`placement.heading_link`); None
    without headings or a stated sigma for them."""
    fitted: dict
    """Mount parameter name -> (prior, posterior) 1-sigma (m, rad) of what the fit estimated with a prior
    (``lever`` and ``heading_offset`` above are then its answer to the prior's error); empty: the mount held."""


def _white_note(what: str, stated: float, white: float, unit: str, digits: int, how: str) -> str:
    """A GNSS link's note: the stated sigma, its white part and what of it was taken out (:mod:`gnss_white`)."""
    st, wh = f"{stated:.{digits}f} {unit}", f"{white:.{digits}f} {unit}"
    if not np.isfinite(white):
        return f"{what} state {st}; their white noise not measured: the stated kept whole"
    if capped(stated, white):
        return (
            f"{what} state {st}, white noise {wh} ({how}): not told from the rest, the white part taken out "
            f"capped at {WHITE_CAP:g} of the stated ({white_taken(stated, white):.{digits}f} {unit})"
        )
    return f"{what} state {st}, {wh} of it white noise ({how}), which averages out over the sweep"


def _fit_inputs(placement: Placement, fixes, t_s, swing_deg, rig, crs):
    """The fixes the fit used (:func:`placement.fitted_fixes`: RTK, inside the sweep, the headings that jump
    left out) as :class:`placement_model.Fixes`, with its solution's parameter vector and the swing readings
    (unwrapped, deg)."""
    t = np.asarray(t_s, np.float64)
    use = fitted_fixes(fixes, t)
    sw = np.degrees(np.unwrap(np.radians(np.asarray(swing_deg, np.float64))))
    f = Fixes(
        np.radians(np.interp(use.t_s, t, sw)),
        np.zeros(len(use)),
        use.sigma_enh,
        np.where(np.isfinite(use.heading_deg), use.sigma_heading_deg, np.nan),
        units_scale(crs),
    )
    mount = placement.mount or {}
    T_cg = mount["T_cabin_gnss"] if mount.get("fitted") else rig.T("T_cabin_gnss")
    theta = theta_of(placement.T_site_vehicle, np.asarray(T_cg, np.float64), rig.arm.swing_offset_deg)
    return use, f, theta, sw


def _fit_response(placement: Placement, fixes, t_s, swing_deg, rig, crs) -> _Fit:
    """The GNSS fit linearised at its solution, with the fixes the fit used (RTK, inside the sweep).

    A fit that estimated the mount (``placement.mount``) is linearised as it was solved
    (:func:`placement_mount.fit_answer`: the fixes whitened, the mount and each frame's reading with their
    priors): an error of what it estimated enters through its prior, ``A^-1 P``; the rest through the fixes.
    """
    t = np.asarray(t_s, np.float64)
    use, f, theta, sw = _fit_inputs(placement, fixes, t_s, swing_deg, rig, crs)
    tf = use.t_s
    mount = placement.mount or {}
    answer = fit_answer(use, f, theta, t, mount)
    J = answer.J
    # Each residual row belongs to one fix: positions 3 per fix, then the fixes with a heading.
    has_h = np.isfinite(f.sigma_heading_deg)
    row_fix = np.r_[np.repeat(np.arange(len(tf)), 3), np.flatnonzero(has_h)]
    Wi = interp_weights(t, tf)  # the fit's np.interp of the frames' readings at each fix
    j_off = J[:, index("swing_offset")]
    rate = np.interp(tf, t, np.gradient(np.radians(sw), t))  # rad/s at each fix
    lever = [index("lever_x"), index("lever_y"), index("lever_z")]
    free = [index(n) for n in mount.get("fitted", ())]
    gs = placement.sigma_parts or {}
    st = gs.get("stated", {}).get("heading_deg", np.nan)
    # The heading link: placement.py's own (placement.heading_link), so survey.json's azimuth sigma is its figure.
    heading = heading_link(answer, f, st, gs["white"].get("heading_deg", np.nan)) if np.isfinite(st) else None

    def through_fixes(cols):
        return answer.through_fixes(cols, f)

    if not free:
        return _Fit(
            lever=through_fixes(J[:, lever]),
            heading_offset=through_fixes(J[:, index("heading_offset")]),
            swing_offset=through_fixes(j_off),
            frames=through_fixes(j_off[:, None] * Wi[row_fix]),
            sync=through_fixes(j_off * rate[row_fix]),
            heading=heading,
            fitted={},
        )
    key = {"lever_x": "lever_x_m", "lever_y": "lever_y_m", "heading_offset": "heading_offset_deg"}
    prior = {}
    for i in free:
        rec = mount[key[PARAMETERS[i]]]
        to = math.radians if PARAMETERS[i] == "heading_offset" else float
        prior[PARAMETERS[i]] = (to(rec["prior_sigma"]), to(rec["sigma"]))
    s_sw = float(mount["swing_sigma_deg"])
    col = {i: len(FIT) + n for n, i in enumerate(free)}
    lev = np.stack(
        [answer.through_prior(col[i]) if i in col else through_fixes(J[:, i]) for i in lever], axis=1
    )
    h = index("heading_offset")
    first = len(FIT) + len(free)
    frames = (
        answer.Ai[: len(FIT), first:] * answer.P[first:]
        if s_sw > 0
        else through_fixes(j_off[:, None] * Wi[row_fix])
    )
    return _Fit(
        lever=lev,
        heading_offset=answer.through_prior(col[h]) if h in col else through_fixes(J[:, h]),
        swing_offset=through_fixes(j_off),
        frames=frames,
        sync=through_fixes(j_off * rate[row_fix]),
        heading=heading,
        fitted=prior,
    )


def _cov(vectors: np.ndarray, sigmas) -> np.ndarray:
    """``sum_i s_i^2 v_i v_i'`` for rows ``v_i`` (n, 10) of the basis."""
    v = np.atleast_2d(vectors)
    s2 = np.broadcast_to(np.asarray(sigmas, np.float64) ** 2, (len(v),))
    return np.einsum("i,ij,ik->jk", s2, v, v)


def _g(G6: np.ndarray) -> np.ndarray:
    """A survey-gauge 6-vector (or (n, 6) rows) as rows of the 10-basis."""
    G6 = np.atleast_2d(G6)
    return np.c_[G6, np.zeros((len(G6), 4))]


def _p(P4: np.ndarray) -> np.ndarray:
    """A fit 4-vector (or (n, 4) rows) as rows of the 10-basis."""
    P4 = np.atleast_2d(P4)
    return np.c_[np.zeros((len(P4), 6)), P4]


def _basis_dz(dem: Dem, placement: Placement | None, crs) -> tuple[np.ndarray, np.ndarray]:
    """``(10, N)`` elevation change (cm) of the DEM's valid cells per unit of each basis motion, and the mask."""
    z = dem.elevation
    ok = np.isfinite(z)
    X, Y = dem.grid.centers()
    c = dem.grid.cell_m
    # Rows run north to south (Grid.centers): dz/dy is minus the gradient along the rows.
    gy, gx = np.gradient(z, c)
    gy = -gy
    plane = (
        np.linalg.lstsq(np.c_[X[ok], Y[ok], np.ones(ok.sum())], z[ok], rcond=None)[0]
        if ok.sum() >= 3
        else np.zeros(3)
    )
    bad = ~(np.isfinite(gx) & np.isfinite(gy))
    gx = np.where(bad, plane[0], gx)
    gy = np.where(bad, plane[1], gy)
    p = np.c_[X[ok], Y[ok], z[ok]]
    g = np.c_[gx[ok], gy[ok]]
    if placement is None:
        R, k, o, cm = np.eye(3), 1.0, np.zeros(3), 100.0
    else:
        T = placement.T_site_vehicle
        R, k, o = T[:3, :3], units_scale(crs), T[:3, 3]
        cm = 100.0 * crs.metres_per_vertical_unit
    e = np.eye(3)
    zero = np.zeros((3, 3))
    omega = np.r_[(R @ e).T, zero, zero, [[0, 0, 1.0]]]
    t = np.r_[zero, (k * R @ e).T, e, [[0, 0, 0.0]]]
    return elevation_change(p, g, omega, o, t) * cm, ok


def _stats(C: np.ndarray, B: np.ndarray, B_np: np.ndarray) -> tuple[float, float, float, float]:
    """RMS, mean (bias), varying and non-planar part (cm) over the cells of a link of covariance ``C`` (10, 10);
    ``B_np``: ``B`` less its best plane over the cells (:func:`_less_planes`)."""
    if B.shape[1] == 0:
        return (float("nan"),) * 4
    var = np.einsum("in,ij,jn->n", B, C, B)
    rms = math.sqrt(max(float(var.mean()), 0.0))
    m = B.mean(1)
    bias = math.sqrt(max(float(m @ C @ m), 0.0))
    nonplanar = math.sqrt(max(float(np.einsum("in,ij,jn->n", B_np, C, B_np).mean()), 0.0))
    return rms, bias, math.sqrt(max(rms**2 - bias**2, 0.0)), nonplanar


def _less_planes(B: np.ndarray, dem: Dem, ok: np.ndarray) -> np.ndarray:
    """``B`` (10, N) with each row's least-squares plane over the cells (1, x, y) taken out: the elevation change
    a correction of offset and tilts (control points) leaves."""
    X, Y = dem.grid.centers()
    A = np.c_[np.ones(int(ok.sum())), X[ok] - X[ok].mean(), Y[ok] - Y[ok].mean()]
    if B.shape[1] < 3:
        return np.zeros_like(B)
    Q, _ = np.linalg.qr(A)
    return B - (B @ Q) @ Q.T


def _truth_rig(rig) -> bool:
    """The simulator's true rig: its gauge values are exact, not CAD."""
    return rig.boom_joint.source == "truth"


def _diag_sigmas(tr, defaults: np.ndarray) -> tuple[np.ndarray, str]:
    """A transform's 6 per-component sigmas (rad, m) from its covariance, else ``defaults``; and their origin."""
    if tr is not None and tr.covariance is not None:
        return np.sqrt(np.clip(np.diag(np.asarray(tr.covariance)), 0, None)), "rig"
    return defaults, "assumed"


def placement_budget(
    rig,
    readings_deg: np.ndarray,
    t_s: np.ndarray,
    dem: Dem,
    placement: Placement | None = None,
    crs: SiteCRS | None = None,
    fixes: GnssFixes | None = None,
    gauge_frames: np.ndarray | None = None,
    assumptions: BudgetAssumptions = BudgetAssumptions(),
) -> PlacementBudget:
    """Every link's elevation error over the DEM's cells, and their root-sum-square.

    Parameters
    ----------
    rig : the rig the survey used (its covariances where it states them).
    readings_deg, t_s : (F, 4) joint readings and (F,) times of every frame of the sweep (they fix its gauge).
    dem : the survey's DEM in the frame it was written in (site coordinates when ``placement`` is given).
    placement : the vehicle's placement (None: a vehicle-frame survey, the placement links do not apply).
    crs : the site CRS (with ``placement``).
    fixes : gnss.csv's fixes when the placement is the GNSS fit's (its response to the mount, the
        readings and the clock); None otherwise.
    gauge_frames : the frames whose readings fix the survey's gauge (None: all, as
        ``adjustment.place_sweep``; the single-view survey: its pair).
    assumptions : the sigmas assumed where nothing states one.
    """
    a = assumptions
    r = np.atleast_2d(np.asarray(readings_deg, np.float64))
    B, ok = _basis_dz(dem, placement, crs)
    B_np = _less_planes(B, dem, ok)
    used = np.arange(len(r)) if gauge_frames is None else np.asarray(gauge_frames)
    gauge = _gauge(rig, r[used], a)
    W, J = gauge.W, gauge.J
    gnss = placement is not None and placement.source == "gnss" and fixes is not None
    fit = _fit_response(placement, fixes, t_s, r[:, 0], rig, crs) if gnss else None
    truth = _truth_rig(rig)
    rad = math.radians
    links: list[BudgetLink] = []

    def add(name, sigma, unit, source, C, note=""):
        rms, bias, var, npl = _stats(C, B, B_np) if sigma is not None else (float("nan"),) * 4
        links.append(BudgetLink(name, sigma, unit, source, rms, bias, var, npl, note))

    k = units_scale(crs) if placement is not None else 1.0
    if placement is not None:
        src = "measured" if placement.source == "gnss" else "stated (site.yaml)"
        s_h, s_v = placement.sigma_horizontal_m, placement.sigma_vertical_m
        notes = {}
        gs = placement.sigma_parts
        heading_C = None
        if fit is not None and gs:
            # placement.py's own figure (gnss_sigma_parts): the budget and survey.json's placement agree.
            for key, what in (("horizontal_m", "horizontal"), ("vertical_m", "vertical")):
                st_k, wh_k = gs["stated"][key], gs["white"][key]
                notes[what] = _white_note("fixes", st_k, wh_k, "m", 4, "their differences in time")
            st, wh = gs["stated"].get("heading_deg", np.nan), gs["white"].get("heading_deg", np.nan)
            if fit.heading is not None:
                # Through the fit, as its other links: a heading error common to the sweep turns the azimuth
                # and, through the arc, shifts the origin; the white part per heading averages out
                # (placement.heading_link: survey.json's azimuth sigma is this link's).
                slow = slow_part(st, wh)
                heading_C = np.zeros((10, 10))
                heading_C[6:, 6:] = fit.heading
                notes["heading"] = (
                    _white_note("headings", st, wh, "deg", 3, "their third differences")
                    + f"; the {slow:.3f} deg common to the sweep through the fit's answer (its azimuth, and its "
                    "origin through the arc)"
                )
        for name, s, unit, rows in (
            ("GNSS placement, horizontal", s_h, "m per axis", [[1, 0, 0, 0], [0, 1, 0, 0]]),
            ("GNSS placement, vertical", s_v, "m", [[0, 0, 1, 0]]),
            ("GNSS placement, heading", placement.sigma_heading_deg, "deg", [[0, 0, 0, 1]]),
        ):
            name = (
                name if placement.source == "gnss" else name.replace("GNSS placement", "site.yaml placement")
            )
            if not np.isfinite(s):
                add(name, None, unit, "not stated", None, "site.yaml states no T_site_vehicle_sigma")
                continue
            scale = rad(s) if unit == "deg" else s * k
            C = _cov(_p(np.array(rows, float)), scale)
            if unit == "deg" and heading_C is not None:
                # Its sigma is its azimuth's, which placement.py states (the same heading_link at the same
                # linearisation: equal, tests/test_gnss_white.py).
                C, s = heading_C, math.degrees(math.sqrt(heading_C[9, 9]))
            add(name, float(s), unit, src, C, notes.get(name.split(", ")[-1], ""))
        R = placement.T_site_vehicle[:3, :3]
        tilt = _g(np.c_[R.T[:2], np.zeros((2, 3))])  # turns about the site's horizontal axes
        if placement.level_assumed:
            add(
                "tilt",
                None,
                "deg",
                "not measured",
                None,
                "level assumed: a tilt of x deg moves a cell at d m from the vehicle by d x tan(x)",
            )
        else:
            add(
                "tilt", a.tilt_deg, "deg per axis", "assumed", _cov(tilt, rad(a.tilt_deg)), "site.yaml's tilt"
            )
    if fit is not None:
        # The rig's sigmas, labelled by what calibrated each (`calibrate placement` writes what it did not
        # calibrate at its CAD sigma); a fit that estimated a part used its own prior, recorded in the placement.
        mp = mount_priors(rig, a.antenna_lever_arm_m, a.antenna_heading_offset_deg)
        s_axes = np.array([mp.lever_x_m, mp.lever_y_m, mp.lever_z_m])
        post = s_axes.copy()
        for j, name in enumerate(("lever_x", "lever_y")):
            if name in fit.fitted:
                s_axes[j], post[j] = fit.fitted[name]
        s_hoff = post_hoff = mp.heading_offset_deg
        if "heading_offset" in fit.fitted:
            s_hoff, post_hoff = (math.degrees(v) for v in fit.fitted["heading_offset"])
        axes = ", ".join(f"{100 * v:.2g}" for v in s_axes)
        if {"lever_x", "lever_y"} & set(fit.fitted):
            lever_src = f"fitted (sweep); height {mp.lever_source}"
            lever_note = (
                f"x, y fitted by the sweep: {100 * post[0]:.2g}, {100 * post[1]:.2g} cm after the fit, priors "
                f"{100 * s_axes[0]:.2g}, {100 * s_axes[1]:.2g} cm ({mp.lever_source}); z: {100 * s_axes[2]:.2g} cm, a 1:1 "
                "elevation bias a swing cannot see (the sigma is the RMS of the three after the fit; the share is "
                "the fit's answer to the priors' error, with the position and azimuth it moves)"
            )
        else:
            lever_src = mp.lever_source
            lever_note = (
                f"x, y, z: {axes} cm (the sigma is their RMS); its height is a 1:1 elevation bias; a swing "
                "cannot see it (docs/calibration.md)"
            )
        add(
            "antenna lever arm",
            float(np.sqrt(np.mean(post**2))),
            "m per axis",
            lever_src,
            _cov(_p(fit.lever.T), s_axes),
            lever_note,
        )
        fitted_h = "heading_offset" in fit.fitted
        add(
            "antenna heading offset",
            post_hoff,
            "deg",
            f"fitted (sweep); prior {mp.heading_source}" if fitted_h else mp.heading_source,
            _cov(_p(fit.heading_offset), rad(s_hoff)),
            f"fitted by the sweep with a prior of {s_hoff:.2g} deg ({mp.heading_source}): the headings against "
            "the arc's phase; what is left turns the fitted azimuth, not the cameras"
            if fitted_h
            else "turns the fitted azimuth, not the cameras: a swing cannot see it",
        )
        add(
            "GNSS-camera time sync",
            a.sync_s,
            "s",
            "assumed",
            _cov(_p(fit.sync), a.sync_s),
            "times the swing rate",
        )
    # Swing readings: each frame's error places the survey (its gauge) and enters the GNSS fit.
    v = np.zeros((len(r), 6))
    v[used] = np.einsum("fij,fj->fi", W, J[:, :, 0])  # per degree of frame f's reading
    rows = _g(v)
    if fit is not None:
        rows = rows + _p(fit.frames.T * rad(1.0))
    (s_swing, s_boom, _, _), (src_swing, src_boom, _, _) = joint_sigmas(rig, a)
    src_of = {"rig": "stated (rig)", "assumed": "assumed"}
    add(
        "swing encoder noise",
        s_swing,
        "deg per reading",
        src_of[src_swing],
        _cov(rows, s_swing),
        "its mean over the sweep turns the survey; the GNSS fit takes the same turn out" if fit else "",
    )
    vb = np.einsum("fij,fj->fi", W, J[:, :, 1])
    add("boom IMU noise", s_boom, "deg per reading", src_of[src_boom], _cov(_g(vb), s_boom))
    F = np.diag(np.r_[np.full(3, rad(a.pose_floor_deg) ** 2), np.full(3, a.pose_floor_m**2)])
    Cf = np.einsum("fij,jk,flk->il", W, F, W)  # sum_k W_k F W_k'
    Cf10 = np.zeros((10, 10))
    Cf10[:6, :6] = Cf
    add(
        "pose floor (vibration, mount play)",
        a.pose_floor_deg,
        f"deg, and {a.pose_floor_m * 1000:g} mm, per frame",
        "assumed",
        Cf10,
    )
    # The swing offset: the same turn of every frame; the GNSS fit's azimuth absorbs it.
    s_off = 0.0 if truth else a.swing_offset_deg
    row = _g(v.sum(0))
    if fit is not None:
        row = row + _p(fit.swing_offset * rad(1.0))
    add(
        "swing encoder offset",
        s_off,
        "deg",
        "truth" if truth else "assumed CAD",
        _cov(row, s_off),
        "absorbed by the GNSS fit's azimuth" if fit else "turns the survey about the swing axis",
    )
    # The cabin frame (s2v's gauge): every sensor in the cabin moves with it, per frame through the swing.
    tr = rig.transforms.get("T_cabin_lidar_cabin")
    dflt = np.r_[
        rad(a.cabin_level_deg),
        rad(a.cabin_level_deg),
        rad(a.cabin_yaw_deg),
        a.cabin_xy_m,
        a.cabin_xy_m,
        a.cabin_height_m,
    ]
    s6, origin = _diag_sigmas(tr, dflt)
    if truth:
        s6 = np.zeros(6)
    M = np.einsum("fij,fjk->ik", W, _adjoint(gauge.T_cabin))  # gauge per unit cabin-frame perturbation
    cabin_truth = truth or (tr is not None and tr.source == "truth")
    measured = "calibrated" if origin == "rig" else "assumed"
    parts = (
        ("cabin frame level", [0, 1], "deg per axis", measured, "s2v: the ground plane the cabin LiDAR sees"),
        ("cabin frame height", [5], "m", measured, "s2v: the cabin LiDAR's height above that ground"),
        (
            "cabin frame yaw",
            [2],
            "deg",
            "assumed CAD",
            "s2v's gauge: the boom axis's azimuth at its CAD value",
        ),
        ("cabin LiDAR x, y", [3, 4], "m per axis", "assumed CAD", "s2v's gauge: kept at CAD"),
    )
    # A heading offset from `calibrate placement`'s drive is found in this rig's camera chain: with the GNSS
    # fit the survey's azimuth then follows the cameras, and a yaw of the cabin frame cancels in it.
    tg = rig.transforms.get("T_cabin_gnss")
    drive_cal = fit is not None and tg is not None and "drive" in tg.source.split("+")
    tb = rig.transforms.get("T_boom_left")
    refined = is_refined(rig)
    for name, idx, unit, src, note in parts:
        if refined and name in ("cabin frame level", "cabin LiDAR x, y") and not cabin_truth:
            # mount_check.refined_rig folded them into the camera mount's posterior (the poses saw them).
            add(
                name,
                0.0,
                unit,
                "fitted (sweep)",
                np.zeros((10, 10)),
                "in the camera mount's covariance: the sweep's poses refined the camera's roll and x, y",
            )
            continue
        if name == "cabin frame yaw" and drive_cal and not cabin_truth:
            add(
                name,
                0.0,
                unit,
                "calibrated (drive)",
                np.zeros((10, 10)),
                "taken out by the antenna heading offset from the straight drive (same camera chain)",
            )
            continue
        s_i = np.zeros(len(idx)) if cabin_truth else s6[idx]
        shown = float(math.degrees(s_i[0]) if idx[0] < 3 else s_i[0])
        add(
            name,
            shown,
            unit,
            "truth" if cabin_truth else src,
            _cov(_g(M[:, idx].T), s_i),
            note + ("" if origin == "rig" else " (the rig states no covariance)"),
        )
    # The camera's mount on the boom (l2c + s2v: relative to the cabin LiDAR, calibrated).
    Mb = np.einsum("fij,fjk->ik", W, _adjoint(gauge.T_boom))
    if refined:
        Cb = np.asarray(tb.covariance)
        sd = float(math.degrees(math.sqrt(np.trace(Cb[:3, :3]))))
        add(
            "camera mount",
            sd,
            "deg",
            "fitted (sweep)",
            _embed(Mb @ Cb @ Mb.T),
            "the rig's statement with the cabin frame's level and x, y, updated by the sweep's poses (refine mount)",
        )
    elif tb is not None and tb.source == "truth":
        add("camera mount", 0.0, "deg", "truth", np.zeros((10, 10)))
    elif tb is not None and tb.covariance is not None:
        Cb = np.asarray(tb.covariance)
        sd = float(math.degrees(math.sqrt(np.trace(Cb[:3, :3]))))
        add("camera mount", sd, "deg", "calibrated", _embed(Mb @ Cb @ Mb.T), "l2c and s2v's covariance")
    elif tb is not None and tb.source == "nominal":
        s = np.r_[np.full(3, rad(a.camera_mount_deg)), np.full(3, a.camera_mount_m)] / math.sqrt(3)
        add(
            "camera mount",
            a.camera_mount_deg,
            "deg",
            "assumed CAD",
            _cov(_g(Mb.T), s),
            "the rig is not calibrated",
        )
    else:
        add("camera mount", None, "deg", "not stated", None, "calibrated without a covariance")
    stated = [ln for ln in links if ln.sigma is not None and np.isfinite(ln.rms_cm)]
    total = math.sqrt(sum(ln.rms_cm**2 for ln in stated))
    return PlacementBudget(
        tuple(links),
        total,
        "site" if placement is not None else "vehicle",
        placement is not None,
        placement.source if placement is not None else None,
        int(ok.sum()),
        math.sqrt(sum(ln.nonplanar_cm**2 for ln in stated)),
    )


def _embed(C6: np.ndarray) -> np.ndarray:
    C = np.zeros((10, 10))
    C[:6, :6] = C6
    return C


def survey_budget(inputs, dem: Dem, frames: np.ndarray | None = None) -> dict:
    """survey.json's ``placement_sigma_cm`` and ``placement_budget`` for a survey's inputs and its DEM.

    ``frames`` are the frames whose readings fix the survey's gauge (None: every frame, as
    ``adjustment.place_sweep`` does; the single-view survey's one pair).
    """
    sweep = inputs.sweep
    f = inputs.site_frame
    b = placement_budget(
        inputs.rig,
        sweep.readings_deg,
        sweep.timestamps_s,
        dem,
        None if f is None else f.placement,
        None if f is None else f.crs,
        inputs.gnss_fixes,
        frames,
    )
    return {"placement_sigma_cm": round(b.total_cm, 4), "placement_budget": b.summary()}
