"""The LiDAR-to-camera extrinsic (and the LiDAR's range offset) that puts a LiDAR's board points on the
camera's board planes, with its covariance.

The residual of every point is its range error: how far along its ray the point is from where the ray
meets the camera's plane of its board (the LiDAR's noise is along its rays; robust soft-L1 loss, scipy
``least_squares``), optionally with the LiDAR's range offset (Kim et al., ICRA 2021: an unmodelled offset
of a few cm becomes a few cm of translation). Covariance: cluster-robust (sandwich) estimate with one
cluster per pose, because the camera's plane error is shared by all points of a pose, which a plain
``(J^T J)^-1 s^2`` would treat as independent; optionally the leave-one-pose-out jackknife.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import CalibrationError
from ..geometry import invert, rotvec
from .planes import apply_left_perturbation


@dataclass(frozen=True)
class PoseObs:
    """One board pose: the camera's plane and the LiDAR points on the board."""

    pose: str
    n_cam: np.ndarray
    """Board plane unit normal in the camera frame (pointing away from the camera)."""
    d_cam: float
    """Plane offset: ``n_cam . p = d_cam`` for points on the board (m)."""
    T_cam_board: np.ndarray
    points_lidar: np.ndarray = field(repr=False)
    """Board points ``(N, 3)`` in the LiDAR frame."""


@dataclass(frozen=True)
class L2CSolution:
    T_cam_lidar: np.ndarray
    range_offset_m: float
    covariance: np.ndarray
    """6x6 left-perturbation covariance [rotvec rad, translation m] of ``T_cam_lidar``."""
    range_offset_sigma_m: float
    rms_m: float
    per_pose_rms_m: np.ndarray
    residuals_m: np.ndarray = field(repr=False)
    offset_covariance: np.ndarray | None = None
    """Covariance ``(6,)`` of ``T_cam_lidar``'s parameters with the range offset (m); None when the offset
    was not estimated."""


def check_normals(normals: np.ndarray, max_condition: float, what: str) -> float:
    """Condition number of stacked plane normals ``(K, 3)``; CalibrationError when they do not span 3D."""
    if len(normals) < 3:
        raise CalibrationError(
            f"{what}: only {len(normals)} usable board pose(s); need >= 3 (better 10+) with the board tilted differently "
            "(left/right, up/down, and facing the sensors)"
        )
    s = np.linalg.svd(np.asarray(normals), compute_uv=False)
    cond = float(s[0] / max(s[-1], 1e-12))
    if cond > max_condition:
        raise CalibrationError(
            f"{what}: board normals do not span 3D (condition number {cond:.0f} > {max_condition:g}); add poses with the "
            "board tilted 20-40 degrees about its horizontal and its vertical axis, in both directions"
        )
    return cond


def solve_planes(
    obs: list[PoseObs],
    T0_cam_lidar: np.ndarray,
    sigma_m: float,
    estimate_offset: bool = True,
    offset0_m: float = 0.0,
) -> L2CSolution:
    """Minimise the range residuals of LiDAR board points against the camera's board planes.

    Parameters
    ----------
    obs
        Poses with camera planes and LiDAR points.
    T0_cam_lidar
        Starting extrinsic.
    sigma_m
        LiDAR range noise (sets the robust loss scale).
    estimate_offset
        Also estimate the range offset ``o``: a measured point ``p`` is at true range ``|p| - o``.
    """
    from scipy.optimize import least_squares

    P = np.concatenate([o.points_lidar for o in obs])
    idx = np.concatenate([np.full(len(o.points_lidar), i) for i, o in enumerate(obs)])
    N = np.array([o.n_cam for o in obs])[idx]
    D = np.array([o.d_cam for o in obs])[idx]
    rng_m = np.linalg.norm(P, axis=1)
    u = P / rng_m[:, None]
    npar = 7 if estimate_offset else 6

    # Residual: the range error along each ray, not the point-to-plane distance. A LiDAR's noise is along
    # its rays; with the noisy point inside the Jacobian, the point-to-plane cost's expectation carries a
    # term sigma^2 * sum (n . R u)^2 that depends on the rotation (errors in variables), and minimising it
    # turns the rays towards grazing incidence. On the standard simulated capture that biased the cabin
    # LiDAR by ~0.1 deg and ~0.9 cm (Monte Carlo over noise draws, same board poses). The range residual
    # ``|p| - o - rho(x)`` (rho: where the ray meets the camera's plane) has the noise alone as its error.
    def parts(x):
        off = x[6] if estimate_offset else offset0_m
        T = apply_left_perturbation(x, T0_cam_lidar)
        a = (u @ T[:3, :3].T * N).sum(axis=1)  # cos(incidence) in the camera frame
        a = np.where(np.abs(a) < 0.1, np.copysign(0.1, a), a)  # grazing rays: bounded, not infinite
        rho = (D - N @ T[:3, 3]) / a
        return T, a, rho, rng_m - off - rho

    def model(x):
        return parts(x)[3]

    def jac(x):
        # Left perturbation [w, v] of T: d rho / dw = -((t + rho R u) x n) / a, d rho / dv = -n / a.
        T, a, rho, _ = parts(x)
        pm = T[:3, 3] + rho[:, None] * (u @ T[:3, :3].T)  # the model point on the plane
        J = np.empty((len(P), npar))
        J[:, :3] = np.cross(pm, N) / a[:, None]
        J[:, 3:6] = N / a[:, None]
        if estimate_offset:
            J[:, 6] = -1.0
        return J

    x0 = np.zeros(npar)
    if estimate_offset:
        x0[6] = offset0_m
    f_scale = max(2.0 * sigma_m, 1e-4)
    sol = least_squares(
        model,
        x0,
        jac=jac,
        loss="soft_l1",
        f_scale=f_scale,
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    # Re-linearise at the solution (small-angle jac is exact there) and form the sandwich covariance.
    x = sol.x
    r = model(x)
    J = jac(np.concatenate([x[:6], x[6:]]))
    z = (r / f_scale) ** 2
    w = 1.0 / np.sqrt(1.0 + z)  # soft_l1 IRLS weights
    A = (J * w[:, None]).T @ J
    Ainv = np.linalg.pinv(A)
    G = len(obs)
    g = np.zeros((G, npar))
    np.add.at(g, idx, J * (w * r)[:, None])
    B = g.T @ g
    dof = max(len(P) - npar, 1)
    cov_cluster = Ainv @ B @ Ainv * (G / max(G - 1, 1)) * ((len(P) - 1) / dof)
    s2 = float(np.sum(w * r**2) / dof)
    cov_iid = Ainv * s2
    # The larger of the two: the cluster estimate is noisy with few poses, the iid one too small when
    # the camera planes carry error.
    cov = cov_cluster if np.trace(cov_cluster[:6, :6]) >= np.trace(cov_iid[:6, :6]) else cov_iid
    T = apply_left_perturbation(x, T0_cam_lidar)
    # The perturbation is about T0; the last pass starts at the previous solution, so the increment is
    # tiny and the covariance holds at T as well.
    cov6 = cov[:6, :6]
    per = np.sqrt(np.bincount(idx, r**2, G) / np.maximum(np.bincount(idx, None, G), 1))
    return L2CSolution(
        T_cam_lidar=T,
        range_offset_m=float(x[6]) if estimate_offset else offset0_m,
        covariance=cov6,
        range_offset_sigma_m=float(np.sqrt(cov[6, 6])) if estimate_offset else 0.0,
        rms_m=float(np.sqrt(np.mean(r**2))),
        per_pose_rms_m=per,
        residuals_m=r,
        offset_covariance=cov[:6, 6].copy() if estimate_offset else None,
    )


def jackknife_covariance(
    obs: list[PoseObs], sol: L2CSolution, sigma_m: float, estimate_offset: bool
) -> L2CSolution:
    """Replace the covariance by the leave-one-pose-out jackknife where that is larger (per parameter)."""
    T = sol.T_cam_lidar
    xs = []
    for k in range(len(obs)):
        s = solve_planes(obs[:k] + obs[k + 1 :], T, sigma_m, estimate_offset, sol.range_offset_m)
        D = s.T_cam_lidar @ invert(T)
        xs.append(np.concatenate([rotvec(D[:3, :3]), D[:3, 3], [s.range_offset_m - sol.range_offset_m]]))
    X = np.array(xs)
    n = len(obs)
    Xc = X - X.mean(axis=0)
    cov_jk = (n - 1) / n * Xc.T @ Xc
    cov6 = cov_jk[:6, :6]
    # Keep the larger of the two estimates, axis by axis, with the jackknife's correlations.
    s_old = np.sqrt(np.diag(sol.covariance))
    s_jk = np.sqrt(np.diag(cov6))
    scale = np.maximum(s_old, s_jk) / np.maximum(s_jk, 1e-15)
    cov6 = cov6 * np.outer(scale, scale)
    if not estimate_offset:
        return replace(sol, covariance=cov6)
    off_sigma = max(sol.range_offset_sigma_m, float(np.sqrt(cov_jk[6, 6])))
    off_scale = off_sigma / max(float(np.sqrt(cov_jk[6, 6])), 1e-15)
    cross = cov_jk[:6, 6] * scale * off_scale
    return replace(sol, covariance=cov6, range_offset_sigma_m=off_sigma, offset_covariance=cross)


def solve_at_offset(
    obs: list[PoseObs], free: L2CSolution, sigma_m: float, offset_m: float, offset_sigma_m: float
) -> L2CSolution:
    """The extrinsic with the range offset held at ``offset_m`` (1-sigma ``offset_sigma_m``), from the
    solution ``free`` that estimated it.

    The extrinsic is the best fit at that offset; its covariance is ``free``'s conditioned on the offset
    and widened by the offset's own uncertainty through their correlation:
    ``C66 - c c^T / C_oo + c c^T offset_sigma^2 / C_oo^2`` (``c``: ``free.offset_covariance``).
    """
    sol = solve_planes(obs, free.T_cam_lidar, sigma_m, False, offset_m)
    c = free.offset_covariance
    c_oo = free.range_offset_sigma_m**2
    cov = free.covariance
    if c is not None and c_oo > 0:
        cov = cov - np.outer(c, c) / c_oo * (1.0 - offset_sigma_m**2 / c_oo)
    return replace(sol, covariance=cov, range_offset_sigma_m=offset_sigma_m)
