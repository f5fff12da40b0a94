"""The GNSS placement's observation model with every placement parameter free, and its Jacobian.

:func:`placement.fit_placement` fits four numbers (easting, northing, height and azimuth of the vehicle),
with the rig's mount sigmas also the lever arm's x, y and the heading offset (:data:`MOUNT`,
:mod:`placement_mount`), and takes the rest from the rig: the antenna's height on the cabin, the swing
encoder's offset, and the tilt. This module writes the same model with all
eleven free (:data:`PARAMETERS`), so that one can ask what a capture determines (the observability
study, docs/calibration.md) and how an error of a fixed one moves the fitted four (the error budget,
:mod:`survey.placement_budget`).

Observations, each divided by its stated sigma:

- *fixes* of the primary antenna ``p = t + R (k Rz(swing + swing_offset) lever + k along ex)`` and the
  baseline's grid azimuth, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (``k`` site units per metre, ``along``
  the vehicle's travel along its own x axis: 0 during a swing sweep, the tracks' odometry on a drive);
- *drive direction*: the cameras seeing the ground while the tracks drive straight give the direction
  of travel in the camera frame, i.e. the cabin's yaw relative to the tracks, ``swing + swing_offset``;
- *tape*: a lever-arm component measured on the machine (tape or total station);
- *control points*: a ground point of known site height, compared with the survey's elevation there
  (the survey is placed by the swing readings, so it turns with ``yaw + swing_offset``).

The antenna frame is taken as a turn about the cabin's z (``heading_offset``): the baseline's own tilt
does not enter a grid azimuth to first order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import rot_x, rot_y, rot_z

PARAMETERS = (
    "easting",
    "northing",
    "height",
    "yaw",
    "roll",
    "pitch",
    "lever_x",
    "lever_y",
    "lever_z",
    "heading_offset",
    "swing_offset",
)
"""The placement parameters, in this order: ``T_site_vehicle`` (translation in site units, yaw about the
site's vertical counter-clockwise from east, roll and pitch, rad), the antenna's lever arm in the cabin
(m), the baseline's heading offset about the cabin's z (rad) and the swing encoder's offset (rad)."""
UNITS = ("unit", "unit", "unit", "rad", "rad", "rad", "m", "m", "m", "rad", "rad")
CAD_LEVER_ARM_M = 0.02
"""1-sigma per axis of the antenna's lever arm taken from the drawings (a tape check is ~1 cm)."""
CAD_HEADING_OFFSET_DEG = 0.3
"""1-sigma of the baseline's direction on the cabin from the drawings: 1 cm across a 1.8 m baseline."""
FIT = (0, 1, 2, 3)
"""The parameters :func:`placement.fit_placement` always fits; the others are the rig's or site.yaml's."""
MOUNT = (6, 7, 9)
"""The antenna mount's parameters a swing sweep sees (lever arm x, y and the heading offset): with a prior
at the rig's value and sigma, :func:`placement.fit_placement` fits them too (docs/calibration.md)."""


def elevation_change(
    points: np.ndarray, gradient: np.ndarray, omega: np.ndarray, centre: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Elevation change ``(K, N)`` of a surface under ``K`` small rigid motions, at ``N`` points.

    A motion turns by ``omega`` (rad, rotation vector) about ``centre`` and shifts by ``t``; a surface
    point ``p`` with elevation gradient ``g`` (dz/dx, dz/dy) moves by ``d = t + omega x (p - c)``, and the
    surface's elevation over a fixed cell changes by ``dz = d_z - g . d_xy`` (to first order).

    Parameters
    ----------
    points : (N, 3) surface points. gradient : (N, 2) their slopes.
    omega, t : (K, 3) or (3,). centre : (K, 3) or (3,), same frame and units as ``points``.
    """
    p = np.asarray(points, np.float64)
    g = np.asarray(gradient, np.float64)
    om = np.atleast_2d(np.asarray(omega, np.float64))
    c = np.atleast_2d(np.asarray(centre, np.float64))
    tt = np.atleast_2d(np.asarray(t, np.float64))
    r = p[None, :, :] - c[:, None, :]  # (K, N, 3)
    d = tt[:, None, :] + np.cross(om[:, None, :], r)
    return d[..., 2] - np.einsum("kni,ni->kn", d[..., :2], g)


def index(name: str) -> int:
    """Position of a parameter in :data:`PARAMETERS`."""
    return PARAMETERS.index(name)


def theta_of(T_site_vehicle: np.ndarray, T_cabin_gnss: np.ndarray, swing_offset_deg: float) -> np.ndarray:
    """The (11,) parameter vector of a placement, an antenna mount and a swing offset."""
    R = np.asarray(T_site_vehicle, np.float64)[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    Rt = rot_z(-yaw) @ R  # Ry(pitch) Rx(roll)
    pitch = -math.asin(max(-1.0, min(1.0, Rt[2, 0])))
    roll = math.atan2(Rt[2, 1], Rt[2, 2])
    x = np.asarray(T_cabin_gnss, np.float64)[:3, 0]
    return np.r_[
        np.asarray(T_site_vehicle, np.float64)[:3, 3],
        yaw,
        roll,
        pitch,
        np.asarray(T_cabin_gnss, np.float64)[:3, 3],
        math.atan2(x[1], x[0]),
        math.radians(swing_offset_deg),
    ]


def rotation(theta: np.ndarray) -> np.ndarray:
    """``R_site_vehicle`` of a parameter vector."""
    return rot_z(theta[3]) @ rot_y(theta[5]) @ rot_x(theta[4])


@dataclass(frozen=True)
class Fixes:
    """Where and how well the receiver observed the antenna: the inputs of :func:`fix_residuals`."""

    swing_reading_rad: np.ndarray
    """(N,) swing encoder reading at each fix (without the offset), rad."""
    along_m: np.ndarray
    """(N,) the vehicle's travel along its own x axis at each fix, m (0 during a swing sweep)."""
    sigma_enh: np.ndarray
    """(N, 3) 1-sigma of each fix's easting, northing and height, site units."""
    sigma_heading_deg: np.ndarray
    """(N,) 1-sigma of each heading, deg; NaN where the receiver gave none."""
    units_per_m: float = 1.0
    """Site units per metre."""


def antenna(theta: np.ndarray, f: Fixes) -> tuple[np.ndarray, np.ndarray]:
    """Modelled antenna positions ``(N, 3)`` (site units) and baseline grid azimuths ``(N,)`` (deg)."""
    R = rotation(theta)
    Rc = rot_z(np.asarray(f.swing_reading_rad, np.float64) + theta[10])  # (N, 3, 3) cabin in vehicle
    k = f.units_per_m
    a_v = np.einsum("nij,j->ni", Rc, theta[6:9]) * k
    a_v[:, 0] += np.asarray(f.along_m, np.float64) * k
    p = a_v @ R.T + theta[:3]
    b = np.array([math.cos(theta[9]), math.sin(theta[9]), 0.0])
    d = np.einsum("nij,j->ni", Rc, b) @ R.T
    return p, np.degrees(np.arctan2(d[:, 0], d[:, 1]))


def residual_scatter(theta: np.ndarray, f: Fixes, enh: np.ndarray) -> dict:
    """The fixes' scatter (m) about the model of ``theta``: ``horizontal_m`` radial to the swing axis (where the
    swing readings' own noise does not move the modelled antenna) and ``vertical_m``; RMS over the fixes."""
    p, _ = antenna(theta, f)
    d = (p - enh) / f.units_per_m
    u = p[:, :2] - theta[:2]
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    return {
        "horizontal_m": float(np.sqrt(np.mean(np.sum(d[:, :2] * u, 1) ** 2))),
        "vertical_m": float(np.sqrt(np.mean(d[:, 2] ** 2))),
    }


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles to (-180, 180] degrees."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def fix_residuals(theta: np.ndarray, f: Fixes, enh: np.ndarray, heading_deg: np.ndarray) -> np.ndarray:
    """Normalised residuals, ordered as :func:`placement.fit_placement`'s: positions fix by fix, then headings."""
    p, az = antenna(theta, f)
    has_h = np.isfinite(f.sigma_heading_deg)
    r_p = ((p - enh) / f.sigma_enh).ravel()
    r_h = wrap_deg(az[has_h] - heading_deg[has_h]) / f.sigma_heading_deg[has_h]
    return np.concatenate([r_p, r_h])


def fix_jacobian(theta: np.ndarray, f: Fixes, step: float = 1e-6) -> np.ndarray:
    """Jacobian ``(rows, 11)`` of :func:`fix_residuals` with respect to :data:`PARAMETERS` (central differences).

    The rows are those of :func:`fix_residuals`: ``3 N`` positions, then one per heading. ``step`` is in
    the parameters' units (site units, m, rad): far below any of them, far above rounding.
    """
    # Positions are linear in the translation: differencing them about a local origin keeps the
    # digits a national grid's northing (6.58e6) would take from a 1e-6 step.
    theta = np.array(theta, np.float64, copy=True)
    theta[:3] = 0.0
    has_h = np.isfinite(f.sigma_heading_deg)
    cols = []
    for j in range(len(PARAMETERS)):  # eleven parameters, each for every fix at once
        e = np.zeros(len(PARAMETERS))
        e[j] = step
        pp, ap = antenna(theta + e, f)
        pm, am = antenna(theta - e, f)
        dp = ((pp - pm) / (2 * step) / f.sigma_enh).ravel()
        dh = wrap_deg(ap[has_h] - am[has_h]) / (2 * step) / f.sigma_heading_deg[has_h]
        cols.append(np.concatenate([dp, dh]))
    return np.stack(cols, axis=1)


def drive_direction_rows(n: int, sigma_deg: float) -> np.ndarray:
    """``(n, 11)`` rows of ``n`` drive-direction observations (the cabin's yaw against the tracks, seen by
    the cameras), each with 1-sigma ``sigma_deg``: they observe the swing offset alone."""
    J = np.zeros((n, len(PARAMETERS)))
    J[:, index("swing_offset")] = 1.0 / math.radians(sigma_deg)
    return J


def tape_rows(components: dict[str, float]) -> np.ndarray:
    """Rows of lever-arm components measured on the machine: ``{"lever_z": sigma_m, ...}``."""
    J = np.zeros((len(components), len(PARAMETERS)))
    for i, (name, sigma_m) in enumerate(components.items()):
        J[i, index(name)] = 1.0 / sigma_m
    return J


def control_rows(
    theta: np.ndarray, points_site: np.ndarray, gradient: np.ndarray, sigma: float
) -> np.ndarray:
    """Rows of control points: the change of the survey's elevation at each point ``(N, 3)`` (site
    units, surface gradient ``(N, 2)``) per unit of each parameter, divided by the points' 1-sigma.

    The survey is carried by ``T_site_vehicle`` and turned with the swing offset (its frame is the
    readings'); the antenna mount does not touch it.
    """
    R = rotation(theta)
    c = theta[:3]
    z = np.zeros(3)
    # Each parameter as a small rigid motion of the surveyed surface: rotation omega about c, translation t.
    motions = {
        "easting": (z, np.array([1.0, 0, 0])),
        "northing": (z, np.array([0, 1.0, 0])),
        "height": (z, np.array([0, 0, 1.0])),
        "yaw": (np.array([0, 0, 1.0]), z),
        "roll": (R[:, 0], z),
        "pitch": (rot_z(theta[3])[:, 1], z),  # R = Rz Ry Rx: pitch turns about the yawed y axis
        "swing_offset": (R[:, 2], z),
    }
    J = np.zeros((len(points_site), len(PARAMETERS)))
    names = list(motions)
    om = np.array([motions[n][0] for n in names])
    tt = np.array([motions[n][1] for n in names])
    dz = elevation_change(points_site, gradient, om, c, tt)  # (K, N)
    for i, n in enumerate(names):
        J[:, index(n)] = dz[i] / sigma
    return J


def null_space(J: np.ndarray, rtol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Singular values of ``J`` (descending) and an orthonormal basis ``(P, k)`` of the parameter
    directions it does not see (singular values below ``rtol`` times the largest)."""
    _, s, vt = np.linalg.svd(J, full_matrices=True)
    s_full = np.r_[s, np.zeros(vt.shape[0] - len(s))]
    return s, vt[s_full < rtol * s_full[0]].T


def marginal_sigmas(J: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """1-sigma of each parameter from normalised rows ``J``; ``inf`` for one the rows do not determine
    (it has a component along the null space)."""
    s, N = null_space(J, rtol)
    cov = np.linalg.pinv(J.T @ J, rcond=rtol**2)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    if N.size:
        sig[np.linalg.norm(N, axis=1) > 1e-6] = np.inf
    return sig


def swing_null_directions(theta: np.ndarray) -> dict[str, np.ndarray]:
    """The parameter directions ``(11,)`` a swing sweep's fixes and headings cannot see (a level machine).

    - the vehicle's azimuth against the swing offset: both turn the cabin;
    - the vehicle's height against the antenna's height on the cabin: both lift the antenna;
    - the lever arm turned about the swing axis, with the swing offset turned back and the heading
      offset forward: the antenna draws the same arc with the same headings.
    """
    n = len(PARAMETERS)
    a, b, c = np.zeros(n), np.zeros(n), np.zeros(n)
    a[index("yaw")], a[index("swing_offset")] = 1.0, -1.0
    b[index("height")], b[index("lever_z")] = 1.0, -1.0
    c[index("lever_x")], c[index("lever_y")] = -theta[7], theta[6]
    c[index("swing_offset")], c[index("heading_offset")] = -1.0, 1.0
    return {
        "azimuth vs swing offset": a,
        "vehicle height vs antenna height": b,
        "lever arm turned about the swing axis": c,
    }
