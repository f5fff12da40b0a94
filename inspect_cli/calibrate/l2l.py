"""L2L: the cabin LiDAR to boom LiDAR transform at every boom angle of a boom sweep.

Per step: planar patches are extracted from both scans (iterated RANSAC, open3d ``segment_plane``, each
plane's inliers split into connected patches with DBSCAN), associated through the starting estimate
(normals within ``match_angle_deg``, patches overlapping), and the transform is solved in closed form
from the matched planes (normals by Kabsch/SVD, translation by least squares on the plane offsets).
That estimate is refined by open3d ICP (point-to-plane, Tukey robust kernel) on the whole shared scene.
Without usable planes (``global_init=True`` or too few matches) the start comes from FPFH features +
RANSAC (as in the EGTN terrain-sensing paper, section 3.1.1), then ICP.

The starting estimate of the first step is the rig's kinematics at the IMU reading; later steps start
from the previous solution turned by the IMU's angle change about the rig's boom axis.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, InputDataError
from ..geometry import invert, make_T, pose_error, rot_axis_angle
from ..io.pcd import read_pcd
from ..io.tables import JOINT_COLUMNS, read_table
from ..rig import Rig, Transform, save_rig
from . import _report

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class L2LConfig:
    voxel_m: float = 0.05
    """Voxel size for plane extraction, normals, FPFH and ICP."""
    max_planes: int = 10
    """Planes extracted per scan."""
    min_plane_points: int = 30
    """Fewest (voxelised) points of a planar patch."""
    match_angle_deg: float = 10.0
    """Largest normal angle between associated patches (covers the starting estimate's error)."""
    match_distance_m: float = 0.4
    """Largest plane offset difference between associated patches."""
    icp: bool = True
    """Refine the plane solution by point-to-plane ICP."""
    icp_max_distance_m: float = 0.15
    global_init: bool = False
    """Start from FPFH + RANSAC instead of the rig (no board, no usable planes, or a bad rig)."""
    max_condition: float = 10.0
    """Largest condition number of the matched normals for the plane solution to be used."""
    max_plane_jump_deg: float = 3.0
    max_plane_jump_m: float = 0.25
    """A plane solution further than this from the starting estimate is not used (ICP starts from the estimate)."""
    max_icp_jump_deg: float = 5.0
    max_icp_jump_m: float = 0.4
    """An ICP result further than this from its start is rejected (diverged on too sparse an overlap)."""


@dataclass(frozen=True)
class StepResult:
    step: int
    boom_reading_deg: float
    T_planes: np.ndarray | None
    """``T_lidar_cabin_lidar_boom`` from planes alone (None when the planes do not constrain it)."""
    T: np.ndarray
    """Final ``T_lidar_cabin_lidar_boom`` (after ICP)."""
    covariance: np.ndarray
    """6x6 left-perturbation covariance [rotvec rad, translation m] of ``T``."""
    planes_matched: int
    icp_rmse_m: float
    icp_fitness: float
    init: str
    """``rig``, ``previous`` or ``fpfh``."""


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
            "warnings": list(self.warnings),
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


@dataclass(frozen=True)
class Patch:
    normal: np.ndarray
    """Unit normal, oriented towards the sensor."""
    offset_m: float
    """``normal . p = offset_m`` on the plane."""
    centroid: np.ndarray
    n_points: int
    extent_m: float


def _pcd(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))


def fit_plane_ranges(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Plane ``n . p = d`` through LiDAR points ``(N, 3)`` (sensor frame), by least squares on range.

    A LiDAR's noise is along each ray; an SVD (total least squares) plane treats it as isotropic and tilts
    away from the viewing direction at oblique incidence (0.3-0.4 deg for a 1 m board at 3 cm noise). Here
    the residual is the range error itself: ``|p| - d / (n . u)``. The normal faces the sensor.
    """
    from scipy.optimize import least_squares

    from ..geometry import from_rotvec

    c = points.mean(axis=0)
    n0 = np.linalg.svd(points - c, full_matrices=False)[2][2]
    n0 = -n0 if n0 @ c > 0 else n0
    r = np.linalg.norm(points, axis=1)
    u = points / r[:, None]

    def res(x):
        n = from_rotvec(np.array([x[0], x[1], 0.0])) @ n0
        return r - (x[2] / (u @ n))

    d0 = float(n0 @ c)
    sol = least_squares(res, np.array([0.0, 0.0, d0]), method="lm", x_scale=np.array([1e-3, 1e-3, 1e-2]))
    n = from_rotvec(np.array([sol.x[0], sol.x[1], 0.0])) @ n0
    return n, float(sol.x[2])


def extract_patches(points: np.ndarray, cfg: L2LConfig, sigma_m: float) -> list[Patch]:
    """Planes of a scan ``(N, 3)`` (sensor frame), one per RANSAC plane, largest first.

    A RANSAC plane's inliers are split into connected clusters (DBSCAN); clusters that are 1D (a single
    scan ring lies on a cone that is nearly a plane through the sensor) or small are dropped, the rest
    refitted together by SVD. Planes through the sensor (seen edge-on) are dropped too.
    """
    pc = _pcd(points).voxel_down_sample(cfg.voxel_m)
    rest = np.asarray(pc.points)
    out: list[Patch] = []
    tol = max(2.5 * sigma_m, 0.5 * cfg.voxel_m)
    for _ in range(cfg.max_planes):
        if len(rest) < cfg.min_plane_points:
            break
        plane, inl = _pcd(rest).segment_plane(tol, 3, 500)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < cfg.min_plane_points:
            break
        pts = rest[inl]
        rest = np.delete(rest, inl, axis=0)
        # Ring spacing grows with range: half a metre still separates the faces of different objects.
        labels = np.asarray(_pcd(pts).cluster_dbscan(eps=max(4 * cfg.voxel_m, 0.5), min_points=5))
        keep = []
        for lab in np.unique(labels[labels >= 0]):
            q = pts[labels == lab]
            if len(q) < max(10, cfg.min_plane_points // 3):
                continue
            sv = np.linalg.svd(q - q.mean(axis=0), compute_uv=False) / np.sqrt(len(q))
            if sv[1] > 0.06:
                keep.append(q)
        if not keep:
            continue
        q = np.concatenate(keep)
        if len(q) < cfg.min_plane_points:
            continue
        c = q.mean(axis=0)
        sv = np.linalg.svd(q - c, compute_uv=False)
        nrm, off = fit_plane_ranges(q)
        if abs(off) < 0.2:
            continue
        out.append(Patch(nrm, off, c, len(q), float(2 * sv[1] / np.sqrt(len(q)))))
    return sorted(out, key=lambda p: -p.n_points)


def match_patches(
    src: list[Patch], tgt: list[Patch], T_tgt_src: np.ndarray, cfg: L2LConfig
) -> list[tuple[Patch, Patch]]:
    """Pairs (source patch, target patch) agreeing under ``T_tgt_src``; each patch used once."""
    pairs = []
    used = set()
    R, t = T_tgt_src[:3, :3], T_tgt_src[:3, 3]
    for s in src:
        n = R @ s.normal
        c = R @ s.centroid + t
        best, best_cost = None, np.inf
        for j, q in enumerate(tgt):
            if j in used:
                continue
            ang = np.degrees(np.arccos(np.clip(abs(n @ q.normal), -1, 1)))
            dist = abs(q.normal @ c - q.offset_m)
            # Large planes (the ground) are seen in different places by the two sensors: no overlap test.
            big = min(s.extent_m, q.extent_m) > 1.5
            near = big or np.linalg.norm(c - q.centroid) < max(s.extent_m, q.extent_m) + 1.0
            if ang < cfg.match_angle_deg and dist < cfg.match_distance_m and near:
                cost = ang / cfg.match_angle_deg + dist / cfg.match_distance_m
                if cost < best_cost:
                    best, best_cost = j, cost
        if best is not None:
            used.add(best)
            q = tgt[best]
            # Both normals face their own sensor; flip the source's if the two sensors see opposite sides.
            if (R @ s.normal) @ q.normal < 0:
                s = Patch(-s.normal, -s.offset_m, s.centroid, s.n_points, s.extent_m)
            pairs.append((s, q))
    return pairs


def solve_plane_pairs(
    pairs: list[tuple[Patch, Patch]], weights: np.ndarray | None = None, refine: bool = True
) -> tuple[np.ndarray, float]:
    """Closed-form ``T_tgt_src`` from matched planes, and the condition number of the target normals.

    With ``p_t = R p_s + t``: ``n_t = R n_s`` (Kabsch on normals) and ``n_t . t = d_t - d_s`` (least squares).
    """
    ns = np.array([s.normal for s, _ in pairs])
    nt = np.array([t.normal for _, t in pairs])
    ds = np.array([s.offset_m for s, _ in pairs])
    dt = np.array([t.offset_m for _, t in pairs])
    w = np.ones(len(pairs)) if weights is None else np.asarray(weights, float)
    H = (ns * w[:, None]).T @ nt
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ S @ U.T
    sw = np.sqrt(w)
    t, *_ = np.linalg.lstsq(nt * sw[:, None], (dt - ds) * sw, rcond=None)
    sv = np.linalg.svd(nt, compute_uv=False) if len(nt) >= 3 else np.array([1.0, 0.0])
    T = make_T(R, t)
    if refine and len(pairs) >= 3:
        T = _refine_plane_pairs(pairs, T, w)
    return T, float(sv[0] / max(sv[-1], 1e-12))


def _refine_plane_pairs(
    pairs, T0: np.ndarray, w: np.ndarray, sigma_n_rad: float = 0.005, sigma_d_m: float = 0.01
) -> np.ndarray:
    """Least squares on normal alignment and on each patch centroid's distance to the other sensor's plane.

    The closed form's translation uses plane offsets, whose error is the normal's error times the range
    (0.2 deg at 3 m is 1 cm); the distance of a centroid to the other plane only carries the normal's error
    times the in-plane distance between the two centroids.
    """
    from scipy.optimize import least_squares

    from ..geometry import from_rotvec

    ns = np.array([a.normal for a, _ in pairs])
    nt = np.array([b.normal for _, b in pairs])
    cs = np.array([a.centroid for a, _ in pairs])
    ct = np.array([b.centroid for _, b in pairs])
    ds = np.array([a.offset_m for a, _ in pairs])
    dt = np.array([b.offset_m for _, b in pairs])
    sw = np.sqrt(w / w.mean())[:, None]

    def res(x):
        Rw = from_rotvec(x[:3])
        R = Rw @ T0[:3, :3]
        t = Rw @ T0[:3, 3] + x[3:]
        r_n = np.cross(ns @ R.T, nt) / sigma_n_rad
        r_t = (np.einsum("ij,ij->i", nt, cs @ R.T + t) - dt) / sigma_d_m
        r_s = (np.einsum("ij,ij->i", ns, (ct - t) @ R) - ds) / sigma_d_m
        return np.concatenate([(r_n * sw).ravel(), r_t * sw[:, 0], r_s * sw[:, 0]])

    x = least_squares(res, np.zeros(6), method="lm").x
    Rw = from_rotvec(x[:3])
    return make_T(Rw @ T0[:3, :3], Rw @ T0[:3, 3] + x[3:])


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

    reg = o3d.pipelines.registration
    src = _pcd(P_src).voxel_down_sample(cfg.voxel_m)
    tgt = _pcd(P_tgt).voxel_down_sample(cfg.voxel_m)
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
        k = max(3 * sigma_m, cfg.voxel_m)
        T_start = T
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
        rmse, fit = float(res.inlier_rmse), float(res.fitness)
        dr, dt = pose_error(T, T_start)
        if fit <= 0 or dr > cfg.max_icp_jump_deg or dt > cfg.max_icp_jump_m:
            log.warning(
                "ICP moved %.2f deg / %.3f m from its start (fitness %.3f): result rejected, start kept",
                dr,
                dt,
                fit,
            )
            T, init = T_start, init + "+icp-rejected"
    cov = _icp_covariance(
        np.asarray(src.points),
        np.asarray(tgt.points),
        np.asarray(tgt.normals),
        T,
        0.5 * cfg.icp_max_distance_m,
    )
    return T_planes, T, cov, n_match, rmse, fit, init


def _icp_covariance(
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


def _points(path: Path, offset_m: float) -> np.ndarray:
    d = read_pcd(path)
    P = np.stack([d["x"], d["y"], d["z"]], axis=1)
    r = np.linalg.norm(P, axis=1, keepdims=True)
    # True range = measured range - offset (the offset was estimated by l2c or is in the rig's LiDAR spec).
    return P * (1.0 - offset_m / np.maximum(r, 1e-9))


def read_sweep(capture_dir: Path, source: str, target: str) -> dict:
    p = Path(capture_dir) / "sweep.csv"
    cols = ("step", f"scan_{source}", f"scan_{target}", "boom_deg")
    return read_table(p, cols, text=(f"scan_{source}", f"scan_{target}")).columns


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

    The rig is written back unchanged except for its notes (the per-angle transforms are the input of s2v,
    kept in the result and the report ``l2l.json``).
    """
    from ..kinematics import T_vehicle_sensor, joints_from_readings, link_poses

    capture_dir = Path(capture_dir)
    cols = read_sweep(capture_dir, source, target)
    import open3d as o3d

    o3d.utility.random.seed(0)  # RANSAC plane segmentation: same input, same result
    for s in (source, target):
        if s not in rig.lidars:
            raise InputDataError(f"rig '{rig.name}' has no lidar '{s}'")
    n = len(cols["step"])
    if n < 1:
        raise InputDataError(f"{capture_dir}/sweep.csv has no rows")
    boom = np.asarray(cols["boom_deg"], float)
    sig = max(rig.lidars[source].range_sigma_m, rig.lidars[target].range_sigma_m, 0.005)
    steps: list[StepResult] = []
    warnings: list[str] = []
    axis = np.array(rig.boom_joint.axis_direction_cabin)
    prev = None
    for i in np.argsort(boom):
        fs, ft = capture_dir / cols[f"scan_{source}"][i], capture_dir / cols[f"scan_{target}"][i]
        for f in (fs, ft):
            if not f.is_file():
                raise InputDataError(f"LiDAR scan missing for sweep step {int(cols['step'][i])}: {f}")
        Ps = _points(fs, rig.lidars[source].range_offset_m)
        Pt = _points(ft, rig.lidars[target].range_offset_m)
        rd = {c: (float(cols[c][i]) if c in cols else 0.0) for c in JOINT_COLUMNS}
        j = joints_from_readings(rig, *(rd[c] for c in JOINT_COLUMNS))
        if prev is None:
            T0 = invert(T_vehicle_sensor(rig, j, target)[0]) @ T_vehicle_sensor(rig, j, source)[0]
            init = "rig"
        else:
            # Previous solution turned by the IMU's angle change about the rig's boom axis (in the target frame).
            T_cabin_tgt = invert(link_poses(rig, j)["cabin"][0]) @ T_vehicle_sensor(rig, j, target)[0]
            T_bj = make_T(np.eye(3), rig.boom_joint.axis_point_cabin_m)
            dR = make_T(rot_axis_angle(axis, np.radians(boom[i] - prev[0])), np.zeros(3))
            G = invert(T_cabin_tgt) @ T_bj @ dR @ invert(T_bj) @ T_cabin_tgt
            T0 = G @ prev[1]
            init = "previous"
        Tp, T, cov, nm, rmse, fit, how = register(Ps, Pt, T0, config, sig, init)
        if Tp is None:
            warnings.append(
                f"l2l step {int(cols['step'][i])}: planes do not constrain the transform ({nm} matched); used {how} + ICP"
            )
        steps.append(StepResult(int(cols["step"][i]), float(boom[i]), Tp, T, cov, nm, rmse, fit, how))
        prev = (boom[i], T)
    if len(steps) >= 2 and boom.max() - boom.min() < 1e-6:
        warnings.append("l2l: all sweep steps have the same boom reading; s2v needs the boom moved")
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(rig, out_rig) if out_rig is not None else None
    res = L2LResult(
        tuple(sorted(steps, key=lambda s: s.step)), tuple(warnings), rig, rig_path, None, source, target
    )
    if report_dir is not None:
        rd_ = Path(report_dir)
        rd_.mkdir(parents=True, exist_ok=True)
        labels = [str(s.step) for s in res.steps]
        _report.plot_bars(
            rd_ / "l2l_steps.png",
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
        res = replace(res, report_path=_report.write_json(rd_ / "l2l.json", res.summary()))
    if not steps:
        raise CalibrationError(f"{capture_dir}: no sweep steps could be registered")
    return res


def transforms_from_result(res: L2LResult) -> list[Transform]:
    """The per-step transforms as rig Transforms (not stored in rig.yaml: they depend on the boom angle)."""
    return [
        Transform(f"T_{res.target}_{res.source}", s.T, s.covariance, s.icp_rmse_m, "m", "l2l")
        for s in res.steps
    ]
