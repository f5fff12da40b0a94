"""Camera poses of the sweep: from the joint readings, between used frames, and from tracked points.

``kinematic_poses``: every frame's left camera through the calibrated chain. ``interpolate_poses``:
the frames not used, in time between their used neighbours. ``se3_power``: a rigid motion scaled
(the on-line tracker's constant-velocity prediction). ``pose_from_pnp``: a frame's pose from the
keyframes' stereo points it sees. ``align_chain``: the tracked chain placed on the readings.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import Camera
from ..geometry import from_rotvec, invert, make_T, rotvec
from ..kinematics import T_vehicle_sensor, joints_from_readings
from ..rig import Rig


def kinematic_poses(rig: Rig, readings_deg: np.ndarray) -> np.ndarray:
    """(F, 4, 4) T_vehicle_left from the joint readings through the calibrated chain."""
    r = np.asarray(readings_deg, float)
    return T_vehicle_sensor(rig, joints_from_readings(rig, r[:, 0], r[:, 1], r[:, 2], r[:, 3]), "left")


def interpolate_poses(T: np.ndarray, used: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Poses of the frames not in ``used``, interpolated in time between their used neighbours.

    Rotation by the scaled relative rotation (slerp), camera centre linearly (over 1.5 degrees of
    swing the chord is within 0.4 mm of the arc); before the first or after the last used frame the
    motion of the nearest two is extrapolated.
    """
    out = T.copy()
    used = np.sort(np.asarray(used, np.int64))
    miss = np.setdiff1d(np.arange(len(T)), used)
    if len(used) < 2 or miss.size == 0:
        return out
    i = np.clip(np.searchsorted(used, miss) - 1, 0, len(used) - 2)
    a, b = used[i], used[i + 1]
    s = (t_s[miss] - t_s[a]) / np.maximum(t_s[b] - t_s[a], 1e-9)
    Ra = T[a, :3, :3]
    rv = rotvec(T[b, :3, :3] @ np.swapaxes(Ra, 1, 2))
    out[miss, :3, :3] = from_rotvec(rv * s[:, None]) @ Ra
    out[miss, :3, 3] = T[a, :3, 3] + s[:, None] * (T[b, :3, 3] - T[a, :3, 3])
    return out


def se3_power(D: np.ndarray, s: float) -> np.ndarray:
    """``D ** s`` for a rigid transform: the screw motion scaled, in closed form.

    The rotation vector ``w`` scales by ``s``; the translation is ``V(s w) s u`` with ``u = V(w)^-1 t``
    the screw's log translation and ``V(w) = I + (1 - cos a) / a^2 [w]x + (a - sin a) / a^3 [w]x^2``
    (``a = |w|``): ``expm(s logm(D))`` without scipy.linalg's matrix functions.
    """
    k = int(round(s))
    if abs(s - k) < 1e-9 and k >= 0:
        # An integer power (frames evenly spaced in time).
        return np.linalg.matrix_power(D, k)
    w = rotvec(D[:3, :3])
    u = np.linalg.solve(_V(w), D[:3, 3])
    return make_T(from_rotvec(s * w), _V(s * w) @ (s * u))


def _V(w: np.ndarray) -> np.ndarray:
    """``V(w)`` of ``se3_power``: the left Jacobian of SO(3) at rotation vector ``w``."""
    a = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if a < 1e-6:  # series of both coefficients
        b, c = 0.5 - a * a / 24, 1.0 / 6 - a * a / 120
    else:
        b, c = (1 - np.cos(a)) / a**2, (a - np.sin(a)) / a**3
    return np.eye(3) + b * W + c * W @ W


def pose_from_pnp(
    cam: Camera, X: np.ndarray, uv: np.ndarray, T_guess: np.ndarray, thresh_px: float
) -> tuple[np.ndarray | None, int]:
    """The camera pose ``T_vehicle_cam`` that projects points ``X`` (N, 3) to pixels ``uv`` (N, 2).

    RANSAC from ``T_guess`` (inliers within ``thresh_px``), then Levenberg-Marquardt on the inliers.

    Returns
    -------
    The pose and its inlier count, or ``(None, 0)`` with fewer than 12 points or 10 inliers.
    """
    if len(X) < 12:
        return None, 0
    T_cv = invert(T_guess)
    rvec, _ = cv2.Rodrigues(T_cv[:3, :3])
    tvec = T_cv[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        X.astype(np.float64),
        uv.astype(np.float64),
        cam.K,
        cam.D,
        rvec,
        tvec,
        useExtrinsicGuess=True,
        iterationsCount=100,
        reprojectionError=thresh_px,
        confidence=0.999,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok or inl is None or len(inl) < 10:
        return None, 0
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(
        X[inl].astype(np.float64), uv[inl].astype(np.float64), cam.K, cam.D, rvec, tvec
    )
    R, _ = cv2.Rodrigues(rvec)
    return invert(make_T(R, tvec.ravel())), len(inl)


def align_chain(T_track: np.ndarray, T_kin: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Rotate the tracked chain about the swing (z) axis so its camera centres match the readings' on average.

    The chain is right relative to itself but carries frame 0's encoder error; the mean of the
    readings is the better absolute placement, and a rotation about z is the encoder's degree of freedom.
    """
    a = T_track[kept, :3, 3]
    b = T_kin[kept, :3, 3]
    ang = np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0])
    ang = np.angle(np.mean(np.exp(1j * ang)))
    c, s = np.cos(ang), np.sin(ang)
    Rz = np.eye(4)
    Rz[:2, :2] = [[c, -s], [s, c]]
    out = T_kin.copy()
    out[kept] = Rz @ T_track[kept]
    return out
