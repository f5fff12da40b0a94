"""Registration of two LiDAR scans: the transform from matched planar patches refined by open3d ICP
(point-to-plane, Tukey robust kernel), FPFH + RANSAC as the global start, and ICP's covariance.

One boom sweep step is :func:`register`: patches extracted from both scans and associated through the
starting estimate, the closed-form plane solution (used when its normals span 3D and it stays near the
start), then ICP on the whole shared scene. Without usable planes ICP starts from the estimate; with
``global_init`` the estimate is FPFH features + RANSAC (as in the EGTN terrain-sensing paper, 3.1.1).
"""

from __future__ import annotations

import logging

import numpy as np

from ..geometry import pose_error
from .l2l_config import L2LConfig
from .patches import extract_patches, match_patches
from .planes import point_cloud, solve_plane_pairs

log = logging.getLogger(__name__)


def _fpfh_init(src, tgt, voxel_m: float) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    feats = []
    for p in (src, tgt):
        p.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_m, max_nn=30))
        feats.append(
            reg.compute_fpfh_feature(p, o3d.geometry.KDTreeSearchParamHybrid(radius=6 * voxel_m, max_nn=100))
        )
    dist = 2.0 * voxel_m
    res = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        feats[0],
        feats[1],
        True,
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(200000, 0.999),
    )
    return np.asarray(res.transformation)


def register(
    P_src: np.ndarray, P_tgt: np.ndarray, T0: np.ndarray, cfg: L2LConfig, sigma_m: float, init: str = "rig"
):
    """``T_tgt_src`` of two scans: plane solution, then ICP. Returns (T_planes or None, T, cov, n_matched, rmse, fitness, init)."""
    import open3d as o3d

    src = point_cloud(P_src).voxel_down_sample(cfg.voxel_m)
    tgt = point_cloud(P_tgt).voxel_down_sample(cfg.voxel_m)
    if cfg.global_init:
        T0 = _fpfh_init(src, tgt, cfg.voxel_m)
        init = "fpfh"
    ps, pt = extract_patches(P_src, cfg, sigma_m), extract_patches(P_tgt, cfg, sigma_m)
    T_planes = None
    T = T0
    n_match = 0
    for _ in range(3):  # re-associate with the improved estimate
        pairs = match_patches(ps, pt, T, cfg)
        n_match = len(pairs)
        if len(pairs) < 3:
            break
        Tp, cond = solve_plane_pairs(pairs, np.sqrt([min(s.n_points, t.n_points) for s, t in pairs]))
        dr, dt = pose_error(Tp, T0)
        # A plane solution far from the start means a wrong association or too little spread of normals.
        if cond > cfg.max_condition or dr > cfg.max_plane_jump_deg or dt > cfg.max_plane_jump_m:
            break
        T_planes = T = Tp
    # Without a usable plane solution ICP starts from the estimate (rig, previous step or FPFH).
    # Normals from a wide neighbourhood: sparse rings far from the sensor have few close neighbours.
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(10 * cfg.voxel_m, 0.5), max_nn=40))
    rmse, fit = float("nan"), float("nan")
    if cfg.icp:
        T_start = T
        T, rmse, fit = icp_point_to_plane(src, tgt, T, cfg, sigma_m)
        dr, dt = pose_error(T, T_start)
        if fit <= 0 or dr > cfg.max_icp_jump_deg or dt > cfg.max_icp_jump_m:
            log.warning(
                "ICP moved %.2f deg / %.3f m from its start (fitness %.3f): result rejected, start kept",
                dr,
                dt,
                fit,
            )
            T, init = T_start, init + "+icp-rejected"
    cov = icp_covariance(
        np.asarray(src.points),
        np.asarray(tgt.points),
        np.asarray(tgt.normals),
        T,
        0.5 * cfg.icp_max_distance_m,
    )
    return T_planes, T, cov, n_match, rmse, fit, init


def icp_point_to_plane(
    src, tgt, T: np.ndarray, cfg: L2LConfig, sigma_m: float
) -> tuple[np.ndarray, float, float]:
    """open3d point-to-plane ICP of voxelised clouds (``tgt`` with normals), Tukey kernel (k = 3 sigma),
    ``icp_max_distance_m`` then half of it. Returns (T, inlier rmse, fitness).

    Other kernels and scales, voxel sizes, normal radii, coarse-to-fine schedules and generalized ICP (also
    with range-noise covariances) were measured on the standard captures and none was better, at the
    lidar_camera scene or the sweep steps (docs/calibration.md, l2l, "open3d ICP variants")."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    k = max(3 * sigma_m, cfg.voxel_m)
    for dmax in (cfg.icp_max_distance_m, 0.5 * cfg.icp_max_distance_m):
        res = reg.registration_icp(
            src,
            tgt,
            dmax,
            T,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=k)),
            reg.ICPConvergenceCriteria(1e-9, 1e-9, 60),
        )
        T = np.asarray(res.transformation)
    return T, float(res.inlier_rmse), float(res.fitness)


def icp_covariance(
    src: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, T: np.ndarray, dmax: float
) -> np.ndarray:
    """``s^2 (J^T J)^-1`` of the point-to-plane residuals at ``T`` (left perturbation [rotvec, translation])."""
    from scipy.spatial import cKDTree

    p = src @ T[:3, :3].T + T[:3, 3]
    d, j = cKDTree(tgt).query(p, distance_upper_bound=dmax)
    ok = np.isfinite(d)
    if ok.sum() < 10:
        return np.eye(6)
    p, n = p[ok], tgt_n[j[ok]]
    r = np.einsum("ij,ij->i", n, p - tgt[j[ok]])
    J = np.concatenate([np.cross(p, n), n], axis=1)
    s2 = float(np.sum(r**2) / max(len(r) - 6, 1))
    return np.linalg.pinv(J.T @ J) * s2
