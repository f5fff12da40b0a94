"""The pose priors from the joint sensors and the gauge they fix.

Pose convention: ``T_vehicle_left`` (camera to vehicle). A pose increment ``d = [w, rho]`` (rotation vector in
rad, translation in m) is a *left* perturbation in the vehicle frame, ``R <- exp(w) R``,
``t <- exp(w) t + rho``, the same one ``BAProblem.pose_prior_cov`` is expressed in. With the vehicle origin
on the swing axis, a swing-encoder error is then a pure rotation ``w`` about z.
"""

from __future__ import annotations

import numpy as np

from ...errors import ParameterError
from ...geometry import from_rotvec, make_T, rotvec, skew, so3_left_jacobian_inv
from ...kinematics import T_vehicle_sensor, joints_from_readings

JOINT_SIGMAS_DEG = (2.0, 0.1, 0.1, 0.1)
"""1-sigma of each joint reading, swing, boom, stick and bucket (the paper: swing encoder 2 deg, boom IMU 0.1 deg)."""


def pose_delta(T: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Left-perturbation coordinates ``(..., 6)`` [rotvec, translation] of ``T`` relative to ``T0``.

    ``T = make_T(exp(w), rho) @ T0``: ``w = log(R R0^T)``, ``rho = t - exp(w) t0``.
    """
    dR = T[..., :3, :3] @ np.swapaxes(T0[..., :3, :3], -1, -2)
    w = rotvec(dR.reshape(-1, 3, 3)).reshape(dR.shape[:-2] + (3,))
    rho = T[..., :3, 3] - np.einsum("...ij,...j->...i", dR, T0[..., :3, 3])
    return np.concatenate([w, rho], axis=-1)


def apply_delta(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``make_T(exp(w), rho) @ T`` for stacks ``T (F, 4, 4)``, ``d (F, 6)``."""
    return make_T(from_rotvec(d[:, :3]), d[:, 3:]) @ T


def settle_gauge(
    T: np.ndarray, X: np.ndarray, T0: np.ndarray, prior_cov: np.ndarray, iterations: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Move the whole reconstruction rigidly to where the pose priors put it.

    A rigid motion of every pose and point together leaves every reprojection unchanged: only the
    joint-reading priors fix it, and weakly (2 deg per swing reading, 0.17 deg for the mean of 140),
    so Levenberg-Marquardt, whose steps are sized by the images, stops long before it has travelled
    along that direction (measured: 0.55 deg of yaw left on crater-slope, where the same priors put
    the true relative poses 0.19 deg off). This solves that 6-parameter problem on its own: Gauss-Newton on a common left
    perturbation ``G`` of all poses, ``T_k <- G T_k``, ``X <- G X``, minimising the prior cost.
    """
    info = np.linalg.inv(prior_cov)
    T = np.array(T, dtype=np.float64, copy=True)
    X = np.array(X, dtype=np.float64, copy=True)
    for _ in range(iterations):
        e, J, _ = prior_terms(T, T0, info)
        JtL = np.swapaxes(J, 1, 2) @ info
        H = np.einsum("fij,fjk->ik", JtL, J)
        g = np.einsum("fij,fj->i", JtL, e)
        xi = -np.linalg.solve(H, g)
        G = make_T(from_rotvec(xi[:3][None])[0], xi[3:])
        T = G @ T
        X = X @ G[:3, :3].T + G[:3, 3]
        if np.abs(xi).max() < 1e-12:
            break
    return T, X


def pose_prior_covariance(
    rig,
    joints_readings_deg: np.ndarray,
    sigmas_deg: tuple[float, float, float, float] = JOINT_SIGMAS_DEG,
    floor_deg: float = 0.05,
    floor_m: float = 0.002,
    step_deg: float = 1e-3,
) -> np.ndarray:
    """Covariance ``(F, 6, 6)`` of each frame's left-camera pose from the joint sensors' accuracies.

    Parameters
    ----------
    rig : Rig
        Calibrated rig (kinematic chain and ``T_boom_left``).
    joints_readings_deg : (F, 4) array
        Swing, boom, stick and bucket readings per frame, degrees.
    sigmas_deg : 4 floats
        1-sigma of each reading (the paper: swing encoder 2 deg, boom IMU 0.1 deg).
    floor_deg, floor_m : float
        Isotropic floor added to the rotation / translation (boom vibration, mount play), so the
        covariance is never singular; the stick and bucket do not move the camera at all.
    step_deg : float
        Central-difference step of the numerical Jacobian.

    Returns
    -------
    (F, 6, 6) array
        Covariance of the left perturbation [rotation vector (rad), translation (m)] of ``T_vehicle_left``
        (see :func:`pose_delta`).
    """
    r = np.atleast_2d(np.asarray(joints_readings_deg, dtype=np.float64))
    if r.shape[-1] != 4:
        raise ParameterError(f"joint readings must be (F, 4) [swing, boom, stick, bucket], got {r.shape}")

    def pose(rd: np.ndarray) -> np.ndarray:
        return T_vehicle_sensor(rig, joints_from_readings(rig, *rd.T), "left")

    T0 = pose(r)
    J = np.zeros((len(r), 6, 4))
    for j in range(4):  # four joints, each evaluated for every frame at once
        e = np.zeros(4)
        e[j] = step_deg
        J[:, :, j] = (pose_delta(pose(r + e), T0) - pose_delta(pose(r - e), T0)) / (2 * step_deg)
    s2 = np.asarray(sigmas_deg, dtype=np.float64) ** 2
    cov = np.einsum("fij,j,fkj->fik", J, s2, J)
    cov += np.diag(np.r_[np.full(3, np.radians(floor_deg) ** 2), np.full(3, floor_m**2)])
    return cov


def prior_terms(T: np.ndarray, T0: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual ``e (F,6)``, Jacobian ``(F,6,6)`` wrt the left perturbation, and cost of the pose priors."""
    e = pose_delta(T, T0)
    J = np.zeros((len(T), 6, 6))
    J[:, :3, :3] = so3_left_jacobian_inv(e[:, :3])
    J[:, 3:, :3] = -skew(e[:, 3:])
    J[:, 3:, 3:] = np.eye(3)
    cost = float(np.einsum("fi,fij,fj->", e, info, e))
    return e, J, cost
