"""The three references' fits of the mount offset: the poses against the kinematic chain, the survey's
heights against the LiDAR prior, the stereo tracks against the epipolar lines."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...camera import Camera
from ...geometry import from_rotvec, invert, make_T, rotvec
from ...io.dem import Dem
from ...kinematics import T_cabin_boom, T_vehicle_cabin
from ...rig import Rig
from ..ba.gauge import JOINT_SIGMAS_DEG, pose_delta
from .motion import mount_motion, observable_by_poses, rig_offset_covariance
from .records import MountCheckConfig, MountEstimate, make_estimate


def poses_offset(
    rig: Rig,
    readings_deg: np.ndarray,
    T_visual: np.ndarray,
    pose_cov: np.ndarray,
    config: MountCheckConfig = MountCheckConfig(),
) -> tuple[list[MountEstimate], float, np.ndarray]:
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
    The ``roll_deg``, ``x_m`` and ``y_m`` estimates (their sigmas with the rig's calibration covariance
    added), the RMS normalised residual, and the fit's own ``(3, 3)`` covariance of roll (rad), x, y (m):
    what the sweep measures, without the rig's statement (``refine.refined_rig`` weighs the two).
    """
    r = np.asarray(readings_deg, float)
    info = np.linalg.inv(pose_cov)
    p, H, scatter = _fit_chain(T_visual, _chain_poses(rig, r), info)
    cov = np.linalg.inv(H) * max(1.0, scatter**2)
    s = np.sqrt(np.diag(cov))
    boom = float(np.median(r[:, 1]))
    P = observable_by_poses(rig, boom)
    # The rig's own statement of the camera's place: its mount and the cabin frame it hangs in (s2v keeps the
    # cabin LiDAR's x, y at CAD: a 3 cm offset there is no knocked mount).
    sc = np.sqrt(np.diag(P @ rig_offset_covariance(rig, boom) @ P.T))
    est = [
        make_estimate(
            "roll_deg", math.degrees(p[7]), math.degrees(s[7]), "poses", config, math.degrees(sc[0])
        ),
        make_estimate("x_m", p[8], s[8], "poses", config, sc[3]),
        make_estimate("y_m", p[9], s[9], "poses", config, sc[4]),
    ]
    return est, scatter, cov[7:, 7:]


def _chain_poses(rig: Rig, r: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The model of :func:`poses_offset`: the frames' left-camera poses ``(F, 4, 4)`` at the readings
    ``r`` (F, 4 deg) as a function of its ten parameters: the gauge's rotation vector and shift, the
    boom IMU offset ``e`` (rad), and the offset's roll (rad), x and y (m)."""
    T_vc = T_vehicle_cabin(np.radians(r[:, 0] + rig.arm.swing_offset_deg))
    X = rig.T("T_boom_left")
    boom0 = np.radians(r[:, 1] + rig.boom_joint.imu_offset_deg)
    centres = (T_cabin_boom(rig, boom0) @ X)[:, :3, 3]
    free = [0, 3, 4]  # roll, x, y of ``delta``

    def predict(p: np.ndarray) -> np.ndarray:
        G = make_T(from_rotvec(p[None, :3])[0], p[3:6])
        d = np.zeros(6)
        d[free] = p[7:]
        M = np.stack([mount_motion(d, c) for c in centres])
        return G @ T_vc @ M @ T_cabin_boom(rig, boom0 + p[6]) @ X

    return predict


def _fit_chain(
    T_visual: np.ndarray, predict: Callable[[np.ndarray], np.ndarray], info: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Gauss-Newton (numeric Jacobian) of the chain's ten parameters on the poses' residuals weighted by
    ``info`` (F, 6, 6): the parameters, their last normal matrix and the RMS normalised residual."""
    F = len(T_visual)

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
    return p, H, math.sqrt(chi2 / dof)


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
    cells = _cell_differences(points, sigma_z, prior)
    if cells is None:
        return [], math.nan, 0
    x, y, dz, var = cells
    if len(x) < 10:
        return [], math.nan, int(len(x))
    coef, s, scatter, r0 = _polar_fit(x, y, dz, var, prior, noise.yaw_sigma_deg, config.huber_k)
    # The tilt along the range is what a pitch of the camera does to every frame's points; along the
    # swing, what the sweep's placement tilted across does. The systematic placement errors come on top.
    s_range = math.hypot(math.degrees(s[1]), noise.pitch_sigma_deg)
    s_across = math.hypot(math.degrees(s[2]), noise.pitch_sigma_deg)
    C = np.zeros((6, 6)) if mount_cov is None else np.asarray(mount_cov, float)
    j = np.zeros(6)
    j[1], j[5] = r0 - camera_range_m, 1.0
    c_tilt, c_off = math.degrees(math.sqrt(C[1, 1])), math.sqrt(max(float(j @ C @ j), 0.0))
    est = [
        make_estimate("dem_tilt_deg", math.degrees(math.atan(coef[1])), s_range, "prior", config, c_tilt),
        make_estimate("dem_tilt_across_deg", math.degrees(math.atan(coef[2])), s_across, "prior", config),
        make_estimate("dem_offset_m", coef[0], math.hypot(s[0], noise.z_sigma_m), "prior", config, c_off),
    ]
    return est, scatter, int(len(x))


def _cell_differences(
    points: np.ndarray, sigma_z: np.ndarray, prior: Dem
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Per prior cell the LiDAR observed and the survey has points in: the points' mean x, y, their
    weighted height minus the prior's, and that difference's variance (K,) each; None under 20 points."""
    g = prior.grid
    row, col, inside = g.index(points[:, 0], points[:, 1])
    z_prior = prior.elevation[row, col]
    s_prior = prior.band("sigma")[row, col] if "sigma" in prior.bands else np.full(len(points), 0.03)
    observed = prior.bands["filled"][row, col] == 0 if "filled" in prior.bands else np.ones(len(points), bool)
    ok = inside & observed & np.isfinite(z_prior) & np.isfinite(s_prior) & np.isfinite(points[:, 2])
    ok &= np.isfinite(sigma_z) & (sigma_z > 0)
    if ok.sum() < 20:
        return None
    cell = (row * g.nx + col)[ok]
    _, inv = np.unique(cell, return_inverse=True)
    w = 1.0 / sigma_z[ok] ** 2
    sw = np.bincount(inv, w)
    dz = np.bincount(inv, w * (points[ok, 2] - z_prior[ok])) / sw
    # Cell mean positions, and the prior's own cell sigma (its LiDAR returns) beside the points' mean.
    x = np.bincount(inv, points[ok, 0]) / np.bincount(inv)
    y = np.bincount(inv, points[ok, 1]) / np.bincount(inv)
    var = np.bincount(inv, s_prior[ok] ** 2) / np.bincount(inv) + 1.0 / sw
    return x, y, dz, var


def _polar_fit(
    x: np.ndarray,
    y: np.ndarray,
    dz: np.ndarray,
    var: np.ndarray,
    prior: Dem,
    yaw_sigma_deg: float,
    huber_k: float,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The robust fit ``dz = a + b (r - r0) + c r0 (phi - phi0)`` of :func:`prior_offset`: ``[a, b, c]``,
    their 1-sigma (the swing placement's turn by ``yaw_sigma_deg`` included), the robust RMS normalised
    residual and the mean range ``r0`` (m)."""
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
    coef, N, res, scatter, u = _huber_fit(A, dz, wc, huber_k)
    Ninv = np.linalg.inv(N)
    cov = Ninv * max(1.0, scatter**2)
    L = Ninv @ (A.T * (wc * u))
    j_yaw = L @ yaw_dz
    cov = cov + np.outer(j_yaw, j_yaw) * math.radians(yaw_sigma_deg) ** 2
    return coef, np.sqrt(np.diag(cov)), scatter, r0


def _slopes(dem: Dem, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The DEM's height gradient (dz/dx, dz/dy) at points, by central differences of its interpolation."""
    e = dem.grid.cell_m
    h = dem.elevation
    hx = (dem.grid.sample(h, x + e, y) - dem.grid.sample(h, x - e, y)) / (2 * e)
    hy = (dem.grid.sample(h, x, y + e) - dem.grid.sample(h, x, y - e)) / (2 * e)
    return hx, hy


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
        make_estimate(
            "stereo_x_deg", math.degrees(coef[0] / f), math.degrees(s[0] / f), "stereo", config, cx
        ),
        make_estimate(
            "stereo_z_deg", math.degrees(coef[1] / f), math.degrees(s[1] / f), "stereo", config, cz
        ),
    ]
    return est, scatter
