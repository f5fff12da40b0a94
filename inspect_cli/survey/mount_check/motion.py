"""The mount offset as a rigid motion in the cabin frame, and what of it the rig and the poses fix."""

from __future__ import annotations

import numpy as np

from ...geometry import from_rotvec, invert, make_T, rotvec, skew
from ...kinematics import T_cabin_boom
from ...rig import Rig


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
    T_cb, _, _ = cabin_geometry(rig, boom_deg)
    A = T_cb @ rig.T("T_boom_left")
    B = T_cb @ true_rig.T("T_boom_left")
    M = B @ invert(A)
    w = rotvec(M[:3, :3][None])[0]
    return np.r_[np.degrees(w), B[:3, 3] - A[:3, 3]]


def cabin_geometry(rig: Rig, boom_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_cabin_boom`` at the reading ``boom_deg``, the left camera's centre and the boom axis point (cabin)."""
    T_cb = T_cabin_boom(rig, np.radians([boom_deg + rig.boom_joint.imu_offset_deg]))[0]
    return T_cb, (T_cb @ rig.T("T_boom_left"))[:3, 3], np.asarray(rig.boom_joint.axis_point_cabin_m, float)


def observable_by_poses(rig: Rig, boom_deg: float) -> np.ndarray:
    """``P (6, 6)``: what ``poses_offset`` estimates of an offset ``delta`` (rad, m), ``P @ delta``.

    The offset less the three motions a swing about one axis cannot tell from the readings' offsets
    (a turn about the swing axis, a vertical shift, a turn about the boom axis), so that its pitch,
    yaw and vertical shift are zero."""
    _, c, a = cabin_geometry(rig, boom_deg)
    e_b = np.asarray(rig.boom_joint.axis_direction_cabin, float)
    z = np.array([0.0, 0.0, 1.0])
    N = np.stack([np.r_[z, np.cross(z, c)], np.r_[np.zeros(3), z], np.r_[e_b, np.cross(e_b, c - a)]], axis=1)
    S = np.zeros((3, 6))
    S[[0, 1, 2], [1, 2, 5]] = 1.0  # pitch, yaw, z
    return np.eye(6) - N @ np.linalg.solve(S @ N, S)


def boom_to_offset(rig: Rig, boom_deg: float) -> np.ndarray:
    """``(6, 6)``: a left perturbation [w, rho] of ``T_boom_left`` (boom frame) as the offset ``delta``
    (cabin frame at the boom reading ``boom_deg``, about the camera's centre; ``mount_motion``)."""
    T_cb, _, _ = cabin_geometry(rig, boom_deg)
    R = T_cb[:3, :3]
    c_b = rig.T("T_boom_left")[:3, 3]
    # The centre moves by w x c_b + rho in the boom frame.
    J = np.zeros((6, 6))
    J[:3, :3] = R
    J[3:, :3] = -R @ skew(c_b)
    J[3:, 3:] = R
    return J


def rig_mount_covariance(rig: Rig, boom_deg: float) -> np.ndarray:
    """``(6, 6)`` the rig's stated calibration covariance of ``T_boom_left`` as an offset ``delta``
    (rad, m; ``mount_motion``); zeros when the rig states none (a simulator's truth, a CAD rig)."""
    cov = rig.transforms["T_boom_left"].covariance if "T_boom_left" in rig.transforms else None
    if cov is None:
        return np.zeros((6, 6))
    J = boom_to_offset(rig, boom_deg)
    return J @ np.asarray(cov, float) @ J.T


CAD_MOUNT_DEG, CAD_MOUNT_M = 1.0, 0.03
"""A CAD camera mount's error, rotation and translation (the simulator's; ``BudgetAssumptions.camera_mount_deg``
and ``camera_mount_m`` take these)."""

CAD_MOUNT = (np.radians(CAD_MOUNT_DEG) / np.sqrt(3), CAD_MOUNT_M / np.sqrt(3))
"""Per-component 1-sigma (rad, m) of a ``T_boom_left`` that states no covariance, when a CAD statement is
wanted (the refinement's prior): ``CAD_MOUNT_DEG`` and ``CAD_MOUNT_M`` spread over three axes, as the budget
spreads them."""

CAD_CABIN_LEVEL_RAD = float(np.radians(0.05))
"""1-sigma per axis of the cabin frame's level when ``T_cabin_lidar_cabin`` states none (s2v's ground plane;
``BudgetAssumptions.cabin_level_deg``)."""

CAD_CABIN_XY_M = 0.03
"""1-sigma per axis of the cabin LiDAR's x, y on the cabin when ``T_cabin_lidar_cabin`` states none (s2v keeps
them at CAD; ``BudgetAssumptions.cabin_xy_m``)."""


REFINED_SOURCE = "survey"
"""``Transform.source`` of a ``T_boom_left`` the sweep refined (``refine.refined_rig``): its covariance is the
posterior of the camera's whole offset, the cabin frame's level and x, y inside it."""


def is_refined(rig: Rig) -> bool:
    """Whether the rig's ``T_boom_left`` is one the sweep refined (``REFINED_SOURCE``, with its posterior)."""
    tb = rig.transforms.get("T_boom_left")
    return tb is not None and tb.source == REFINED_SOURCE and tb.covariance is not None


def rig_offset_covariance(rig: Rig, boom_deg: float, cad: bool = False) -> np.ndarray:
    """``(6, 6)`` what the rig states of the camera's offset in the cabin frame (rad, m; ``mount_motion``): its
    ``T_boom_left`` covariance (``rig_mount_covariance``) and the cabin frame's level and x, y
    (``T_cabin_lidar_cabin``: every calibration is relative to the cabin LiDAR, so they move the camera).

    ``cad``: a transform that states no covariance is at its CAD sigma (``CAD_MOUNT``, ``CAD_CABIN_*``: the
    refinement's prior); else it adds nothing (the mount check holds such a rig to the sensor errors alone).
    A ``truth`` transform (the simulator's) adds nothing either way. The cabin's yaw and height are left out:
    they turn the camera about the swing axis and lift it, which the poses cannot see."""
    tb = rig.transforms.get("T_boom_left")
    C = rig_mount_covariance(rig, boom_deg)
    if cad and tb is not None and tb.covariance is None and tb.source != "truth":
        J = boom_to_offset(rig, boom_deg)
        C = J @ np.diag(np.repeat(np.square(CAD_MOUNT), 3)) @ J.T
    tc = rig.transforms.get("T_cabin_lidar_cabin")
    if is_refined(rig) or tc is None or tc.source == "truth" or (tc.covariance is None and not cad):
        return C
    if tc.covariance is not None:
        Cc = np.asarray(tc.covariance, float)
    else:
        Cc = np.diag([CAD_CABIN_LEVEL_RAD**2] * 2 + [0.0] + [CAD_CABIN_XY_M**2] * 2 + [0.0])
    keep = np.zeros((6, 6))
    keep[[0, 1, 3, 4], [0, 1, 3, 4]] = 1.0  # level and x, y
    Cc = keep @ Cc @ keep
    _, c, _ = cabin_geometry(rig, boom_deg)
    # A left perturbation [w, rho] of the cabin frame about its origin turns the camera by w and moves its
    # centre by w x c + rho.
    Jc = np.eye(6)
    Jc[3:, :3] = -skew(c)
    return C + Jc @ Cc @ Jc.T
