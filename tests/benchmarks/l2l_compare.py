"""The LiDAR-to-LiDAR scene forms measured on the lidar_camera capture and not adopted (benchmark code).

``bench_calibration.py`` solves them beside l2c's board-plane L2L (the adopted one, with the scene's planar
patches: ``inspect_cli.calibrate.board_planes``), from the same board points, scenes and start:

- ``scene_o3d_icp``: open3d point-to-plane ICP with a Tukey kernel (:func:`icp_scene`, the sweep's ICP
  settings) on the merged scene from the board-plane result, l2c's offsets;
- ``scene_icp``: :func:`refine_planes_scene_joint`, one cost with the board points' range residuals and
  the scene's point-to-plane ICP residuals weighted by their measured variance inflation
  (:func:`scene_inflation_factor`), l2c's offsets;
- ``scene_ground``: the ground alone (:func:`ground_points`) as one more plane, both offsets estimated.

Why they were not adopted: docs/calibration.md, l2l, "Tried and not adopted". ``tests/test_l2l_joint.py``
tests the joint solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inspect_cli.calibrate.board_planes import BoardPlanes, LidarBoards
from inspect_cli.calibrate.l2l_config import L2LConfig
from inspect_cli.calibrate.planes import (
    fit_plane_ranges,
    point_cloud,
    range_planes_problem,
    refine_planes_joint,
)
from inspect_cli.calibrate.registration import icp_covariance, icp_point_to_plane


def _mat(T: np.ndarray) -> list[list[float]]:
    return np.asarray(T, float).tolist()


def _sigma(cov: np.ndarray) -> dict:
    """1-sigma per axis of a 6x6 [rotvec rad, translation m] covariance, in degrees and metres (as l2c reports it)."""
    s = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"rotation_deg": np.degrees(s[:3]).tolist(), "translation_m": s[3:].tolist()}


def scene_forms(
    bp: BoardPlanes | None,
    a: LidarBoards,
    b: LidarBoards,
    scenes: tuple[np.ndarray, np.ndarray] | None,
    sigma_m: float,
) -> dict:
    """``scene_o3d_icp``, ``scene_icp`` and ``scene_ground`` (report entries as l2c's ``lidar_to_lidar``
    holds them) from the board-plane solution ``bp`` of LiDARs ``a`` and ``b`` and the scene both saw.

    Empty without a board-plane solution or a scene of 100 points in each LiDAR (as ``scene_planes``).
    """
    if bp is None or scenes is None or min(len(scenes[0]), len(scenes[1])) < 100:
        return {}
    pa, pb, T0 = bp.points_a, bp.points_b, bp.T_closed_form
    out = {}
    Ti, ci, rmse, fit = icp_scene(scenes[0], scenes[1], bp.T, sigma_m)
    out["scene_o3d_icp"] = {
        "matrix": _mat(Ti),
        "sigma": _sigma(ci),
        "rmse_m": rmse,
        "fitness": fit,
    }
    j = refine_planes_scene_joint(pa, pb, scenes[0], scenes[1], T0, sigma_m)
    out["scene_icp"] = {
        "matrix": _mat(j.T),
        "sigma": _sigma(j.covariance),
        "scene_inflation": j.scene_inflation,
        "scene_sigma_m": j.scene_sigma_m,
        "scene_pairs": j.scene_pairs,
    }
    ga, gb = ground_points(scenes[0], sigma_m), ground_points(scenes[1], sigma_m)
    if min(len(ga), len(gb)) >= 100:
        Tg, cg, off, off_sig = refine_planes_joint(
            pa + [ga], pb + [gb], T0, sigma_m, estimate_offsets=True, sparse=True
        )
        out["scene_ground"] = {
            "matrix": _mat(Tg),
            "sigma": _sigma(cg),
            "range_offset_m": [a.range_offset_m + float(off[0]), b.range_offset_m + float(off[1])],
            "range_offset_sigma_m": [float(v) for v in off_sig],
            "ground_points": [len(ga), len(gb)],
        }
    return out


def ground_points(P: np.ndarray, sigma_m: float, max_points: int = 10000, voxel_m: float = 0.1) -> np.ndarray:
    """The points ``(N, 3)`` of a scan (sensor frame) on its largest plane (the ground), at most ``max_points``.

    RANSAC (open3d ``segment_plane``) on the voxelised points finds the plane; the raw points are then
    re-selected by their range error against the plane refitted on range residuals (the LiDAR's noise is
    along its rays), as l2c does for the boards. A random subset keeps the work bounded.
    """
    if len(P) < 10:
        return P[:0]
    V = np.asarray(point_cloud(P).voxel_down_sample(voxel_m).points)
    _, inl = point_cloud(V).segment_plane(max(2.5 * sigma_m, 0.5 * voxel_m), 3, 500)
    sel = V[np.asarray(inl, dtype=np.int64)]
    r = np.linalg.norm(P, axis=1)
    u = P / np.maximum(r, 1e-9)[:, None]
    rng = np.random.default_rng(0)
    for _ in range(3):
        if len(sel) < 10:
            return P[:0]
        n, d = fit_plane_ranges(
            sel if len(sel) <= max_points else sel[rng.choice(len(sel), max_points, replace=False)]
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            e = r - d / (u @ n)
        sel = P[np.abs(e) < 3.5 * sigma_m]
    if len(sel) > max_points:
        sel = sel[rng.choice(len(sel), max_points, replace=False)]
    return sel


@dataclass(frozen=True)
class JointSceneResult:
    """:func:`refine_planes_scene_joint`'s solution."""

    T: np.ndarray
    """``T_b_a``."""
    covariance: np.ndarray
    """6x6 left-perturbation covariance of ``T`` (marginal over the planes and offsets)."""
    offsets_m: np.ndarray
    """Range offset corrections of ``a`` and ``b`` (zeros when not estimated)."""
    offsets_sigma_m: np.ndarray
    scene_inflation: float
    """Variance factor applied to the scene's residuals (measured, or as given)."""
    scene_sigma_m: float
    """Robust standard deviation of the scene's point-to-plane residuals."""
    scene_pairs: int
    """Scene correspondences in the last iteration."""


def scene_inflation_factor(
    J: np.ndarray, r: np.ndarray, points: np.ndarray, cell_m: float
) -> tuple[float, int]:
    """Variance inflation of correlated residuals, from their spatial autocorrelation.

    The residuals ``r`` (Jacobian rows ``J``) are grouped into cubic cells of ``cell_m`` by ``points``; the
    cluster-robust score covariance ``M = sum_c g_c g_c^T`` (``g_c = J_c^T r_c``) is compared with the one
    independent residuals would give, ``s^2 J^T J``: the factor is ``tr(M (J^T J)^+) / (rank s^2)``,
    1 for independent residuals, the average cluster size for residuals equal within a cell. Invariant to
    the units of the parameters. Returns (factor, rank of ``J^T J``).
    """
    H = J.T @ J
    w, V = np.linalg.eigh(H)
    keep = w > w.max() * 1e-9
    Hp = (V[:, keep] / w[keep]) @ V[:, keep].T
    cell = np.floor(points / cell_m).astype(np.int64)
    _, c = np.unique(cell, axis=0, return_inverse=True)
    c = c.ravel()
    g = np.stack([np.bincount(c, J[:, k] * r) for k in range(J.shape[1])], axis=1)
    s2 = float(np.mean(r**2))
    rank = int(keep.sum())
    return float(np.trace((g.T @ g) @ Hp) / max(rank * s2, 1e-300)), rank


def refine_planes_scene_joint(
    points_a: list[np.ndarray],
    points_b: list[np.ndarray],
    scene_a: np.ndarray,
    scene_b: np.ndarray,
    T0_b_a: np.ndarray,
    sigma_m: float,
    estimate_offsets: bool = False,
    scene_inflation: float | None = None,
    max_distance_m: float = 0.15,
    voxel_m: float = 0.05,
    normal_radius_m: float = 0.5,
    cell_m: float = 1.0,
    max_scene_points: int = 15000,
    iterations: int = 6,
    seed: int = 0,
) -> JointSceneResult:
    """``T_b_a`` from board planes and the shared scene together: one cost, each part with its own weight.

    Board part: the range residual of every board point against its board's plane, one plane per board
    unknown (as :func:`refine_planes_joint`). Scene part: point-to-plane ICP residuals of the scene
    (everything both LiDARs see besides the boards; ``scene_a`` in frame ``a``, ``scene_b`` in frame ``b``,
    range offsets removed), each voxel centroid of ``a`` against the nearest voxel of ``b`` within
    ``max_distance_m`` and its normal (``normal_radius_m`` neighbourhood), correspondences re-found each
    iteration. The scene residuals are weighted by ``1 / (kappa s_scene^2)`` against the board's
    ``1 / sigma_m^2``: ``s_scene`` their robust spread, ``kappa`` their variance inflation
    (``scene_inflation``, or measured from their spatial autocorrelation by
    :func:`scene_inflation_factor` with ``cell_m`` cells: neighbouring residuals share target normals and
    surface, so they are not independent). With ``estimate_offsets`` both LiDARs' range offset
    corrections are unknowns in both parts.

    Returns
    -------
    JointSceneResult
    """
    import open3d as o3d
    from scipy.optimize import least_squares
    from scipy.spatial import cKDTree

    res_b, jac_b, unpack, npar = range_planes_problem(points_a, points_b, T0_b_a, estimate_offsets)
    src = np.asarray(point_cloud(scene_a).voxel_down_sample(voxel_m).points)
    if len(src) > max_scene_points:
        src = src[np.random.default_rng(seed).choice(len(src), max_scene_points, replace=False)]
    tgt0 = np.asarray(point_cloud(scene_b).voxel_down_sample(voxel_m).points)
    u_s = src / np.linalg.norm(src, axis=1, keepdims=True)
    u_t = tgt0 / np.linalg.norm(tgt0, axis=1, keepdims=True)
    io = 6 + 3 * len(points_a)
    f_scale = max(2.0 * sigma_m, 1e-4)

    def scene_rows(x, idx, q, n):
        """Point-to-plane residuals of source voxels ``idx`` on target points ``q`` (normals ``n``), Jacobian.

        ``q`` are the target voxels with the offset correction of the iteration that found them; the
        change of the target's offset within an iteration moves them along their rays ``u_t``.
        """
        T, *_, off = unpack(x)
        p = (src[idx] - off[0] * u_s[idx]) @ T[:3, :3].T + T[:3, 3]
        r = np.einsum("ij,ij->i", n, p - q[0] + (off[1] - q[2]) * q[1])
        J = np.zeros((len(idx), npar))
        # Left perturbation (w, v) moves p by w x (p - v0) + v, with v0 = x[3:6] (see planes.apply_left_perturbation).
        J[:, :3] = np.cross(p - x[3:6], n)
        J[:, 3:6] = n
        if estimate_offsets:
            J[:, io] = -np.einsum("ij,ij->i", n, u_s[idx] @ T[:3, :3].T)
            J[:, io + 1] = np.einsum("ij,ij->i", n, q[1])
        return r, J

    x = np.zeros(npar)
    kappa = scene_inflation
    k_ = 1.0
    s_scene = sigma_m
    idx = np.arange(0)
    for it in range(iterations):
        T, *_, off = unpack(x)
        # The target with the current offset correction: its normals change with it (a range offset
        # bends a plane seen at varying incidence), so they are re-estimated every iteration.
        tgt = tgt0 - off[1] * u_t
        tgt_pc = point_cloud(tgt)
        tgt_pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius_m, max_nn=40))
        tgt_n = np.asarray(tgt_pc.normals)
        p = (src - off[0] * u_s) @ T[:3, :3].T + T[:3, 3]
        d, j = cKDTree(tgt).query(p, distance_upper_bound=max_distance_m)
        idx = np.flatnonzero(np.isfinite(d))
        j = j[idx]
        q = (tgt[j], u_t[j], float(off[1]))
        n = tgt_n[j]
        r0, J0 = scene_rows(x, idx, q, n)
        if it > 0:  # gate at 3 robust sigma of the previous solution's residuals (Tukey-like)
            ok = np.abs(r0) < 3.0 * s_scene
            idx, j, n, r0, J0 = idx[ok], j[ok], n[ok], r0[ok], J0[ok]
            q = (tgt[j], u_t[j], float(off[1]))
        # Floored: on noise-free data the spread is ~0 and the scene would be weighted without bound.
        s_scene = max(float(1.4826 * np.median(np.abs(r0 - np.median(r0)))), 0.05 * sigma_m)
        if scene_inflation is None and it > 0:
            kappa = scene_inflation_factor(J0[:, :6], r0, src[idx], cell_m)[0]
        k_ = 1.0 if kappa is None else max(kappa, 1.0)
        wsc = sigma_m / (np.sqrt(k_) * s_scene)

        def res(x_, idx=idx, q=q, n=n, wsc=wsc):
            return np.concatenate([res_b(x_), wsc * scene_rows(x_, idx, q, n)[0]])

        def jac(x_, idx=idx, q=q, n=n, wsc=wsc):
            return np.concatenate([jac_b(x_), wsc * scene_rows(x_, idx, q, n)[1]])

        x_new = least_squares(res, x, jac=jac, loss="soft_l1", f_scale=f_scale, method="trf", x_scale="jac").x
        dx = np.abs(x_new - x)
        x = x_new
        if (
            it > 1
            and dx[:3].max() < 1e-6
            and dx[3:6].max() < 1e-5
            and (not estimate_offsets or dx[io:].max() < 1e-5)
        ):
            break
    T, *_, off = unpack(x)
    J, r = jac(x), res(x)
    w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
    s2 = float(np.sum(w * r**2) / max(len(r) - npar, 1))
    C = np.linalg.pinv((J * w[:, None]).T @ J) * s2
    off_sig = np.sqrt(np.diag(C)[io : io + 2]) if estimate_offsets else np.zeros(2)
    return JointSceneResult(T, C[:6, :6], np.asarray(off, float), off_sig, float(k_), s_scene, int(len(idx)))


def icp_scene(
    scene_a: np.ndarray,
    scene_b: np.ndarray,
    T0_b_a: np.ndarray,
    sigma_m: float,
    cfg: L2LConfig = L2LConfig(),
    keep_fraction: float = 1.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``T_b_a`` refined by open3d point-to-plane ICP (robust Tukey kernel) on a scene both LiDARs see.

    The same ICP as each boom sweep step (``registration.register``: ``cfg.voxel_m`` voxels, target normals from a
    0.5 m neighbourhood, ``icp_max_distance_m`` then half), started at ``T0_b_a`` (the board-plane
    solution). ``keep_fraction`` < 1 keeps a random subset of the source voxels (``seed``): the spread of
    the result over subsets measures how much of it is the particular sample of the scene.

    Returns
    -------
    T_b_a, covariance, rmse_m, fitness
        The transform, its ``s^2 (J^T J)^-1`` covariance (optimistic: neighbouring residuals correlate),
        ICP's inlier RMSE and fitness.
    """
    import open3d as o3d

    src = point_cloud(scene_a).voxel_down_sample(cfg.voxel_m)
    if keep_fraction < 1.0:
        P = np.asarray(src.points)
        keep = np.random.default_rng(seed).random(len(P)) < keep_fraction
        src = point_cloud(P[keep])
    tgt = point_cloud(scene_b).voxel_down_sample(cfg.voxel_m)
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(10 * cfg.voxel_m, 0.5), max_nn=40))
    T, rmse, fit = icp_point_to_plane(src, tgt, np.asarray(T0_b_a, float), cfg, sigma_m)
    cov = icp_covariance(
        np.asarray(src.points),
        np.asarray(tgt.points),
        np.asarray(tgt.normals),
        T,
        0.5 * cfg.icp_max_distance_m,
    )
    return T, cov, rmse, fit
