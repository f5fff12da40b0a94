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

Both LiDARs' range offsets are then re-estimated from the sweep's shared planar patches (transform, one
plane per patch and the two offsets jointly, on the range residual of every point: the maximum-likelihood
problem for noise along the rays), and the ICP runs again with them (see :func:`sweep_range_offsets`).

:func:`refine_planes_scene_joint` solves the board-plane problem and the shared scene's point-to-plane ICP
residuals in one cost (l2c calls it only with ``L2CConfig.l2l_scene_compare``; measured and not
adopted, see docs/calibration.md).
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
    scene_offsets: bool = True
    """Estimate both LiDARs' range offsets from the sweep's planar patches (transform, planes and offsets
    jointly on the range residuals), replace the rig's (l2c's) by them when well determined, and run ICP
    again with them. Assumes the patches (ground, box faces, boards) are flat well under the range noise."""
    scene_offset_steps: int = 5
    """Sweep steps (evenly spread) used for the range offsets."""
    max_offset_sigma_m: float = 0.004
    """The sweep's range offsets replace the rig's only when both 1-sigma are below this."""
    scene_max_planes: int = 20
    """RANSAC planes extracted from the merged scans for the scene refinement."""
    scene_max_points: int = 15000
    """Most points per patch and scan in the scene refinement (random subset)."""
    max_incidence_deg: float = 78.0
    """Rays meeting a scene patch more obliquely are not used in the scene refinement."""
    scene_min_points: int = 40
    """Fewest points of each scan on a scene patch."""
    scene_band_m: float = 0.03
    """Range band beyond 3.5 sigma about a patch's plane (covers the error of the transform it was found with)."""
    scene_transform: bool = True
    """Each step's final transform from the scene's planar patches (:func:`refine_scene_planes`: range
    residuals, one plane per patch, the range offsets as applied) instead of ICP's, when the patches pin it:
    its 1-sigma under ``scene_transform_max_sigma_deg`` / ``_m`` and within ``max_icp_jump`` of ICP's
    result. Needs vertical faces in several directions (a wall, a container: capture guidance); on
    ground and small boxes alone the patches leave yaw and lateral translation to 0.1-0.2 deg / 1-1.7 cm
    (1-sigma) and ICP is kept. On the simulated site with a wall: per-step median 0.008-0.013 deg /
    0.16-0.24 cm against ICP's 0.028-0.035 deg / 0.31-0.34 cm (docs/calibration.md, Accuracy)."""
    scene_transform_max_sigma_deg: float = 0.1
    scene_transform_max_sigma_m: float = 0.012
    """Bounds between the two kinds of scene measured (1-sigma per step): ground and small boxes only
    0.15-0.20 deg / 1.1-1.7 cm, where ICP is better (keep ICP); ground, wall, container and box 0.015-0.019
    deg / 0.22-0.28 cm at 64 beams and 0.044-0.058 deg / 0.72-0.86 cm at 16 beams (the tiny preset),
    where the scene's planes are 0.02-0.08 deg / 0.3-1.1 cm off and ICP 0.1-1.4 deg / 1.5-4.4 cm. The
    translation bound, 1.2 cm, leaves 40 % above the tiny preset's worst step (0.79-0.86 cm over three
    runs, open3d's RANSAC varying it) so that a pinned step is not sent back to ICP by chance; the
    flat site's steps stay rejected by the rotation bound."""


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
            "range_offsets": self.extra.get("range_offsets"),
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


def scene_plane_points(
    P_src: np.ndarray, P_tgt: np.ndarray, T_tgt_src: np.ndarray, cfg: L2LConfig, sigma_m: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Planar patches both scans see, with each scan's own points on them.

    Both scans (``(N, 3)`` each, in their own frames, range offsets removed) are merged in the target
    frame through ``T_tgt_src`` and voxelised; iterated RANSAC planes on the voxels, each split into
    connected 2D clusters (DBSCAN), define the patches. Every raw point inherits its voxel's patch, then
    keeps it only if its range error against the patch plane (fitted to that scan's points alone) is
    within 3.5 sigma. Rays meeting a patch at more than ``max_incidence_deg`` are dropped: there the range
    changes by metres for a milliradian of plane tilt, so any non-planarity of the surface (real ground)
    would dominate. Returns per patch (source points in the source frame, target points in the target
    frame), patches seen by only one scan left out.
    """

    Q = P_src @ T_tgt_src[:3, :3].T + T_tgt_src[:3, 3]
    U = np.concatenate([Q, P_tgt])
    key = np.floor(U / cfg.voxel_m).astype(np.int64)
    kv, vox, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    vox = vox.ravel()
    V = np.stack([np.bincount(vox, U[:, k]) for k in range(3)], axis=1) / cnt[:, None]
    label = np.full(len(V), -1)
    free = np.arange(len(V))
    tol = max(2.5 * sigma_m, 0.5 * cfg.voxel_m)
    n_lab = 0
    for _ in range(cfg.scene_max_planes):
        if len(free) < cfg.min_plane_points:
            break
        _, inl = _pcd(V[free]).segment_plane(tol, 3, 500)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < cfg.min_plane_points:
            break
        idx = free[inl]
        free = np.delete(free, inl)
        lab = np.asarray(_pcd(V[idx]).cluster_dbscan(eps=max(4 * cfg.voxel_m, 0.5), min_points=5))
        for k in np.unique(lab[lab >= 0]):
            m = idx[lab == k]
            if len(m) < cfg.min_plane_points:
                continue
            sv = np.linalg.svd(V[m] - V[m].mean(axis=0), compute_uv=False) / np.sqrt(len(m))
            if sv[1] > 0.06:  # 2D, not a single ring
                label[m] = n_lab
                n_lab += 1
    if n_lab == 0:
        return []
    # Every patch's plane from the merged voxels (target frame).
    NT = np.zeros((n_lab, 3))
    DT = np.zeros(n_lab)
    for k in range(n_lab):
        m = label == k
        c = V[m].mean(axis=0)
        NT[k] = np.linalg.svd(V[m] - c, full_matrices=False)[2][2]
        DT[k] = NT[k] @ c
    # A point near the plane of another patch in its neighbourhood is ambiguous (the foot of a box face
    # on the ground, the edge between two faces): a voxel there mixes the two surfaces, and its points
    # would be outliers of the patch it was given to. Such points are dropped. Patches of one surface
    # (the ground split into clusters) do not count as others.
    cosang = NT @ NT.T
    same = (np.abs(cosang) > np.cos(np.radians(10.0))) & (np.abs(DT[:, None] - np.sign(cosang) * DT) < 0.2)
    base = kv.min(axis=0) - 1
    dims = kv.max(axis=0) - base + 2
    code = ((kv - base) * np.array([dims[1] * dims[2], dims[2], 1])).sum(axis=1)
    order = np.argsort(code)
    amb = np.zeros(len(V), bool)
    thr = 2.0 * sigma_m + 0.5 * cfg.voxel_m
    own = np.maximum(label, 0)
    for off in np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), axis=-1).reshape(-1, 3):
        c2 = ((kv + off - base) * np.array([dims[1] * dims[2], dims[2], 1])).sum(axis=1)
        pos = np.clip(np.searchsorted(code, c2, sorter=order), 0, len(code) - 1)
        nb = np.where(code[order[pos]] == c2, label[order[pos]], -1)
        other = (nb >= 0) & (label >= 0) & ~same[own, np.maximum(nb, 0)]
        amb |= other & (np.abs(np.einsum("ij,ij->i", V, NT[np.maximum(nb, 0)]) - DT[np.maximum(nb, 0)]) < thr)
    lab_pt = np.where(amb[vox], -1, label[vox])
    lab_s, lab_t = lab_pt[: len(Q)], lab_pt[len(Q) :]
    cos_min = np.cos(np.radians(cfg.max_incidence_deg))
    R, t = T_tgt_src[:3, :3], T_tgt_src[:3, 3]
    out = []
    rng = np.random.default_rng(0)
    for k in range(n_lab):
        # Each scan keeps its points whose range error against the patch's plane is small, then against
        # its own refit (as l2c's board points). A RANSAC slab through a box's corner holds voxels of two
        # faces; their points fail this test except along the edge, and the 2D test below drops such a strip.
        sides = []
        for P, lab_k, n, d in ((P_src, lab_s, R.T @ NT[k], DT[k] - NT[k] @ t), (P_tgt, lab_t, NT[k], DT[k])):
            p = P[lab_k == k]
            r = np.linalg.norm(p, axis=1)
            cu = p @ n / np.maximum(r, 1e-9)
            with np.errstate(divide="ignore", invalid="ignore"):
                keep = (np.abs(cu) > cos_min) & (np.abs(r - d / cu) < 3.5 * sigma_m + cfg.scene_band_m)
            p = p[keep]
            for _ in range(2):
                if len(p) < cfg.scene_min_points:
                    break
                n, d = fit_plane_ranges(p)
                r = np.linalg.norm(p, axis=1)
                p = p[np.abs(r - d / (p @ n / r)) < 3.5 * sigma_m]
            if len(p) < cfg.scene_min_points:
                break
            sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(len(p))
            if sv[1] < 0.06:
                break
            if len(p) > cfg.scene_max_points:  # bounded work per patch; the ground has ~10^5 points
                p = p[rng.choice(len(p), cfg.scene_max_points, replace=False)]
            sides.append(p)
        if len(sides) == 2:
            out.append((sides[0], sides[1]))
    return out


def _planes_problem(points_a, points_b, T0_b_a, estimate_offsets):
    """Residuals and Jacobian of the joint range-residual problem of :func:`refine_planes_joint`.

    Parameters ``x``: left perturbation of ``T0_b_a`` (6), per patch a normal tilt (2) and offset change (1)
    about its plane fitted in frame ``a``, then optionally the two range offset corrections. Returns
    ``(res, jac, unpack, npar)``; ``unpack(x) -> (T, normals, offsets, |m|, range offsets)``.
    """
    from .l2c import _apply

    K = len(points_a)
    Pa, Pb = np.concatenate(points_a), np.concatenate(points_b)
    ka = np.concatenate([np.full(len(p), k) for k, p in enumerate(points_a)])
    kb = np.concatenate([np.full(len(p), k) for k, p in enumerate(points_b)])
    ra, rb = np.linalg.norm(Pa, axis=1), np.linalg.norm(Pb, axis=1)
    ua, ub = Pa / ra[:, None], Pb / rb[:, None]
    planes = [fit_plane_ranges(p) for p in points_a]
    n0 = np.array([n for n, _ in planes])
    d0 = np.array([d for _, d in planes])
    e1 = np.cross(n0, np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n0, e1)
    Ma, M = len(Pa), len(Pa) + len(Pb)
    no = 2 if estimate_offsets else 0
    npar = 6 + 3 * K + no
    cols_k = 6 + 3 * np.arange(K)

    def unpack(x):
        T = _apply(x[:6], T0_b_a)
        q = x[6 : 6 + 3 * K].reshape(K, 3)
        m = n0 + q[:, :1] * e1 + q[:, 1:2] * e2
        nrm = np.linalg.norm(m, axis=1)
        off = x[6 + 3 * K : 6 + 3 * K + no] if estimate_offsets else np.zeros(2)
        return T, m / nrm[:, None], d0 + q[:, 2], nrm, off

    def res(x):
        T, n, d, _, off = unpack(x)
        ca = np.einsum("ij,ij->i", n[ka], ua)
        nb = n @ T[:3, :3].T
        db = d + nb @ T[:3, 3]
        cb = np.einsum("ij,ij->i", nb[kb], ub)
        return np.concatenate([ra - off[0] - d[ka] / ca, rb - off[1] - db[kb] / cb])

    def jac(x, ncols=None, sparse=False):
        T, n, d, nrm, _ = unpack(x)
        R, t = T[:3, :3], T[:3, 3]
        J = (
            _SparseRows(M, npar if ncols is None else ncols)
            if sparse
            else np.zeros((M, npar if ncols is None else ncols))
        )
        ia, ib = np.arange(Ma), Ma + np.arange(len(Pb))
        dn = [(e - np.einsum("ij,ij->i", e, n)[:, None] * n) / nrm[:, None] for e in (e1, e2)]
        ca = np.einsum("ij,ij->i", n[ka], ua)
        g_a = (d[ka] / ca**2)[:, None] * ua
        for j in range(2):
            J[ia, cols_k[ka] + j] = np.einsum("ij,ij->i", g_a, dn[j][ka])
        J[ia, cols_k[ka] + 2] = -1.0 / ca
        nb = n @ R.T
        db = d + nb @ t
        cb = np.einsum("ij,ij->i", nb[kb], ub)
        g_b = -(R.T @ t)[None, :] / cb[:, None] + (db[kb] / cb**2)[:, None] * (ub @ R)
        for j in range(2):
            J[ib, cols_k[kb] + j] = np.einsum("ij,ij->i", g_b, dn[j][kb])
        J[ib, cols_k[kb] + 2] = -1.0 / cb
        J[ib, :3] = (db[kb] / cb**2)[:, None] * np.cross(nb[kb], ub)
        J[ib, 3:6] = -nb[kb] / cb[:, None]
        if estimate_offsets:
            J[ia, 6 + 3 * K] = -1.0
            J[ib, 7 + 3 * K] = -1.0
        return J.tocsr() if sparse else J

    return res, jac, unpack, npar


class _SparseRows:
    """Collects ``J[rows, cols] = values`` assignments (as the dense Jacobian code makes them) into a sparse
    matrix: each row of the plane problem has at most 10 non-zeros (transform, its plane, its offset)."""

    def __init__(self, n_rows: int, n_cols: int) -> None:
        self.shape = (n_rows, n_cols)
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def __setitem__(self, key, value) -> None:
        rows, cols = key
        rows = np.asarray(rows)
        if isinstance(cols, slice):
            cols = np.arange(*cols.indices(self.shape[1]))
            rr = np.repeat(rows, len(cols))
            cc = np.tile(cols, len(rows))
            vv = np.broadcast_to(value, (len(rows), len(cols))).ravel()
        else:
            rr = rows
            cc = np.broadcast_to(np.asarray(cols), rows.shape)
            vv = np.broadcast_to(value, rows.shape)
        self.parts.append((rr.ravel(), np.asarray(cc).ravel(), np.asarray(vv, float).ravel()))

    def tocsr(self):
        from scipy.sparse import coo_matrix

        r, c, v = (np.concatenate(x) for x in zip(*self.parts, strict=True))
        return coo_matrix((v, (r, c)), shape=self.shape).tocsr()


def _irls_gauss_newton(res, jac_sparse, x0: np.ndarray, f_scale: float, iterations: int = 30) -> np.ndarray:
    """The soft-L1 minimum of ``res`` by iteratively reweighted Gauss-Newton on a sparse Jacobian.

    Same cost as scipy's ``least_squares(loss="soft_l1")`` (weights ``(1 + (r/f)^2)^-1/2`` are its
    ``rho'``), solved through the small dense normal equations ``J^T W J`` (a few hundred unknowns)
    instead of scipy's dense SVD of a 10^5-row Jacobian: ~20x faster on the lidar_camera scene problem.
    A small Levenberg damping keeps the first steps safe; the start is the board-plane solution.
    """
    x = np.array(x0, float)

    def cost(x_):
        r_ = res(x_)
        return float(np.sum(2.0 * f_scale**2 * (np.sqrt(1.0 + (r_ / f_scale) ** 2) - 1.0)))

    c = cost(x)
    lam = 1e-6
    for _ in range(iterations):
        r = res(x)
        w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
        J = jac_sparse(x)
        JW = J.multiply(w[:, None]).tocsr()
        H = (JW.T @ J).toarray()
        g = JW.T @ r
        while True:
            dx = -np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), g)
            c_new = cost(x + dx)
            if c_new <= c or lam > 1e6:
                break
            lam *= 10.0
        if c_new > c:
            break
        x, c, lam = x + dx, c_new, max(lam / 10.0, 1e-9)
        if np.abs(dx[:3]).max() < 1e-9 and np.abs(dx[3:6]).max() < 1e-8:
            break
    return x


def refine_planes_joint(
    points_a: list[np.ndarray],
    points_b: list[np.ndarray],
    T0_b_a: np.ndarray,
    sigma_m: float,
    estimate_offsets: bool = False,
    sparse: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``T_b_a``, one plane per patch and optionally both range offset corrections, jointly.

    The maximum-likelihood problem for range noise (each LiDAR's noise is along its own rays): the
    residual of every point is its range minus where its ray meets its patch's plane, the planes are
    unknowns (in frame ``a``). Point-to-plane ICP instead puts the noisy points in its Jacobian and takes
    the target normals from noisy neighbourhoods (errors in variables).
    With ``estimate_offsets`` each LiDAR's range offset correction (a measured range is ``true + o``;
    added to what was already removed from the points) is estimated too: the patches' planarity at
    different incidences separates it from the plane offsets. That assumes the patches are flat to well
    under the range noise (boxes, boards, paved ground).

    Parameters
    ----------
    points_a, points_b
        Per patch, its points ``(N, 3)`` in LiDAR ``a`` and ``b``.
    T0_b_a
        Starting transform (``p_b = T_b_a p_a``).
    sigma_m
        Range noise (robust loss scale).
    estimate_offsets
        Also estimate the two range offset corrections.
    sparse
        Solve on the sparse Jacobian (:func:`_irls_gauss_newton`; same cost, for 10^5 points and more).

    Returns
    -------
    T_b_a, covariance, offsets_m, offsets_sigma_m
        The transform, its 6x6 left-perturbation covariance ``s^2 (J^T J)^-1`` (marginal over the planes
        and offsets), the offset corrections of ``a`` and ``b`` (zeros when not estimated) and their 1-sigma.
    """
    from scipy.optimize import least_squares

    res, jac, unpack, npar = _planes_problem(points_a, points_b, T0_b_a, estimate_offsets)
    f_scale = max(2.0 * sigma_m, 1e-4)
    if sparse:
        x = _irls_gauss_newton(res, lambda x_: jac(x_, sparse=True), np.zeros(npar), f_scale)
    else:
        x = least_squares(
            res, np.zeros(npar), jac=jac, loss="soft_l1", f_scale=f_scale, method="trf", x_scale="jac"
        ).x
    T, *_, off = unpack(x)
    J, r = jac(x, sparse=sparse), res(x)
    w = 1.0 / np.sqrt(1.0 + (r / f_scale) ** 2)
    s2 = float(np.sum(w * r**2) / max(len(r) - npar, 1))
    H = (J.multiply(w[:, None]).T @ J).toarray() if sparse else (J * w[:, None]).T @ J
    C = np.linalg.pinv(H) * s2
    off_sig = np.sqrt(np.diag(C)[npar - 2 :]) if estimate_offsets else np.zeros(2)
    return T, C[:6, :6], np.asarray(off, float), off_sig


def ground_points(P: np.ndarray, sigma_m: float, max_points: int = 10000, voxel_m: float = 0.1) -> np.ndarray:
    """The points ``(N, 3)`` of a scan (sensor frame) on its largest plane (the ground), at most ``max_points``.

    RANSAC (open3d ``segment_plane``) on the voxelised points finds the plane; the raw points are then
    re-selected by their range error against the plane refitted on range residuals (the LiDAR's noise is
    along its rays), as l2c does for the boards. A random subset keeps the work bounded.
    """
    if len(P) < 10:
        return P[:0]
    V = np.asarray(_pcd(P).voxel_down_sample(voxel_m).points)
    _, inl = _pcd(V).segment_plane(max(2.5 * sigma_m, 0.5 * voxel_m), 3, 500)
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

    res_b, jac_b, unpack, npar = _planes_problem(points_a, points_b, T0_b_a, estimate_offsets)
    src = np.asarray(_pcd(scene_a).voxel_down_sample(voxel_m).points)
    if len(src) > max_scene_points:
        src = src[np.random.default_rng(seed).choice(len(src), max_scene_points, replace=False)]
    tgt0 = np.asarray(_pcd(scene_b).voxel_down_sample(voxel_m).points)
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
        # Left perturbation (w, v) moves p by w x (p - v0) + v, with v0 = x[3:6] (see l2c._apply).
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
        tgt_pc = _pcd(tgt)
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


def refine_scene_planes(
    P_src: np.ndarray,
    P_tgt: np.ndarray,
    T0: np.ndarray,
    cfg: L2LConfig,
    sigma_m: float,
    estimate_offsets: bool = False,
) -> tuple[np.ndarray, np.ndarray, int, float, np.ndarray, np.ndarray] | None:
    """``T_tgt_src`` from the shared scene's planar patches (:func:`scene_plane_points`, :func:`refine_planes_joint`).

    Returns (T, 6x6 covariance, patches, condition number of the patch normals, offset corrections of
    source and target, their 1-sigma), or None when fewer than 3 patches are shared or their normals do
    not span 3D (condition number above ``max_condition``).
    """
    T = T0
    off = np.zeros(2)
    for _ in range(2):  # re-segment with the refined transform
        Ps = P_src * (1.0 - off[0] / np.linalg.norm(P_src, axis=1, keepdims=True))
        Pt = P_tgt * (1.0 - off[1] / np.linalg.norm(P_tgt, axis=1, keepdims=True))
        pats = scene_plane_points(Ps, Pt, T, cfg, sigma_m)
        if len(pats) < 3:
            return None
        normals = np.array([fit_plane_ranges(b)[0] for _, b in pats])
        # Each normal weighted by its patch's support, so that a few small faces do not fake a spread;
        # capped, so that the ground's ~10^4 points do not hide a well-supported face either.
        w = np.sqrt([min(len(a), len(b), 1000) for a, b in pats])
        sv = np.linalg.svd(normals * (w / w.max())[:, None], compute_uv=False)
        cond = float(sv[0] / max(sv[-1], 1e-12))
        if cond > cfg.max_condition:
            return None
        T, cov, d_off, off_sig = refine_planes_joint(
            [a for a, _ in pats], [b for _, b in pats], T, sigma_m, estimate_offsets, sparse=True
        )
        off = off + d_off
    return T, cov, len(pats), cond, off, off_sig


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
        T_start = T
        T, rmse, fit = _icp(src, tgt, T, cfg, sigma_m)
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


def _icp(src, tgt, T: np.ndarray, cfg: L2LConfig, sigma_m: float) -> tuple[np.ndarray, float, float]:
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

    src = _pcd(scene_a).voxel_down_sample(cfg.voxel_m)
    if keep_fraction < 1.0:
        P = np.asarray(src.points)
        keep = np.random.default_rng(seed).random(len(P)) < keep_fraction
        src = _pcd(P[keep])
    tgt = _pcd(scene_b).voxel_down_sample(cfg.voxel_m)
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(10 * cfg.voxel_m, 0.5), max_nn=40))
    T, rmse, fit = _icp(src, tgt, np.asarray(T0_b_a, float), cfg, sigma_m)
    cov = _icp_covariance(
        np.asarray(src.points),
        np.asarray(tgt.points),
        np.asarray(tgt.normals),
        T,
        0.5 * cfg.icp_max_distance_m,
    )
    return T, cov, rmse, fit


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


def _shift_ranges(P: np.ndarray, d_m: float) -> np.ndarray:
    """Points ``(N, 3)`` with ``d_m`` more range offset removed (true range = range - d_m)."""
    return P * (1.0 - d_m / np.maximum(np.linalg.norm(P, axis=1, keepdims=True), 1e-9))


def _register_sweep(
    rig: Rig,
    cols: dict,
    boom: np.ndarray,
    scans: dict,
    source: str,
    target: str,
    cfg: L2LConfig,
    sigma_m: float,
    starts: list[StepResult] | None = None,
) -> list[StepResult]:
    """Register every step, lowest boom reading first; ``starts``: a previous pass's results to start from."""
    from ..kinematics import T_vehicle_sensor, joints_from_readings, link_poses

    axis = np.array(rig.boom_joint.axis_direction_cabin)
    prev_by_step = {s.step: s for s in starts} if starts else {}
    steps: list[StepResult] = []
    prev = None
    for i in np.argsort(boom):
        Ps, Pt = scans[i]
        step = int(cols["step"][i])
        if step in prev_by_step:
            T0, init = prev_by_step[step].T, prev_by_step[step].init
        elif prev is None:
            rd = {c: (float(cols[c][i]) if c in cols else 0.0) for c in JOINT_COLUMNS}
            j = joints_from_readings(rig, *(rd[c] for c in JOINT_COLUMNS))
            T0 = invert(T_vehicle_sensor(rig, j, target)[0]) @ T_vehicle_sensor(rig, j, source)[0]
            init = "rig"
        else:
            rd = {c: (float(cols[c][i]) if c in cols else 0.0) for c in JOINT_COLUMNS}
            j = joints_from_readings(rig, *(rd[c] for c in JOINT_COLUMNS))
            # Previous solution turned by the IMU's angle change about the rig's boom axis (in the target frame).
            T_cabin_tgt = invert(link_poses(rig, j)["cabin"][0]) @ T_vehicle_sensor(rig, j, target)[0]
            T_bj = make_T(np.eye(3), rig.boom_joint.axis_point_cabin_m)
            dR = make_T(rot_axis_angle(axis, np.radians(boom[i] - prev[0])), np.zeros(3))
            G = invert(T_cabin_tgt) @ T_bj @ dR @ invert(T_bj) @ T_cabin_tgt
            T0 = G @ prev[1]
            init = "previous"
        Tp, T, cov, nm, rmse, fit, how = register(Ps, Pt, T0, cfg, sigma_m, init)
        steps.append(StepResult(step, float(boom[i]), Tp, T, cov, nm, rmse, fit, how))
        prev = (boom[i], T)
    return steps


def scene_transform_steps(
    steps: list[StepResult], scans: dict, cfg: L2LConfig, sigma_m: float
) -> list[StepResult]:
    """Steps whose transform the scene's planar patches pin (see ``L2LConfig.scene_transform``) take it.

    ``scans`` in the order of ``steps`` (lowest boom reading first), range offsets applied. A step keeps
    ICP's result when the patches' normals do not span 3D, their 1-sigma is above the configured bounds,
    or the result is further than ``max_icp_jump`` from ICP's.
    """
    out = []
    for s, (Ps, Pt) in zip(steps, scans.values(), strict=True):
        r = refine_scene_planes(Ps, Pt, s.T, cfg, sigma_m)
        if r is not None:
            T, cov = r[0], r[1]
            s_rot = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
            s_tr = float(np.sqrt(np.trace(cov[3:, 3:])))
            dr, dt = pose_error(T, s.T)
            if (
                s_rot <= cfg.scene_transform_max_sigma_deg
                and s_tr <= cfg.scene_transform_max_sigma_m
                and dr <= cfg.max_icp_jump_deg
                and dt <= cfg.max_icp_jump_m
            ):
                s = replace(s, T=T, covariance=cov, init=s.init + "+scene-planes")
        out.append(s)
    return out


def sweep_range_offsets(steps: list[StepResult], scans: dict, cfg: L2LConfig, sigma_m: float) -> dict | None:
    """Range offset corrections of the source and target LiDAR from the sweep's planar patches.

    On ``scene_offset_steps`` evenly spread steps, :func:`refine_scene_planes` with the offsets free, from
    the step's ICP result; the per-step estimates are averaged. The 1-sigma is the larger of the formal
    one of the mean and the steps' scatter (standard deviation). Not the scatter over sqrt(n): the steps see
    the same scene, patches and segmentation pattern, so their errors are not independent; on the standard
    simulated sweeps the error was 1.4-2.0x the scatter over sqrt(5) and 0.6-0.9x the scatter. None when no
    step has enough shared patches.
    """
    # ``scans`` was filled in the same order (lowest boom reading first) as ``steps``.
    pairs = list(zip(steps, scans.values(), strict=True))
    idx = np.unique(np.round(np.linspace(0, len(pairs) - 1, min(cfg.scene_offset_steps, len(pairs)))))
    est, sig = [], []
    for k in idx.astype(int):
        s, (Ps, Pt) = pairs[k]
        r = refine_scene_planes(Ps, Pt, s.T, cfg, sigma_m, estimate_offsets=True)
        if r is not None:
            est.append(r[4])
            sig.append(r[5])
    if not est:
        return None
    E, S = np.array(est), np.array(sig)
    w = 1.0 / np.maximum(S, 1e-6) ** 2
    mean = (E * w).sum(axis=0) / w.sum(axis=0)
    formal = 1.0 / np.sqrt(w.sum(axis=0))
    scatter = E.std(axis=0, ddof=1) if len(E) > 1 else formal * np.inf
    return {
        "correction_m": [float(v) for v in mean],
        "sigma_m": [float(v) for v in np.maximum(formal, scatter)],
        "per_step_m": E.tolist(),
        "steps_used": len(E),
        "applied": False,
    }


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

    The per-angle transforms are the input of s2v, kept in the result and the report ``l2l.json``. With
    ``scene_offsets`` (default) both LiDARs' range offsets are re-estimated from the sweep's planar
    patches (:func:`sweep_range_offsets`); when well determined they replace the rig's, the ICP runs
    again with them, and the result's rig (written to ``out_rig``) carries them.
    """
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
    warnings: list[str] = []
    extra: dict = {}
    offsets = {source: rig.lidars[source].range_offset_m, target: rig.lidars[target].range_offset_m}
    scans = {}
    for i in np.argsort(boom):
        fs, ft = capture_dir / cols[f"scan_{source}"][i], capture_dir / cols[f"scan_{target}"][i]
        for f in (fs, ft):
            if not f.is_file():
                raise InputDataError(f"LiDAR scan missing for sweep step {int(cols['step'][i])}: {f}")
        scans[i] = (_points(fs, offsets[source]), _points(ft, offsets[target]))
    steps = _register_sweep(rig, cols, boom, scans, source, target, config, sig)
    if config.scene_offsets:
        est = sweep_range_offsets(steps, scans, config, sig)
        extra["range_offsets"] = est
        if est is not None and max(est["sigma_m"]) < config.max_offset_sigma_m:
            d_s, d_t = est["correction_m"]
            log.info(
                "l2l: range offsets from the sweep's planes %s %.2f cm (rig %.2f), %s %.2f cm (rig %.2f); ICP again",
                source,
                100 * (offsets[source] + d_s),
                100 * offsets[source],
                target,
                100 * (offsets[target] + d_t),
                100 * offsets[target],
            )
            scans = {k: (_shift_ranges(a, d_s), _shift_ranges(b, d_t)) for k, (a, b) in scans.items()}
            offsets = {source: offsets[source] + d_s, target: offsets[target] + d_t}
            steps = _register_sweep(rig, cols, boom, scans, source, target, config, sig, steps)
            rig = replace(
                rig,
                lidars={
                    **rig.lidars,
                    source: replace(rig.lidars[source], range_offset_m=float(offsets[source])),
                    target: replace(rig.lidars[target], range_offset_m=float(offsets[target])),
                },
            )
            est["applied"] = True
        elif est is not None:
            warnings.append(
                f"l2l: range offsets from the sweep's planes are poorly determined (1-sigma "
                f"{100 * est['sigma_m'][0]:.2f} / {100 * est['sigma_m'][1]:.2f} cm); the rig's are kept"
            )
    if config.scene_transform:
        steps = scene_transform_steps(steps, scans, config, sig)
        n_sc = sum(s.init.endswith("+scene-planes") for s in steps)
        if n_sc < len(steps):
            warnings.append(
                f"l2l: the scene's planes pin the transform at {n_sc} of {len(steps)} steps; ICP kept at the others "
                "(vertical faces in several directions in both LiDARs' view help: docs/calibration.md, capture guidance)"
            )
    for s in steps:
        if s.T_planes is None:
            warnings.append(
                f"l2l step {s.step}: planes do not constrain the transform ({s.planes_matched} matched); used {s.init} + ICP"
            )
    if len(steps) >= 2 and boom.max() - boom.min() < 1e-6:
        warnings.append("l2l: all sweep steps have the same boom reading; s2v needs the boom moved")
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
