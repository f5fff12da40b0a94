"""L2L: the cabin LiDAR to boom LiDAR transform at every boom angle of a boom sweep.

Per step (:func:`~inspect_cli.calibrate.registration.register`): planar patches are extracted from both
scans (:mod:`~inspect_cli.calibrate.patches`), associated through the starting estimate (normals within
``match_angle_deg``, patches overlapping), and the transform is solved in closed form from the matched
planes (normals by Kabsch/SVD, translation by least squares on the plane offsets:
:func:`~inspect_cli.calibrate.planes.solve_plane_pairs`). That estimate is refined by open3d ICP
(point-to-plane, Tukey robust kernel) on the whole shared scene. Without usable planes (``global_init=True``
or too few matches) the start comes from FPFH features + RANSAC (as in the EGTN terrain-sensing paper,
section 3.1.1), then ICP.

The starting estimate of the first step is the rig's kinematics at the IMU reading; later steps start
from the previous solution turned by the IMU's angle change about the rig's boom axis
(:func:`~inspect_cli.calibrate.sweep.register_sweep`).

Both LiDARs' range offsets are then re-estimated from the sweep's shared planar patches (transform, one
plane per patch and the two offsets jointly, on the range residual of every point: the maximum-likelihood
problem for noise along the rays), and the ICP runs again with them
(:func:`~inspect_cli.calibrate.sweep.sweep_range_offsets`). Last, each step takes the transform of its
scene's planar patches where they pin it (:func:`~inspect_cli.calibrate.sweep.scene_transform_steps`).

:func:`refine_planes_scene_joint` solves the board-plane problem and the shared scene's point-to-plane ICP
residuals in one cost (l2c calls it only with ``L2CConfig.l2l_scene_compare``; measured and not
adopted, see docs/calibration.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import CalibrationError
from ..geometry import pose_error
from ..rig import Rig, Transform, save_rig
from . import _report
from .l2l_config import L2LConfig
from .planes import fit_plane_ranges, point_cloud, range_planes_problem
from .registration import icp_covariance, icp_point_to_plane
from .sweep import StepResult, Sweep, load_sweep, register_sweep, scene_transform_steps, sweep_range_offsets

__all__ = ["L2LConfig", "L2LResult", "StepResult", "run", "transforms_from_result"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class L2LResult:
    steps: tuple[StepResult, ...]
    warnings: tuple[str, ...]
    rig: Rig
    rig_path: Path | None
    report_path: Path | None
    source: str = "lidar_boom"
    target: str = "lidar_cabin"
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {
            "name": f"T_{self.target}_{self.source}",
            "steps": [
                {
                    "step": s.step,
                    "boom_deg": s.boom_reading_deg,
                    "matrix": _report.mat_list(s.T),
                    "sigma": _report.sigma_summary(s.covariance),
                    "planes_matched": s.planes_matched,
                    "icp_rmse_m": s.icp_rmse_m,
                    "icp_fitness": s.icp_fitness,
                    "init": s.init,
                    "planes_vs_icp": None
                    if s.T_planes is None
                    else dict(
                        zip(
                            ("rotation_deg", "translation_m"),
                            map(float, pose_error(s.T_planes, s.T)),
                            strict=True,
                        )
                    ),
                }
                for s in self.steps
            ],
            "range_offsets": self.extra.get("range_offsets"),
            "warnings": list(self.warnings),
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


def run(
    capture_dir: str | Path,
    rig: Rig,
    source: str = "lidar_boom",
    target: str = "lidar_cabin",
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
    config: L2LConfig = L2LConfig(),
) -> L2LResult:
    """``T_<target>_<source>`` at every step of a boom sweep (``sweep.csv`` with ``scan_<lidar>`` and joint columns).

    The per-angle transforms are the input of s2v, kept in the result and the report ``l2l.json``. With
    ``scene_offsets`` (default) both LiDARs' range offsets are re-estimated from the sweep's planar
    patches (:func:`~inspect_cli.calibrate.sweep.sweep_range_offsets`); when well determined they replace
    the rig's, the ICP runs again with them, and the result's rig (written to ``out_rig``) carries them.
    """
    import open3d as o3d

    o3d.utility.random.seed(0)  # RANSAC plane segmentation: same input, same result
    sweep = load_sweep(capture_dir, rig, source, target)
    steps = register_sweep(sweep, rig, config)
    warnings: list[str] = []
    extra: dict = {}
    if config.scene_offsets:
        sweep, steps, rig, extra["range_offsets"] = _sweep_range_offsets(sweep, steps, rig, config, warnings)
    if config.scene_transform:
        steps = _scene_transform(sweep, steps, config, warnings)
    warnings += _step_warnings(steps, sweep.boom_deg)
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(rig, out_rig) if out_rig is not None else None
    res = L2LResult(
        tuple(sorted(steps, key=lambda s: s.step)),
        tuple(warnings),
        rig,
        rig_path,
        None,
        source,
        target,
        extra,
    )
    if report_dir is not None:
        res = _write_report(res, Path(report_dir))
    if not steps:
        raise CalibrationError(f"{sweep.capture_dir}: no sweep steps could be registered")
    return res


def _sweep_range_offsets(
    sweep: Sweep, steps: list[StepResult], rig: Rig, config: L2LConfig, warnings: list[str]
) -> tuple[Sweep, list[StepResult], Rig, dict | None]:
    """The range offsets from the sweep's planes; when well determined, the sweep registered again with
    them and the rig carrying them. Returns (sweep, steps, rig, the estimate or None)."""
    source, target = sweep.source, sweep.target
    est = sweep_range_offsets(steps, sweep.scans, config, sweep.sigma_m)
    if est is not None and max(est["sigma_m"]) < config.max_offset_sigma_m:
        d_s, d_t = est["correction_m"]
        offsets = sweep.offsets_m
        log.info(
            "l2l: range offsets from the sweep's planes %s %.2f cm (rig %.2f), %s %.2f cm (rig %.2f); ICP again",
            source,
            100 * (offsets[source] + d_s),
            100 * offsets[source],
            target,
            100 * (offsets[target] + d_t),
            100 * offsets[target],
        )
        sweep = sweep.with_range_offsets(d_s, d_t)
        steps = register_sweep(sweep, rig, config, steps)
        rig = replace(
            rig,
            lidars={
                **rig.lidars,
                source: replace(rig.lidars[source], range_offset_m=float(sweep.offsets_m[source])),
                target: replace(rig.lidars[target], range_offset_m=float(sweep.offsets_m[target])),
            },
        )
        est["applied"] = True
    elif est is not None:
        warnings.append(
            f"l2l: range offsets from the sweep's planes are poorly determined (1-sigma "
            f"{100 * est['sigma_m'][0]:.2f} / {100 * est['sigma_m'][1]:.2f} cm); the rig's are kept"
        )
    return sweep, steps, rig, est


def _scene_transform(
    sweep: Sweep, steps: list[StepResult], config: L2LConfig, warnings: list[str]
) -> list[StepResult]:
    """Each step's transform from the scene's planes where they pin it; a warning counts the others."""
    steps = scene_transform_steps(steps, sweep.scans, config, sweep.sigma_m)
    n_sc = sum(s.init.endswith("+scene-planes") for s in steps)
    if n_sc < len(steps):
        warnings.append(
            f"l2l: the scene's planes pin the transform at {n_sc} of {len(steps)} steps; ICP kept at the others "
            "(vertical faces in several directions in both LiDARs' view help: docs/calibration.md, capture guidance)"
        )
    return steps


def _step_warnings(steps: list[StepResult], boom_deg: np.ndarray) -> list[str]:
    """Steps the planes did not constrain, and a sweep whose boom did not move."""
    out = [
        f"l2l step {s.step}: planes do not constrain the transform ({s.planes_matched} matched); used {s.init} + ICP"
        for s in steps
        if s.T_planes is None
    ]
    if len(steps) >= 2 and boom_deg.max() - boom_deg.min() < 1e-6:
        out.append("l2l: all sweep steps have the same boom reading; s2v needs the boom moved")
    return out


def _write_report(res: L2LResult, rd: Path) -> L2LResult:
    """``l2l_steps.png`` and ``l2l.json`` in ``rd``; the result with its report path."""
    rd.mkdir(parents=True, exist_ok=True)
    labels = [str(s.step) for s in res.steps]
    _report.plot_bars(
        rd / "l2l_steps.png",
        labels,
        {
            "ICP inlier RMSE (m)": np.array([s.icp_rmse_m for s in res.steps]),
            "planes vs ICP (m)": np.array(
                [0 if s.T_planes is None else pose_error(s.T_planes, s.T)[1] for s in res.steps]
            ),
        },
        "m",
        "L2L per boom step",
    )
    return replace(res, report_path=_report.write_json(rd / "l2l.json", res.summary()))


def transforms_from_result(res: L2LResult) -> list[Transform]:
    """The per-step transforms as rig Transforms (not stored in rig.yaml: they depend on the boom angle)."""
    return [
        Transform(f"T_{res.target}_{res.source}", s.T, s.covariance, s.icp_rmse_m, "m", "l2l")
        for s in res.steps
    ]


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

    The same ICP as each boom sweep step (:func:`register`: ``cfg.voxel_m`` voxels, target normals from a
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
