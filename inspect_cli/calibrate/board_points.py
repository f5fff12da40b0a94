"""A LiDAR's points on the backing board, found near where the camera says the board is, and the static
scene a scan holds besides the board.

The points near the board's predicted place (from the current extrinsic estimate), a RANSAC plane
(open3d ``segment_plane``) among them, and its inliers inside the backing board's outline, re-selected
by their range error against the plane refitted on range residuals.
"""

from __future__ import annotations

import numpy as np

from ..geometry import invert
from .board import Board
from .planes import fit_plane_ranges


def _board_frame(
    points_lidar: np.ndarray, T_cam_board: np.ndarray, T_cam_lidar: np.ndarray, board: Board, margin_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_board_lidar``, the scan points in the predicted board frame ``(N, 3)``, and whether each
    one's ray meets the board's plane inside its outline grown by ``margin_m``.

    The outline test uses where each *ray* meets the predicted plane, not the noisy point: a point's
    range noise also moves it in-plane (at oblique incidence), so testing the point would keep, near
    the edges, mostly the points whose noise pulled them towards the sensor -- a range-correlated
    selection that biased the range offset by +0.6 to +1.2 cm on simulated captures.
    """
    T_board_lidar = invert(T_cam_board) @ T_cam_lidar
    q = points_lidar @ T_board_lidar[:3, :3].T + T_board_lidar[:3, 3]
    o_b = T_board_lidar[:3, 3]
    u_b = q - o_b
    with np.errstate(divide="ignore", invalid="ignore"):
        s_hit = -o_b[2] / u_b[:, 2]
    q_ray = o_b + u_b * s_hit[:, None]
    ol = board.outline_m()
    x0, y0 = ol[:, 0].min() - margin_m, ol[:, 1].min() - margin_m
    x1, y1 = ol[:, 0].max() + margin_m, ol[:, 1].max() + margin_m
    inside = (q_ray[:, 0] > x0) & (q_ray[:, 0] < x1) & (q_ray[:, 1] > y0) & (q_ray[:, 1] < y1) & (s_hit > 0)
    return T_board_lidar, q, inside


def select_board_points(
    points_lidar: np.ndarray,
    T_cam_board: np.ndarray,
    T_cam_lidar: np.ndarray,
    board: Board,
    margin_m: float,
    plane_tol_m: float,
    ransac_tol_m: float,
) -> np.ndarray:
    """LiDAR points ``(M, 3)`` on the backing board, found near its predicted place.

    Points within ``plane_tol_m`` of the predicted plane and inside the outline grown by ``margin_m``
    (negative shrinks it) are candidates; a RANSAC plane among them, close to the predicted orientation,
    gives the board points.
    """
    import open3d as o3d

    T_board_lidar, q, inside = _board_frame(points_lidar, T_cam_board, T_cam_lidar, board, margin_m)
    m = (np.abs(q[:, 2]) < plane_tol_m) & inside
    cand = points_lidar[m]
    if len(cand) < 10:
        return cand
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cand))
    plane, inl = pc.segment_plane(ransac_tol_m, 3, 300)
    n = np.asarray(plane[:3])
    n_pred = T_board_lidar[2, :3]  # board z in the LiDAR frame
    if abs(float(n @ n_pred)) / np.linalg.norm(n) < np.cos(np.radians(25)):
        return cand[:0]
    sel = cand[np.asarray(inl, dtype=np.int64)]
    # RANSAC's plane comes from 3 points and is tilted by up to a degree; its inlier band truncates the
    # noise asymmetrically and biases any fit towards that tilt. Re-select about the refitted plane with
    # a band on the range error (the LiDAR's noise is along the ray), wider than RANSAC's.
    sigma = ransac_tol_m / 2.5
    r = np.linalg.norm(cand, axis=1)
    u = cand / r[:, None]
    for _ in range(3):
        if len(sel) < 10:
            break
        nf, df = fit_plane_ranges(sel)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = r - df / (u @ nf)
        sel = cand[np.abs(e) < 3.5 * sigma]
    return sel


def scene_points(
    points_lidar: np.ndarray,
    T_cam_board: np.ndarray,
    T_cam_lidar: np.ndarray,
    board: Board,
    margin_m: float = 0.3,
) -> np.ndarray:
    """The points of a scan ``(N, 3)`` that are not on or near the backing board: the static scene.

    A point is dropped when it lies within ``margin_m`` of the board's plane and its ray meets that plane
    within the outline grown by ``margin_m`` (the board, its edges and mixed returns at its rim).
    """
    _, q, inside = _board_frame(points_lidar, T_cam_board, T_cam_lidar, board, margin_m)
    return points_lidar[~(inside & (np.abs(q[:, 2]) < margin_m))]
