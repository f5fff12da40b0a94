"""Rigid transforms and rotations.

Convention everywhere: ``T_a_b`` is a 4x4 matrix that maps points in frame b to frame a,
``p_a = T_a_b @ p_b``; compose as ``T_a_c = T_a_b @ T_b_c``. Arrays of points are ``(N, 3)``.
Stacks of transforms are ``(..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np

# Rotations in closed form with numpy rather than scipy's ``Rotation``: importing scipy.spatial costs
# every command ~0.15 s (1280 x 720 survey: 0.15 s of a 2 s run); tests check these against scipy.


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build ``(..., 4, 4)`` transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)``: ``T_b_a`` from ``T_a_b``."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map points ``(N, 3)`` from frame b to frame a."""
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rot_axis_angle(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about a unit ``axis`` by ``angle_rad`` (right hand)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    angle = np.asarray(angle_rad, dtype=np.float64)
    return from_rotvec(angle[..., None] * axis)


def rot_x(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([1.0, 0, 0]), a)


def rot_y(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([0, 1.0, 0]), a)


def rot_z(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([0, 0, 1.0]), a)


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` ``[w, x, y, z]`` with ``w >= 0`` of rotations ``(..., 3, 3)``.

    Shepperd's method: each quaternion from the largest of its four squared components, so no
    division by a small number. Matrices a little off orthonormal give the nearest unit quaternion's
    direction, normalised."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    a = m[:, 2, 1] - m[:, 1, 2]
    b = m[:, 0, 2] - m[:, 2, 0]
    c = m[:, 1, 0] - m[:, 0, 1]
    e = m[:, 0, 1] + m[:, 1, 0]
    f = m[:, 0, 2] + m[:, 2, 0]
    g = m[:, 1, 2] + m[:, 2, 1]
    # (4 w^2, 4 x^2, 4 y^2, 4 z^2) and, for each choice of the largest, the other components times 4 of it
    big = np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2], 1)
    cand = np.stack(
        [
            np.stack([big[:, 0], a, b, c], 1),
            np.stack([a, big[:, 1], e, f], 1),
            np.stack([b, e, big[:, 2], g], 1),
            np.stack([c, f, g, big[:, 3]], 1),
        ],
        1,
    )
    q = cand[np.arange(len(m)), np.argmax(big, axis=1)]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors ``(..., 3)`` in radians of rotations ``(..., 3, 3)`` (angle in [0, pi])."""
    q = quat_wxyz(R)
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # angle / n, with its series 2 / w - 2 n^2 / (3 w^3) where n is too small to divide by
        k = np.where(n > 1e-6, 2.0 * np.arctan2(n, w) / n, 2.0 / w - 2.0 * n**2 / (3.0 * w**3))
    return v * k[..., None]


def from_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of axis-angle vectors ``(..., 3)`` (Rodrigues' formula)."""
    r = np.asarray(r, dtype=np.float64)
    th2 = np.einsum("...i,...i->...", r, r)
    th = np.sqrt(th2)
    small = th < 1e-4
    with np.errstate(invalid="ignore", divide="ignore"):
        # sin(t) / t and (1 - cos(t)) / t^2, by their series near zero
        A = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / th)
        B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / th2)
    K = skew(r)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``skew(v) @ u == np.cross(v, u)``."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def so3_left_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """Inverse left Jacobians of SO(3) ``(N, 3, 3)`` at rotation vectors ``w (N, 3)``, radians:
    ``rotvec(from_rotvec(dw) @ from_rotvec(w)) = w + J_l^-1(w) dw`` to first order in ``dw``."""
    th = np.linalg.norm(w, axis=-1)
    W = skew(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / ths**2 - (1 + np.cos(ths)) / (2 * ths * np.sin(ths)))
    return np.eye(3) - 0.5 * W + c[:, None, None] * (W @ W)


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """Chordal mean of rotations ``(N, 3, 3)``: the rotation nearest their average matrix (SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).mean(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotations ``(..., 3, 3)`` in degrees (geodesic distance to the identity)."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error in degrees and translation error in metres between transforms."""
    D = invert(T_true) @ T_est
    return rotation_angle_deg(D[..., :3, :3]), np.linalg.norm(T_est[..., :3, 3] - T_true[..., :3, 3], axis=-1)


def perturb(T: np.ndarray, rot_deg: float, trans_m: float, rng: np.random.Generator) -> np.ndarray:
    """``T`` with a random rotation of exactly ``rot_deg`` and translation of ``trans_m`` applied (on the left)."""
    axis = rng.normal(size=3)
    d = rng.normal(size=3)
    dT = make_T(rot_axis_angle(axis, np.radians(rot_deg)), trans_m * d / np.linalg.norm(d))
    return dT @ T


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0, 0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)
