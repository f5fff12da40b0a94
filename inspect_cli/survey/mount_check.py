"""Is the stereo camera where the rig says? The survey's own data against its two unused references.

A camera knocked on its boom mount (``T_boom_left``), a rig of another machine, or one camera moved
against the other (``T_right_left``) still gives a plausible DEM. Three checks, each seeing what it can:

- ``poses``: the bundle adjustment's relative poses (image-determined: its gauge is free, the readings'
  priors only place the sweep) against the kinematic ones. A mount offset is the same rigid motion in
  the cabin frame at every frame (a hand-eye problem). A swing about one axis cannot show a rotation
  about the swing axis or a vertical shift (they equal the swing offset), nor a pitch about the boom
  axis (it equals the boom IMU's offset): the poses see the camera's roll and its horizontal shift.
- ``prior``: the survey's points against the LiDAR prior, a robust fit of the height difference over
  the prior's observed cells: its tilt along the boom (the mount's pitch) and its vertical offset.
- ``stereo``: the right image's tracks against the epipolar lines of ``T_right_left``.

Every offset is in the cabin frame at the sweep's boom angle (x along the boom's heading, y left,
z up), rotations about the camera's centre, the shift that of the camera's centre, and says how
the camera sits relative to the rig (the correction the rig needs). Its sigma comes from the
sensors' stated accuracies (``ba.JOINT_SIGMAS_DEG``, the prior's cell sigmas, the tracks' sigma_px),
inflated by the fit's residual scatter when that exceeds them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..camera import Camera
from ..geometry import from_rotvec, invert, make_T, rotvec, skew
from ..io.dem import Dem
from ..kinematics import T_cabin_boom, T_vehicle_cabin
from ..rig import Rig, Transform
from . import ba
from .adjustment import SparseStart, on_used_frames
from .ba.gauge import JOINT_SIGMAS_DEG, pose_delta
from .ba.poses import subproblem
from .inputs import SurveyInputs
from .types import Observations

REFERENCES = ("poses", "prior", "stereo")

COMPONENTS = ("roll_deg", "pitch_deg", "yaw_deg", "x_m", "y_m", "z_m")
"""The mount offset's components: rotations about the cabin axes through the camera's centre, and the
shift of the camera's centre along them."""


@dataclass(frozen=True)
class MountCheckConfig:
    """When an estimated offset counts as a wrong rig."""

    threshold_sigma: float = 3.0
    """An estimate must exceed this many of its sigmas ..."""
    floor_deg: float = 0.2
    """... and this rotation (docs/mount_check.md: a 0.2 deg pitch lifts the far edge of a 6 m wide
    region by 2 cm, and the formal sigmas leave out the prior's spatially correlated errors) ..."""
    floor_m: float = 0.01
    """... or this shift (a third of the tiny sample's 3 cm elevation RMSE with the right rig)."""
    dem_tilt_floor_deg: float = 1.0
    """... or, for the survey's tilt against the prior, this: with the right rig the tiny samples'
    multi-view DEMs lie up to 0.5 deg tilted against their priors (the sweep's placement on the
    readings, the prior's own), beyond their formal sigmas."""
    huber_k: float = 2.0
    """Where the robust fits' Huber loss departs from least squares, in sigmas."""


@dataclass(frozen=True)
class MountEstimate:
    """One component of the offset as one reference saw it."""

    name: str
    """The poses' ``roll_deg``, ``x_m``, ``y_m`` (``COMPONENTS``); the prior's ``dem_tilt_deg``,
    ``dem_tilt_across_deg``, ``dem_offset_m`` (survey minus prior: where a pitch and a vertical shift
    show); the stereo pair's ``stereo_x_deg``, ``stereo_z_deg`` (the right camera turned about the
    left camera's x / z axis)."""
    value: float
    """The estimate, in the unit its name ends with."""
    sigma: float
    """Its 1-sigma from the stated sensor errors (inflated by the fit's scatter when larger)."""
    reference: str
    """Which reference saw it: ``poses``, ``prior`` or ``stereo``."""
    limit: float
    """What the stated errors allow: ``max(threshold_sigma * sigma, floor)``."""

    @property
    def significance(self) -> float:
        """``|value| / sigma``."""
        return abs(self.value) / self.sigma if self.sigma > 0 else math.inf

    @property
    def exceeds(self) -> bool:
        """The estimate lies beyond what the stated sensor errors allow."""
        return abs(self.value) > self.limit

    def describe(self) -> str:
        """``pitch 1.52 deg (+-0.03, 50 sigma)``: centimetres for shifts."""
        label = self.name.rsplit("_", 1)[0]
        if self.name.endswith("_m"):
            return f"{label} {100 * self.value:+.1f} cm (+-{100 * self.sigma:.1f}, {self.significance:.0f} sigma)"
        return f"{label} {self.value:+.2f} deg (+-{self.sigma:.2f}, {self.significance:.0f} sigma)"


@dataclass(frozen=True)
class MountCheck:
    """The mount check of one survey: every estimate, and what no reference could see."""

    estimates: tuple[MountEstimate, ...]
    """Each reference's estimates."""
    unseen: tuple[str, ...]
    """Components no reference of this survey sees (``yaw_deg`` always: a turn about the swing axis is
    the swing encoder's offset, and the prior's heights do not change with it)."""
    rig: str
    """The rig file (or rig name) checked."""
    scatter: dict
    """Reference -> the fit's RMS normalised residual (1 when the stated errors explain the data)."""

    @property
    def exceeded(self) -> tuple[MountEstimate, ...]:
        """The estimates beyond what the stated sensor errors allow."""
        return tuple(e for e in self.estimates if e.exceeds)

    def warnings(self) -> list[str]:
        """One line per reference with an estimate beyond the stated errors (none when the rig fits)."""
        out = []
        for ref in REFERENCES:
            bad = [e for e in self.exceeded if e.reference == ref]
            if not bad:
                continue
            what = {
                "poses": "the visual poses against the kinematic ones",
                "prior": "the survey against the LiDAR prior",
                "stereo": "the right camera's tracks against the stereo epipolar lines",
            }[ref]
            tool = "c2c" if ref == "stereo" else "c2c/l2c"
            out.append(
                f"mount check: {what} put the camera off the rig {self.rig}: "
                + ", ".join(e.describe() for e in bad)
                + f"; the stated sensor and calibration errors allow {', '.join(_limit(e) for e in bad)}: recalibrate {tool}"
            )
        return out

    def to_dict(self) -> dict:
        """survey.json's ``mount_check``."""
        return {
            "rig": self.rig,
            "ok": not self.exceeded,
            "estimates": [
                {
                    "name": e.name,
                    "value": e.value,
                    "sigma": e.sigma,
                    "significance": e.significance,
                    "limit": e.limit,
                    "exceeds": e.exceeds,
                    "reference": e.reference,
                }
                for e in self.estimates
            ],
            "unseen": list(self.unseen),
            "scatter": self.scatter,
            "warnings": self.warnings(),
        }


def _limit(e: MountEstimate) -> str:
    return f"{100 * e.limit:.1f} cm" if e.name.endswith("_m") else f"{e.limit:.2f} deg"


def _estimate(
    name: str, value: float, sigma: float, reference: str, config: MountCheckConfig, calib_sigma: float = 0.0
) -> MountEstimate:
    """An estimate with ``sigma`` and the rig's own calibration sigma of the same quantity added."""
    floor = config.floor_m if name.endswith("_m") else config.floor_deg
    if name.startswith("dem_tilt"):
        floor = config.dem_tilt_floor_deg
    s = math.hypot(sigma, calib_sigma)
    return MountEstimate(name, float(value), float(s), reference, max(config.threshold_sigma * s, floor))


# ------------------------------------------------------------------ the offset as a rigid motion


def mount_motion(delta: np.ndarray, centre_cabin_m: np.ndarray) -> np.ndarray:
    """The rigid motion ``(4, 4)`` in the cabin frame of an offset ``delta``.

    Parameters
    ----------
    delta : (6,) roll, pitch, yaw (rad, about the cabin axes through ``centre_cabin_m``) and the
        centre's shift x, y, z (m).
    centre_cabin_m : (3,) the camera's centre, cabin frame.
    """
    c = np.asarray(centre_cabin_m, float)
    R = from_rotvec(np.asarray(delta[:3], float)[None])[0]
    return make_T(R, c + np.asarray(delta[3:], float) - R @ c)


def mount_offset(rig: Rig, true_rig: Rig, boom_deg: float) -> np.ndarray:
    """The offset ``(6,)`` [roll, pitch, yaw (deg), x, y, z (m)] of ``true_rig``'s left camera on the
    boom against ``rig``'s, in the cabin frame at the boom reading ``boom_deg`` (``rig``'s IMU offset).

    What the checks estimate, when ``true_rig`` is where the camera really is (tests, docs)."""
    T_cb = T_cabin_boom(rig, np.radians([boom_deg + rig.boom_joint.imu_offset_deg]))[0]
    A = T_cb @ rig.T("T_boom_left")
    B = T_cb @ true_rig.T("T_boom_left")
    M = B @ invert(A)
    w = rotvec(M[:3, :3][None])[0]
    return np.r_[np.degrees(w), B[:3, 3] - A[:3, 3]]


def _cabin_geometry(rig: Rig, boom_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_cabin_boom`` at the reading ``boom_deg``, the left camera's centre and the boom axis point (cabin)."""
    T_cb = T_cabin_boom(rig, np.radians([boom_deg + rig.boom_joint.imu_offset_deg]))[0]
    return T_cb, (T_cb @ rig.T("T_boom_left"))[:3, 3], np.asarray(rig.boom_joint.axis_point_cabin_m, float)


def observable_by_poses(rig: Rig, boom_deg: float) -> np.ndarray:
    """``P (6, 6)``: what ``poses_offset`` estimates of an offset ``delta`` (rad, m), ``P @ delta``.

    The offset less the three motions a swing about one axis cannot tell from the readings' offsets
    (a turn about the swing axis, a vertical shift, a turn about the boom axis), so that its pitch,
    yaw and vertical shift are zero."""
    _, c, a = _cabin_geometry(rig, boom_deg)
    e_b = np.asarray(rig.boom_joint.axis_direction_cabin, float)
    z = np.array([0.0, 0.0, 1.0])
    N = np.stack([np.r_[z, np.cross(z, c)], np.r_[np.zeros(3), z], np.r_[e_b, np.cross(e_b, c - a)]], axis=1)
    S = np.zeros((3, 6))
    S[[0, 1, 2], [1, 2, 5]] = 1.0  # pitch, yaw, z
    return np.eye(6) - N @ np.linalg.solve(S @ N, S)


def rig_mount_covariance(rig: Rig, boom_deg: float) -> np.ndarray:
    """``(6, 6)`` the rig's stated calibration covariance of ``T_boom_left`` as an offset ``delta``
    (rad, m; ``mount_motion``); zeros when the rig states none (a simulator's truth, a CAD rig)."""
    cov = rig.transforms["T_boom_left"].covariance if "T_boom_left" in rig.transforms else None
    if cov is None:
        return np.zeros((6, 6))
    T_cb, _, _ = _cabin_geometry(rig, boom_deg)
    R = T_cb[:3, :3]
    c_b = rig.T("T_boom_left")[:3, 3]
    # Left perturbation [w, rho] of T_boom_left (boom frame): the centre moves by w x c_b + rho.
    J = np.zeros((6, 6))
    J[:3, :3] = R
    J[3:, :3] = -R @ skew(c_b)
    J[3:, 3:] = R
    return J @ np.asarray(cov, float) @ J.T


# ------------------------------------------------------------------ reference 1: the poses


def poses_offset(
    rig: Rig,
    readings_deg: np.ndarray,
    T_visual: np.ndarray,
    pose_cov: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> tuple[list[MountEstimate], float]:
    """The mount's roll and horizontal shift from visual poses against the kinematic chain.

    The model: ``T_visual[i] = G T_vehicle_cabin(swing_i) M(delta) T_cabin_boom(boom_i + e) T_boom_left``
    with a free gauge ``G`` (the visual poses' placement), a free boom IMU offset ``e`` (it is a pitch
    about the boom axis) and ``M`` the offset (``mount_motion``) with its pitch, yaw and vertical shift
    held at zero: the other three are what a swing about one axis shows. Gauss-Newton on the poses'
    left-perturbation residuals weighted by the readings' covariance.

    Parameters
    ----------
    rig : the rig the survey ran with.
    readings_deg : (F, 4) the frames' joint readings (swing, boom, stick, bucket).
    T_visual : (F, 4, 4) their image-determined ``T_vehicle_left`` (only relative motion is used).
    pose_cov : (F, 6, 6) the kinematic poses' covariance (``ba.pose_prior_covariance``); the visual
        poses' own (sub-millimetre, hundredths of a degree) is below its floor and left out.

    Returns
    -------
    The ``roll_deg``, ``x_m`` and ``y_m`` estimates, and the RMS normalised residual.
    """
    r = np.asarray(readings_deg, float)
    F = len(r)
    T_vc = T_vehicle_cabin(np.radians(r[:, 0] + rig.arm.swing_offset_deg))
    X = rig.T("T_boom_left")
    boom0 = np.radians(r[:, 1] + rig.boom_joint.imu_offset_deg)
    centres = (T_cabin_boom(rig, boom0) @ X)[:, :3, 3]
    info = np.linalg.inv(pose_cov)
    free = [0, 3, 4]  # roll, x, y of ``delta``

    def predict(p: np.ndarray) -> np.ndarray:
        G = make_T(from_rotvec(p[None, :3])[0], p[3:6])
        d = np.zeros(6)
        d[free] = p[7:]
        M = np.stack([mount_motion(d, c) for c in centres])
        return G @ T_vc @ M @ T_cabin_boom(rig, boom0 + p[6]) @ X

    def residual(p: np.ndarray) -> np.ndarray:
        return pose_delta(T_visual, predict(p))  # (F, 6)

    p = np.zeros(10)
    # The gauge starts at the mean rigid motion between the chains (the visual poses may sit anywhere).
    D = T_visual @ invert(predict(p))
    p[:3] = rotvec(D[:1, :3, :3])[0]
    p[3:6] = D[0, :3, 3]
    H = np.eye(10)
    for _ in range(6):
        e = residual(p)
        J = np.empty((F, 6, 10))
        for k in range(10):  # ten parameters, each over every frame at once
            h = np.zeros(10)
            h[k] = 1e-6
            J[:, :, k] = (residual(p + h) - residual(p - h)) / 2e-6
        JtW = np.swapaxes(J, 1, 2) @ info
        H = np.einsum("fij,fjk->ik", JtW, J)
        g = np.einsum("fij,fj->i", JtW, e)
        step = -np.linalg.solve(H, g)
        p = p + step
        if np.abs(step).max() < 1e-10:
            break
    e = residual(p)
    chi2 = float(np.einsum("fi,fij,fj->", e, info, e))
    dof = max(6 * F - 10, 1)
    scatter = math.sqrt(chi2 / dof)
    cov = np.linalg.inv(H) * max(1.0, scatter**2)
    s = np.sqrt(np.diag(cov))
    boom = float(np.median(r[:, 1]))
    P = observable_by_poses(rig, boom)
    sc = np.sqrt(np.diag(P @ rig_mount_covariance(rig, boom) @ P.T))
    est = [
        _estimate("roll_deg", math.degrees(p[7]), math.degrees(s[7]), "poses", config, math.degrees(sc[0])),
        _estimate("x_m", p[8], s[8], "poses", config, sc[3]),
        _estimate("y_m", p[9], s[9], "poses", config, sc[4]),
    ]
    return est, scatter


# ------------------------------------------------------------------ reference 2: the LiDAR prior


@dataclass(frozen=True)
class PlacementNoise:
    """How well the survey's points are placed regardless of the mount: what the prior's fit must allow."""

    yaw_sigma_deg: float
    """1-sigma of the sweep's turn about the swing axis (the swing encoder's, over the frames placing it)."""
    pitch_sigma_deg: float
    """1-sigma of its tilt along the boom (the boom IMU's and the pose floor's)."""
    z_sigma_m: float
    """1-sigma of its vertical placement (the pose floor's)."""


def placement_noise(frames: int, floor_deg: float = 0.05, floor_m: float = 0.002) -> PlacementNoise:
    """``PlacementNoise`` of a survey placed by the readings of ``frames`` frames (1: single view).

    The joint sensors' stated accuracies (``ba.JOINT_SIGMAS_DEG``) and the pose floor of
    ``ba.pose_prior_covariance``, each reading independent."""
    n = math.sqrt(max(frames, 1))
    swing, boom = JOINT_SIGMAS_DEG[0], JOINT_SIGMAS_DEG[1]
    return PlacementNoise(swing / n, math.hypot(boom, floor_deg) / n, floor_m / n)


def _huber_fit(A: np.ndarray, b: np.ndarray, wc: np.ndarray, k: float, iterations: int = 8):
    """Weighted least squares of ``A x = b`` (weights ``wc``) with Huber reweighting at ``k`` normalised
    residuals: the solution, its last normal matrix, the normalised residuals, their MAD scatter and the
    Huber weights after the last step."""
    u = np.ones(len(b))
    for _ in range(iterations):
        W = wc * u
        N = A.T @ (W[:, None] * A)
        coef = np.linalg.solve(N, A.T @ (W * b))
        t = np.abs(b - A @ coef) * np.sqrt(wc)
        u = np.where(t <= k, 1.0, k / np.maximum(t, 1e-12))
    res = (b - A @ coef) * np.sqrt(wc)
    return coef, N, res, float(1.4826 * np.median(np.abs(res - np.median(res)))), u


def prior_offset(
    points: np.ndarray,
    sigma_z: np.ndarray,
    prior: Dem,
    noise: PlacementNoise,
    config: MountCheckConfig = MountCheckConfig(),
    mount_cov: np.ndarray | None = None,
    camera_range_m: float = 0.0,
) -> tuple[list[MountEstimate], float, int]:
    """The mount's pitch and vertical shift from the survey's heights against the LiDAR prior.

    The height difference of every prior cell the LiDAR observed (not filled) and the survey has
    points in, fitted robustly (Huber IRLS) by ``dz = a + b (r - r0) + c r0 (phi - phi0)`` in polar
    coordinates about the swing axis: a pitch of the camera tilts every frame's points about its own
    lateral axis, a cone about the swing axis (``b``), and shifts them by ``a`` at the mean range
    ``r0``. The swing placement's turn (``noise.yaw_sigma_deg``) moves the points along the slopes of
    the terrain: its effect on ``a`` and ``b`` is added to their covariance.

    Parameters
    ----------
    points : (N, 3) the survey's points, vehicle frame.
    sigma_z : (N,) their vertical 1-sigma.
    prior : the prior DEM in the vehicle frame, bands ``elevation``, ``sigma`` and ``filled``.
    noise : the placement's stated errors (``placement_noise``).
    mount_cov : (6, 6) the rig's calibration covariance of the offset (``rig_mount_covariance``):
        its pitch and vertical shift tilt and lift the survey as much as a moved mount.
    camera_range_m : the camera's distance from the swing axis (a pitch lifts the points at the
        mean range by its lever arm).

    Returns
    -------
    The ``dem_tilt_deg`` (rising away from the machine), ``dem_tilt_across_deg`` (rising towards
    +swing) and ``dem_offset_m`` (at the mean range) estimates of the survey minus the prior, the
    robust RMS normalised residual and the cells used.
    """
    g = prior.grid
    row, col, inside = g.index(points[:, 0], points[:, 1])
    z_prior = prior.elevation[row, col]
    s_prior = prior.band("sigma")[row, col] if "sigma" in prior.bands else np.full(len(points), 0.03)
    observed = prior.bands["filled"][row, col] == 0 if "filled" in prior.bands else np.ones(len(points), bool)
    ok = inside & observed & np.isfinite(z_prior) & np.isfinite(s_prior) & np.isfinite(points[:, 2])
    ok &= np.isfinite(sigma_z) & (sigma_z > 0)
    if ok.sum() < 20:
        return [], math.nan, 0
    cell = (row * g.nx + col)[ok]
    ids, inv = np.unique(cell, return_inverse=True)
    w = 1.0 / sigma_z[ok] ** 2
    sw = np.bincount(inv, w)
    dz = np.bincount(inv, w * (points[ok, 2] - z_prior[ok])) / sw
    # Cell mean positions, and the prior's own cell sigma (its LiDAR returns) beside the points' mean.
    x = np.bincount(inv, points[ok, 0]) / np.bincount(inv)
    y = np.bincount(inv, points[ok, 1]) / np.bincount(inv)
    var = np.bincount(inv, s_prior[ok] ** 2) / np.bincount(inv) + 1.0 / sw
    if len(ids) < 10:
        return [], math.nan, int(len(ids))
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    wc = 1.0 / var
    r0 = float(np.sum(wc * r) / wc.sum())
    phi0 = float(np.angle(np.sum(wc * np.exp(1j * phi))))
    dphi = np.angle(np.exp(1j * (phi - phi0)))
    A = np.stack([np.ones_like(r), r - r0, r0 * dphi], axis=1)
    # The turn about the swing axis moves a point by (-y, x) per radian; the prior's slope there
    # turns that into height.
    hx, hy = _slopes(prior, x, y)
    yaw_dz = np.nan_to_num(-hx * y + hy * x)
    # Robust scatter (MAD) of the normalised residuals: gross cells (spoil, edges) do not inflate it.
    coef, N, res, scatter, u = _huber_fit(A, dz, wc, config.huber_k)
    Ninv = np.linalg.inv(N)
    cov = Ninv * max(1.0, scatter**2)
    L = Ninv @ (A.T * (wc * u))
    j_yaw = L @ yaw_dz
    cov = cov + np.outer(j_yaw, j_yaw) * math.radians(noise.yaw_sigma_deg) ** 2
    s = np.sqrt(np.diag(cov))
    # The tilt along the range is what a pitch of the camera does to every frame's points; along the
    # swing, what the sweep's placement tilted across does. The systematic placement errors come on top.
    s_range = math.hypot(math.degrees(s[1]), noise.pitch_sigma_deg)
    s_across = math.hypot(math.degrees(s[2]), noise.pitch_sigma_deg)
    C = np.zeros((6, 6)) if mount_cov is None else np.asarray(mount_cov, float)
    j = np.zeros(6)
    j[1], j[5] = r0 - camera_range_m, 1.0
    c_tilt, c_off = math.degrees(math.sqrt(C[1, 1])), math.sqrt(max(float(j @ C @ j), 0.0))
    est = [
        _estimate("dem_tilt_deg", math.degrees(math.atan(coef[1])), s_range, "prior", config, c_tilt),
        _estimate("dem_tilt_across_deg", math.degrees(math.atan(coef[2])), s_across, "prior", config),
        _estimate("dem_offset_m", coef[0], math.hypot(s[0], noise.z_sigma_m), "prior", config, c_off),
    ]
    return est, scatter, int(len(ids))


def _slopes(dem: Dem, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The DEM's height gradient (dz/dx, dz/dy) at points, by central differences of its interpolation."""
    e = dem.grid.cell_m
    h = dem.elevation
    hx = (dem.grid.sample(h, x + e, y) - dem.grid.sample(h, x - e, y)) / (2 * e)
    hy = (dem.grid.sample(h, x, y + e) - dem.grid.sample(h, x, y - e)) / (2 * e)
    return hx, hy


# ------------------------------------------------------------------ reference 3: the stereo pair


def stereo_pairs(obs: Observations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The left and right pixels ``(K, 2)`` each of the same point in the same frame, and their sigma (K,)."""
    F = int(obs.frame.max()) + 1 if len(obs) else 1
    key = obs.point.astype(np.int64) * F + obs.frame
    left, right = obs.camera == 0, obs.camera == 1
    kl, il = np.unique(key[left], return_index=True)
    kr, ir = np.unique(key[right], return_index=True)
    _, a, b = np.intersect1d(kl, kr, assume_unique=True, return_indices=True)
    li, ri = np.flatnonzero(left)[il[a]], np.flatnonzero(right)[ir[b]]
    return obs.uv_px[li], obs.uv_px[ri], np.hypot(obs.sigma_px[li], obs.sigma_px[ri])


def sparse_stereo_pairs(
    img_l: np.ndarray, img_r: np.ndarray, n: int = 600
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corners of the left image tracked into the right one (pyramidal LK, forward-backward within
    0.1 px): pixels ``(K, 2)`` each, and their sigma (K,) from the forward-backward disagreement."""
    gl = img_l if img_l.ndim == 2 else cv2.cvtColor(img_l, cv2.COLOR_BGR2GRAY)
    gr = img_r if img_r.ndim == 2 else cv2.cvtColor(img_r, cv2.COLOR_BGR2GRAY)
    p0 = cv2.goodFeaturesToTrack(gl, n, 0.01, 5)
    if p0 is None:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    lk = {
        "winSize": (15, 15),
        "maxLevel": 3,
        "criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
    }
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(gl, gr, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(gr, gl, p1, None, **lk)
    fb = np.linalg.norm((p0 - p0b).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < 0.1)
    return p0.reshape(-1, 2)[ok].astype(float), p1.reshape(-1, 2)[ok].astype(float), np.maximum(fb[ok], 0.02)


def epipolar_offset(
    left: Camera,
    right: Camera,
    T_right_left: np.ndarray,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    sigma_px: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
    calib_sigma_deg: tuple[float, float] = (0.0, 0.0),
) -> tuple[list[MountEstimate], float]:
    """The right camera's turn against ``T_right_left`` from the tracks' distance to their epipolar lines.

    The signed distance ``d`` (right pixels) is fitted robustly as ``d = a (1 + y^2) + b x`` (``x``,
    ``y`` the left point's normalised coordinates): the right camera turned about the left's x axis
    by ``a / f`` (a vertical disparity) and about its z axis by ``b / f``. A turn about y or a
    baseline change keeps the epipolar geometry and is not seen here.

    Returns
    -------
    The ``stereo_x_deg`` and ``stereo_z_deg`` estimates and the RMS normalised residual.
    """
    if len(uv_left) < 20:
        return [], math.nan
    xl = np.c_[left.undistort_normalized(uv_left), np.ones(len(uv_left))]
    xr = np.c_[right.undistort_normalized(uv_right), np.ones(len(uv_right))]
    R, t = T_right_left[:3, :3], T_right_left[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    line = xl @ (tx @ R).T  # (K, 3) epipolar lines in the right normalised image
    f = float(right.intrinsics[1])
    # The baseline runs along -x of the right camera: a line's normal points along +-y; sign it so
    # that a positive distance is the right point below its line (image v grows downwards).
    sgn = np.sign(line[:, 1])
    d = f * sgn * np.einsum("ki,ki->k", xr, line) / np.hypot(line[:, 0], line[:, 1])
    # A turn t about x moves a normalised y to (y + t) / (1 - t y) ~ y + t (1 + y^2); about z, by t x.
    A = np.stack([1.0 + xl[:, 1] ** 2, xl[:, 0]], axis=1)
    wc = 1.0 / np.maximum(sigma_px, 1e-3) ** 2
    coef, N, res, scatter, _ = _huber_fit(A, d, wc, config.huber_k)
    s = np.sqrt(np.diag(np.linalg.inv(N))) * max(1.0, scatter)
    cx, cz = calib_sigma_deg
    est = [
        _estimate("stereo_x_deg", math.degrees(coef[0] / f), math.degrees(s[0] / f), "stereo", config, cx),
        _estimate("stereo_z_deg", math.degrees(coef[1] / f), math.degrees(s[1] / f), "stereo", config, cz),
    ]
    return est, scatter


# ------------------------------------------------------------------ the survey's checks


def visual_poses(start: SparseStart, T_start: np.ndarray, prior_scale: float = 1e6) -> np.ndarray:
    """``(U, 4, 4)`` the used frames' poses from their images alone: step one of the bundle adjustment
    again, its readings' priors ``prior_scale`` times wider (sigmas a thousand times: the gauge is
    still placed where the readings put it, but no relative pose is pulled towards them).

    ``T_start`` (F, 4, 4): the survey's adjusted poses, where the iterations start."""
    p = on_used_frames(start.problem, start.used)
    weak = replace(p, pose_prior_cov=p.pose_prior_cov * prior_scale)
    cfg = ba.BAConfig(robust_iterations=3)
    pts = start.pose_points
    if pts.size > cfg.pose_points:
        pts = ba.sample_pose_points(weak.obs, cfg.pose_points, len(start.used), cfg.min_views, cfg.seed)
    sub, _ = subproblem(weak, pts)
    return ba.bundle_adjust_poses(sub, cfg, T_start=T_start[start.used]).T_vehicle_left


def check_sweep(
    inputs: SurveyInputs,
    start: SparseStart,
    T_survey: np.ndarray,
    points: np.ndarray,
    sigma_z: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> MountCheck:
    """The multi-view survey's mount check: its poses, its points against the prior, its stereo tracks.

    Parameters
    ----------
    inputs : the survey's inputs (rig, readings, their pose covariance, the prior).
    start : the bundle adjustment's start (its tracks and used frames): ``visual_poses`` are compared
        with the kinematic ones.
    T_survey : (F, 4, 4) the survey's adjusted poses.
    points, sigma_z : (N, 3) the dense points (vehicle frame) and (N,) their vertical 1-sigma.
    """
    rig, sweep = inputs.rig, inputs.sweep
    used = start.used
    est: list[MountEstimate] = []
    scatter: dict = {}
    if len(used) >= 3:
        e, scatter["poses"] = poses_offset(
            rig, sweep.readings_deg[used], visual_poses(start, T_survey), inputs.pose_cov[used], config
        )
        est += e
    est += _prior_and_stereo(
        inputs, points, sigma_z, len(sweep), stereo_pairs(start.problem.obs), config, scatter
    )
    return _check(inputs, est, scatter)


def check_pair(
    inputs: SurveyInputs,
    frame: int,
    images: tuple[np.ndarray, np.ndarray],
    points: np.ndarray,
    sigma_z: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> MountCheck:
    """The single-view survey's mount check: its points against the prior and the pair's epipolar
    residual (one frame has no relative motion to compare with the chain's)."""
    scatter: dict = {}
    est = _prior_and_stereo(inputs, points, sigma_z, 1, sparse_stereo_pairs(*images), config, scatter)
    return _check(inputs, est, scatter)


def _prior_and_stereo(
    inputs: SurveyInputs,
    points,
    sigma_z,
    n_frames: int,
    pairs: tuple,
    config: MountCheckConfig,
    scatter: dict,
) -> list[MountEstimate]:
    """The two references both surveys share: the points against a measured prior (never a guess prior:
    ``_prior_is_measured``), over ``n_frames`` frames' placement noise, and the stereo ``pairs``' epipolar
    residual; their scatter goes into ``scatter``."""
    rig = inputs.rig
    est: list[MountEstimate] = []
    if _prior_is_measured(inputs):
        e, scatter["prior"], _ = prior_offset(
            points, sigma_z, inputs.surface.dem, placement_noise(n_frames), config, *_mount_prior(inputs)
        )
        est += e
    e, scatter["stereo"] = epipolar_offset(
        rig.camera("left"), rig.camera("right"), rig.T("T_right_left"), *pairs, config, _stereo_sigma_deg(rig)
    )
    return est + e


def _prior_is_measured(inputs: SurveyInputs) -> bool:
    """Whether the prior is a measurement of this ground to hold the survey against (not a guess such as the
    design, nor the refined prior a first pass over a guess made: ``survey.guess_prior``)."""
    return inputs.config.prior_kind != "guess"


def _mount_prior(inputs: SurveyInputs) -> tuple[np.ndarray, float]:
    """The rig's calibration covariance of the offset and the camera's range, at the sweep's boom reading."""
    boom = float(np.median(inputs.sweep.readings_deg[:, 1]))
    _, c, _ = _cabin_geometry(inputs.rig, boom)
    return rig_mount_covariance(inputs.rig, boom), float(np.hypot(c[0], c[1]))


def _stereo_sigma_deg(rig: Rig) -> tuple[float, float]:
    """The rig's calibration sigma of ``T_right_left``'s turn about x and z (0 when it states none)."""
    cov = rig.transforms["T_right_left"].covariance if "T_right_left" in rig.transforms else None
    if cov is None:
        return 0.0, 0.0
    return math.degrees(math.sqrt(cov[0][0])), math.degrees(math.sqrt(cov[2][2]))


def _check(inputs: SurveyInputs, est: list[MountEstimate], scatter: dict) -> MountCheck:
    refs = {e.reference for e in est}
    seen = {"roll_deg", "x_m", "y_m"} if "poses" in refs else set()
    if "prior" in refs:  # as the DEM's tilt and offset
        seen |= {"pitch_deg", "z_m"}
    unseen = tuple(c for c in COMPONENTS if c not in seen)
    rec = (inputs.record or {}).get("rig")
    rig = rec["path"] if rec else f"'{inputs.rig.name}'"
    return MountCheck(tuple(est), unseen, rig, {k: float(v) for k, v in scatter.items()})


# ------------------------------------------------------------------ refining the rig by the check


@dataclass(frozen=True)
class MountRefinement:
    """The rig corrected by what the poses saw, and the survey it first gave."""

    rig: Rig
    """The rig with ``T_boom_left`` moved by ``applied`` (everything else as it was)."""
    applied: dict
    """``roll_deg``, ``x_m``, ``y_m``: the poses' estimates applied (their pitch, yaw and vertical
    shift cannot be seen by them and stay as the rig had them)."""
    before: Dem
    """The first survey's DEM, with the rig as given."""
    area_before_m2: float
    """Its area."""
    check_before: dict
    """Its ``mount_check``."""

    def summary(self, after: Dem, area_after_m2: float) -> dict:
        """survey.json's ``mount_refine``: what was applied and how much the DEM moved by it."""
        a = after.elevation
        if after.grid == self.before.grid:
            b = self.before.elevation
        else:  # another grid (a placement moved by control points): the first DEM at the second's cells
            b = self.before.grid.sample(self.before.elevation, *after.grid.centers())
        dz = (a - b)[np.isfinite(a) & np.isfinite(b)]
        return {
            "applied": self.applied,
            "T_boom_left": self.rig.T("T_boom_left").tolist(),
            "dem_change_m": {
                "cells": int(dz.size),
                "median": float(np.median(dz)) if dz.size else None,
                "std": float(np.std(dz)) if dz.size else None,
                "max_abs": float(np.abs(dz).max()) if dz.size else None,
            },
            "area_m2": {"before": self.area_before_m2, "after": area_after_m2},
            "mount_check_before": self.check_before,
        }


def refined_rig(rig: Rig, check: dict, boom_deg: float) -> tuple[Rig, dict]:
    """``rig`` with ``T_boom_left`` moved by the poses' estimates of ``check`` (``MountCheck.to_dict``).

    Only what the poses see (roll, horizontal shift, in the cabin frame at ``boom_deg``) is applied;
    without poses' estimates (a single pair, under three frames) the rig comes back as it was."""
    est = {e["name"]: e["value"] for e in check["estimates"] if e["reference"] == "poses"}
    if not est:
        return rig, {}
    T_cb, c, _ = _cabin_geometry(rig, boom_deg)
    d = np.r_[math.radians(est["roll_deg"]), 0.0, 0.0, est["x_m"], est["y_m"], 0.0]
    X = invert(T_cb) @ mount_motion(d, c) @ T_cb @ rig.T("T_boom_left")
    tr = rig.transforms["T_boom_left"]
    moved = Transform(tr.name, X, tr.covariance, tr.rms, tr.rms_unit, "survey")
    return rig.with_transform(moved), {k: est[k] for k in ("roll_deg", "x_m", "y_m")}
