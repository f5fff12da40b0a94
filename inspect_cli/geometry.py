"""Rigid transforms and rotations.

Convention everywhere: ``T_a_b`` is a 4x4 matrix that maps points in frame b to frame a,
``p_a = T_a_b @ p_b``; compose as ``T_a_c = T_a_b @ T_b_c``. Arrays of points are ``(N, 3)``.
Stacks of transforms are ``(..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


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
    return Rotation.from_rotvec(angle[..., None] * axis).as_matrix()


def rot_x(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([1.0, 0, 0]), a)


def rot_y(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([0, 1.0, 0]), a)


def rot_z(a: float) -> np.ndarray:
    return rot_axis_angle(np.array([0, 0, 1.0]), a)


def rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors ``(..., 3)`` in radians of rotations ``(..., 3, 3)``."""
    return Rotation.from_matrix(R).as_rotvec()


def from_rotvec(r: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(r).as_matrix()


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
