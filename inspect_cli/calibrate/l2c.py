"""L2C: LiDAR-to-camera extrinsic from board poses seen at the same instant by a camera and a LiDAR.

Per pose: the board's pose in the camera from PnP on its corners gives the board plane and the backing
board's outline in the camera frame. The board's points in the LiDAR scan are found automatically:
the points near where the board must be (from the current extrinsic estimate), a RANSAC plane
(open3d ``segment_plane``) among them, and its inliers inside the backing board's outline. The
extrinsic minimises the range residuals of those LiDAR points against the camera's board planes (how
far along its ray each point is from where the ray meets the plane: the LiDAR's noise is along its
rays; robust soft-L1 loss, scipy ``least_squares``), optionally with the LiDAR's range offset (Kim et
al., ICRA 2021: an unmodelled offset of a few cm becomes a few cm of translation). Points are
re-selected with the solved extrinsic and the problem solved again.

Covariance: cluster-robust (sandwich) estimate with one cluster per pose, because the camera's plane
error is shared by all points of a pose, which a plain ``(J^T J)^-1 s^2`` would treat as independent.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, InputDataError, ParameterError
from ..geometry import invert, pose_error
from ..io.pcd import read_pcd
from ..io.tables import JOINT_COLUMNS, read_table
from ..progress import track
from ..rig import Rig, Transform, save_rig
from . import _report
from .board import Board, board_pose, detect_corners
from .l2l import ground_points, icp_scene, refine_planes_scene_joint
from .l2l_config import L2LConfig
from .patches import scene_plane_points
from .planes import Patch, apply_left_perturbation, fit_plane_ranges, refine_planes_joint, solve_plane_pairs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class L2CConfig:
    estimate_range_offset: bool = True
    """Estimate the LiDAR's constant range offset jointly with the extrinsic."""
    crop_m: float = 0.35
    """First pass: keep LiDAR points this close to the predicted board (plane distance and outline margin).
    It must cover the error of the starting extrinsic (CAD rig: ~2 deg, ~10 cm at 3 m)."""
    edge_trim_m: float = 0.03
    """Second pass: drop points this close to the backing board's edge (beam footprint straddles it)."""
    min_points: int = 30
    """Fewest board points for a pose to count."""
    max_condition: float = 15.0
    """Largest allowed condition number of the stacked board normals (3D spread of the poses)."""
    passes: int = 3
    """Select-then-solve passes."""
    max_offset_sigma_m: float = 0.01
    """Warn when the estimated range offset's 1-sigma is above this (tiny simulated capture: 5 cm)."""
    jackknife: bool = True
    """Covariance from leave-one-pose-out re-solves (the larger of it and the sandwich estimate per axis):
    on simulated captures the sandwich alone was 2-3x optimistic in translation."""
    l2l_scene: bool = True
    """Refine the LiDAR-to-LiDAR transform from the board planes with the static scene both LiDARs see
    besides the boards (:func:`board_plane_l2l`, key ``scene_planes``): its planar patches (ground, walls,
    box faces) as more planes of the same range-residual problem, both range offsets estimated. On the
    simulated site with a wall, a container and a box it was better than the board planes alone on both
    seeds and every scene subset (docs/calibration.md, l2l); on flat ground alone it fixes tilt, height
    and the offsets but not yaw."""
    l2l_scene_compare: bool = False
    """Also the scene forms measured and not adopted (keys ``scene_o3d_icp``: open3d point-to-plane ICP with
    a Tukey kernel from the board-plane result; ``scene_icp``: the joint board range + scene ICP cost;
    ``scene_ground``: the ground as the only scene plane). The benchmark turns it on; it adds 1-3 minutes."""
    l2l_scene_poses: int = 8
    """Poses (evenly spread) whose scans give the scene for ``l2l_scene``: the scene is static, so more
    poses add only independent range noise on the same surfaces."""
    l2l_scene_max_jump_deg: float = 0.3
    l2l_scene_max_jump_m: float = 0.03
    """A scene refinement further from the board-plane result than this, or than 4x that result's 1-sigma
    (its translation's plus l2c's two range offsets', which it inherits), plus the length of the scene's two
    range offset corrections (they move the transform legitimately), is not used (a wrong patch, e.g.
    something moved between the poses); the board-plane result is kept with a warning. The tiny simulated
    capture's board planes are 0.3 deg / 5 cm off (l2c's cabin offset 3 cm off), and the scene fixes that."""


@dataclass(frozen=True)
class PoseObs:
    """One board pose: the camera's plane and the LiDAR points on the board."""

    pose: str
    n_cam: np.ndarray
    """Board plane unit normal in the camera frame (pointing away from the camera)."""
    d_cam: float
    """Plane offset: ``n_cam . p = d_cam`` for points on the board (m)."""
    T_cam_board: np.ndarray
    points_lidar: np.ndarray = field(repr=False)
    """Board points ``(N, 3)`` in the LiDAR frame."""


@dataclass(frozen=True)
class L2CSolution:
    T_cam_lidar: np.ndarray
    range_offset_m: float
    covariance: np.ndarray
    """6x6 left-perturbation covariance [rotvec rad, translation m] of ``T_cam_lidar``."""
    range_offset_sigma_m: float
    rms_m: float
    per_pose_rms_m: np.ndarray
    residuals_m: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class L2CPairResult:
    camera: str
    lidar: str
    transform: Transform
    """``T_<camera>_<lidar>``."""
    range_offset_m: float
    range_offset_sigma_m: float
    poses_used: tuple[str, ...]
    poses_skipped: tuple[str, ...]
    per_pose_rms_m: tuple[float, ...]
    points_per_pose: tuple[int, ...]

    def summary(self) -> dict:
        return {
            "name": self.transform.name,
            "camera": self.camera,
            "lidar": self.lidar,
            "matrix": _report.mat_list(self.transform.matrix),
            "sigma": _report.sigma_summary(self.transform.covariance),
            "rms_m": self.transform.rms,
            "range_offset_m": self.range_offset_m,
            "range_offset_sigma_m": self.range_offset_sigma_m,
            "poses_used": len(self.poses_used),
            "poses_skipped": list(self.poses_skipped),
        }


@dataclass(frozen=True)
class L2CResult:
    pairs: tuple[L2CPairResult, ...]
    warnings: tuple[str, ...]
    rig: Rig
    rig_path: Path | None
    report_path: Path | None
    lidar_to_lidar: dict = field(default_factory=dict)
    """``T_<lidar b>_<lidar a>`` -> {matrix, method, board_planes, scene_planes, planes, condition, via_camera, ...}:
    from the board planes both LiDARs saw, refined with the scene's planar patches (:func:`board_plane_l2l`),
    and through the camera. Report only: the rig's transforms come from l2l / s2v on the boom sweep."""

    def pair(self, camera: str, lidar: str) -> L2CPairResult:
        return next(p for p in self.pairs if p.camera == camera and p.lidar == lidar)

    def summary(self) -> dict:
        return {
            "transforms": [p.summary() for p in self.pairs],
            "lidar_to_lidar": [{"name": k, **v} for k, v in self.lidar_to_lidar.items()],
            "warnings": list(self.warnings),
            "rig": None if self.rig_path is None else str(self.rig_path),
            "report": None if self.report_path is None else str(self.report_path),
        }


def check_normals(normals: np.ndarray, max_condition: float, what: str) -> float:
    """Condition number of stacked plane normals ``(K, 3)``; CalibrationError when they do not span 3D."""
    if len(normals) < 3:
        raise CalibrationError(
            f"{what}: only {len(normals)} usable board pose(s); need >= 3 (better 10+) with the board tilted differently "
            "(left/right, up/down, and facing the sensors)"
        )
    s = np.linalg.svd(np.asarray(normals), compute_uv=False)
    cond = float(s[0] / max(s[-1], 1e-12))
    if cond > max_condition:
        raise CalibrationError(
            f"{what}: board normals do not span 3D (condition number {cond:.0f} > {max_condition:g}); add poses with the "
            "board tilted 20-40 degrees about its horizontal and its vertical axis, in both directions"
        )
    return cond


def solve_planes(
    obs: list[PoseObs],
    T0_cam_lidar: np.ndarray,
    sigma_m: float,
    estimate_offset: bool = True,
    offset0_m: float = 0.0,
) -> L2CSolution:
    """Minimise the range residuals of LiDAR board points against the camera's board planes.

    Parameters
    ----------
    obs
        Poses with camera planes and LiDAR points.
    T0_cam_lidar
        Starting extrinsic.
    sigma_m
        LiDAR range noise (sets the robust loss scale).
    estimate_offset
        Also estimate the range offset ``o``: a measured point ``p`` is at true range ``|p| - o``.
    """
    from scipy.optimize import least_squares

    P = np.concatenate([o.points_lidar for o in obs])
    idx = np.concatenate([np.full(len(o.points_lidar), i) for i, o in enumerate(obs)])
    N = np.array([o.n_cam for o in obs])[idx]
    D = np.array([o.d_cam for o in obs])[idx]
    rng_m = np.linalg.norm(P, axis=1)
    u = P / rng_m[:, None]
    npar = 7 if estimate_offset else 6

    # Residual: the range error along each ray, not the point-to-plane distance. A LiDAR's noise is along
    # its rays; with the noisy point inside the Jacobian, the point-to-plane cost's expectation carries a
    # term sigma^2 * sum (n . R u)^2 that depends on the rotation (errors in variables), and minimising it
    # turns the rays towards grazing incidence. On the standard simulated capture that biased the cabin
    # LiDAR by ~0.1 deg and ~0.9 cm (Monte Carlo over noise draws, same board poses). The range residual
    # ``|p| - o - rho(x)`` (rho: where the ray meets the camera's plane) has the noise alone as its error.
    def parts(x):
        off = x[6] if estimate_offset else offset0_m
        T = apply_left_perturbation(x, T0_cam_lidar)
        a = (u @ T[:3, :3].T * N).sum(axis=1)  # cos(incidence) in the camera frame
        a = np.where(np.abs(a) < 0.1, np.copysign(0.1, a), a)  # grazing rays: bounded, not infinite
        rho = (D - N @ T[:3, 3]) / a
        return T, a, rho, rng_m - off - rho

    def model(x):
        return parts(x)[3]

    def jac(x):
        # Left perturbation [w, v] of T: d rho / dw = -((t + rho R u) x n) / a, d rho / dv = -n / a.
        T, a, rho, _ = parts(x)
        pm = T[:3, 3] + rho[:, None] * (u @ T[:3, :3].T)  # the model point on the plane
        J = np.empty((len(P), npar))
        J[:, :3] = np.cross(pm, N) / a[:, None]
        J[:, 3:6] = N / a[:, None]
        if estimate_offset:
            J[:, 6] = -1.0
        return J

    x0 = np.zeros(npar)
    if estimate_offset:
        x0[6] = offset0_m
    f_scale = max(2.0 * sigma_m, 1e-4)
    sol = least_squares(
        model,
        x0,
        jac=jac,
        loss="soft_l1",
        f_scale=f_scale,
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    # Re-linearise at the solution (small-angle jac is exact there) and form the sandwich covariance.
    x = sol.x
    r = model(x)
    J = jac(np.concatenate([x[:6], x[6:]]))
    z = (r / f_scale) ** 2
    w = 1.0 / np.sqrt(1.0 + z)  # soft_l1 IRLS weights
    A = (J * w[:, None]).T @ J
    Ainv = np.linalg.pinv(A)
    G = len(obs)
    g = np.zeros((G, npar))
    np.add.at(g, idx, J * (w * r)[:, None])
    B = g.T @ g
    dof = max(len(P) - npar, 1)
    cov_cluster = Ainv @ B @ Ainv * (G / max(G - 1, 1)) * ((len(P) - 1) / dof)
    s2 = float(np.sum(w * r**2) / dof)
    cov_iid = Ainv * s2
    # The larger of the two: the cluster estimate is noisy with few poses, the iid one too small when
    # the camera planes carry error.
    cov = cov_cluster if np.trace(cov_cluster[:6, :6]) >= np.trace(cov_iid[:6, :6]) else cov_iid
    T = apply_left_perturbation(x, T0_cam_lidar)
    # The perturbation is about T0; the last pass starts at the previous solution, so the increment is
    # tiny and the covariance holds at T as well.
    cov6 = cov[:6, :6]
    per = np.sqrt(np.bincount(idx, r**2, G) / np.maximum(np.bincount(idx, None, G), 1))
    return L2CSolution(
        T_cam_lidar=T,
        range_offset_m=float(x[6]) if estimate_offset else offset0_m,
        covariance=cov6,
        range_offset_sigma_m=float(np.sqrt(cov[6, 6])) if estimate_offset else 0.0,
        rms_m=float(np.sqrt(np.mean(r**2))),
        per_pose_rms_m=per,
        residuals_m=r,
    )


def jackknife_covariance(
    obs: list[PoseObs], sol: L2CSolution, sigma_m: float, estimate_offset: bool
) -> L2CSolution:
    """Replace the covariance by the leave-one-pose-out jackknife where that is larger (per parameter)."""
    T = sol.T_cam_lidar
    xs = []
    for k in range(len(obs)):
        s = solve_planes(obs[:k] + obs[k + 1 :], T, sigma_m, estimate_offset, sol.range_offset_m)
        D = s.T_cam_lidar @ invert(T)
        xs.append(
            np.concatenate([from_rotvec_inv(D[:3, :3]), D[:3, 3], [s.range_offset_m - sol.range_offset_m]])
        )
    X = np.array(xs)
    n = len(obs)
    Xc = X - X.mean(axis=0)
    cov_jk = (n - 1) / n * Xc.T @ Xc
    cov6 = cov_jk[:6, :6]
    # Keep the larger of the two estimates, axis by axis, with the jackknife's correlations.
    s_old = np.sqrt(np.diag(sol.covariance))
    s_jk = np.sqrt(np.diag(cov6))
    scale = np.maximum(s_old, s_jk) / np.maximum(s_jk, 1e-15)
    cov6 = cov6 * np.outer(scale, scale)
    off_sigma = max(sol.range_offset_sigma_m, float(np.sqrt(cov_jk[6, 6]))) if estimate_offset else 0.0
    return replace(sol, covariance=cov6, range_offset_sigma_m=off_sigma)


def from_rotvec_inv(R: np.ndarray) -> np.ndarray:
    from ..geometry import rotvec

    return rotvec(R)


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


def read_index(capture_dir: Path) -> dict:
    """Columns of ``poses.csv`` in a lidar_camera capture (see docs/calibration.md)."""
    p = Path(capture_dir) / "poses.csv"
    if not p.is_file():
        raise InputDataError(
            f"{capture_dir}: no poses.csv (columns pose, image_<camera>, scan_<lidar>, joint readings)"
        )
    import csv

    with open(p, newline="") as f:
        head = next(csv.reader(f), [])
    text = tuple(h for h in head if h.startswith(("image_", "scan_")))
    t = read_table(p, ("pose",), text=text + ("pose",))
    return t.columns


def initial_extrinsic(rig: Rig, camera: str, lidar: str, readings: dict) -> np.ndarray:
    """``T_<camera>_<lidar>`` from the rig: stored directly, or through the excavator's kinematics."""
    for name in (f"T_{camera}_{lidar}",):
        try:
            return rig.T(name)
        except Exception:
            pass
    from ..kinematics import T_vehicle_sensor, joints_from_readings

    j = joints_from_readings(rig, *(readings.get(c, 0.0) for c in JOINT_COLUMNS))
    try:
        return invert(T_vehicle_sensor(rig, j, camera)[0]) @ T_vehicle_sensor(rig, j, lidar)[0]
    except Exception as err:
        raise InputDataError(
            f"rig '{rig.name}' gives no starting guess for T_{camera}_{lidar}: add it to rig.yaml transforms (a CAD value is enough)"
        ) from err


def refine_board_planes(
    points_a: list[np.ndarray], points_b: list[np.ndarray], T0_b_a: np.ndarray, sigma_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``T_b_a`` between two LiDARs and every board's plane, jointly, from the raw board points.

    Unknowns: the transform and one plane per board (in frame ``a``). Residuals: the range error of every
    point of both LiDARs against its board's plane (the maximum-likelihood problem for range noise). The
    plane-parameter solution (:func:`inspect_cli.calibrate.planes.solve_plane_pairs`) weights every plane
    alike, although a board 7 m from a LiDAR carries a few hundred points and a normal ~0.4 deg off, and a
    board 2 m away a thousand points and a normal ~0.1 deg off; here each point counts once.

    Parameters
    ----------
    points_a, points_b
        Per board, its points ``(N, 3)`` in LiDAR ``a`` and ``b`` (range offsets already removed).
    T0_b_a
        Starting transform (``p_b = T_b_a p_a``).
    sigma_m
        Range noise (robust loss scale).

    Returns
    -------
    T_b_a, covariance
        The transform and its 6x6 left-perturbation covariance ``s^2 (J^T J)^-1`` (marginal over the planes).
    """
    # The same maximum-likelihood problem the l2l scene refinement solves, without range offsets.
    T, cov, _, _ = refine_planes_joint(points_a, points_b, T0_b_a, sigma_m)
    return T, cov


def board_plane_l2l(
    obs_a: list[PoseObs],
    obs_b: list[PoseObs],
    ra: L2CPairResult,
    rb: L2CPairResult,
    sigma_m: float,
    scenes: tuple[np.ndarray, np.ndarray] | None = None,
    config: L2CConfig = L2CConfig(),
) -> dict:
    """``T_<b>_<a>`` between two LiDARs from the boards both saw, refined with the scene, and through the camera.

    Closed form on the fitted planes first, then the joint refinement of :func:`refine_board_planes`
    (``board_planes``). With ``scenes`` (the static scene besides the boards, in frame ``a`` and ``b``,
    l2c's range offsets removed): ``scene_planes``, the planar patches both LiDARs see in it
    (:func:`inspect_cli.calibrate.patches.scene_plane_points`) as more planes of the same range-residual
    problem, both range offsets estimated (the ground, walls and box faces are seen at many incidences,
    which separates the offsets from the planes; :func:`inspect_cli.calibrate.planes.refine_planes_joint`).
    The result's ``matrix`` is ``scene_planes`` when it succeeds (``method``), else ``board_planes``.
    With ``config.l2l_scene_compare`` also the forms measured and not adopted (see :class:`L2CConfig`).
    """

    def unbias(o: PoseObs, off: float) -> np.ndarray:
        P = o.points_lidar
        return P - P / np.linalg.norm(P, axis=1, keepdims=True) * off

    def patch(P: np.ndarray) -> Patch:
        n, d = fit_plane_ranges(P)
        return Patch(n, d, P.mean(axis=0), len(P), 1.0)

    A = {o.pose: o for o in obs_a}
    both = [
        (unbias(A[o.pose], ra.range_offset_m), unbias(o, rb.range_offset_m)) for o in obs_b if o.pose in A
    ]
    via = invert(rb.transform.matrix) @ ra.transform.matrix
    if len(both) < 3:
        return {"matrix": None, "planes": len(both), "condition": None, "via_camera": _report.mat_list(via)}
    pairs = [(patch(a), patch(b)) for a, b in both]
    T0, cond = solve_plane_pairs(pairs, np.sqrt([min(a.n_points, b.n_points) for a, b in pairs]))
    T, cov = refine_board_planes([a for a, _ in both], [b for _, b in both], T0, sigma_m)
    out = {
        "matrix": _report.mat_list(T),
        "sigma": _report.sigma_summary(cov),
        "method": "board_planes",
        "board_planes": {"matrix": _report.mat_list(T), "sigma": _report.sigma_summary(cov)},
        "closed_form": _report.mat_list(T0),
        "planes": len(pairs),
        "condition": cond,
        "via_camera": _report.mat_list(via),
        "warnings": [],
    }
    if scenes is None or min(len(scenes[0]), len(scenes[1])) < 100:
        return out
    pa, pb = [a for a, _ in both], [b for _, b in both]
    pats = scene_plane_points(scenes[0], scenes[1], T, L2LConfig(), sigma_m)
    if pats:
        t0 = time.perf_counter()
        Ts, cs, off, off_sig = refine_planes_joint(
            pa + [p for p, _ in pats],
            pb + [q for _, q in pats],
            T,
            sigma_m,
            estimate_offsets=True,
            sparse=True,
        )
        dr, dt = pose_error(Ts, T)
        s_rot = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
        s_tr = float(np.sqrt(np.trace(cov[3:, 3:]))) + float(
            np.hypot(ra.range_offset_sigma_m, rb.range_offset_sigma_m)
        )
        max_deg = max(config.l2l_scene_max_jump_deg, 4.0 * s_rot)
        # The scene's offset corrections move the transform along the rays legitimately (a LiDAR whose
        # offset l2c did not estimate, or got wrong): that part of the jump is allowed on top, but no
        # more of it than the corrections' own 3 sigma, so that a bad patch which also inflates the
        # offsets cannot loosen its own guard.
        off_allow = np.minimum(np.abs(off), 3.0 * np.asarray(off_sig, float))
        max_m = max(config.l2l_scene_max_jump_m, 4.0 * s_tr) + float(np.hypot(*off_allow))
        out["scene_planes"] = {
            "matrix": _report.mat_list(Ts),
            "sigma": _report.sigma_summary(cs),
            "range_offset_m": [ra.range_offset_m + float(off[0]), rb.range_offset_m + float(off[1])],
            "range_offset_sigma_m": [float(v) for v in off_sig],
            "patches": len(pats),
            "patch_points": [[len(p), len(q)] for p, q in pats],
            "seconds": time.perf_counter() - t0,
        }
        if dr <= max_deg and dt <= max_m:
            out.update(matrix=_report.mat_list(Ts), sigma=_report.sigma_summary(cs), method="scene_planes")
        else:
            out["warnings"].append(
                f"l2l from the scene's planes moved {dr:.2f} deg / {dt * 100:.1f} cm from the board planes' result "
                f"(more than {max_deg:.2f} deg / {max_m * 100:.1f} cm): the board planes' result is kept; did "
                "something in the scene move between the poses?"
            )
    if not config.l2l_scene_compare:
        return out
    Ti, ci, rmse, fit = icp_scene(scenes[0], scenes[1], T, sigma_m)
    out["scene_o3d_icp"] = {
        "matrix": _report.mat_list(Ti),
        "sigma": _report.sigma_summary(ci),
        "rmse_m": rmse,
        "fitness": fit,
    }
    j = refine_planes_scene_joint(pa, pb, scenes[0], scenes[1], T0, sigma_m)
    out["scene_icp"] = {
        "matrix": _report.mat_list(j.T),
        "sigma": _report.sigma_summary(j.covariance),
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
            "matrix": _report.mat_list(Tg),
            "sigma": _report.sigma_summary(cg),
            "range_offset_m": [ra.range_offset_m + float(off[0]), rb.range_offset_m + float(off[1])],
            "range_offset_sigma_m": [float(v) for v in off_sig],
            "ground_points": [len(ga), len(gb)],
        }
    return out


def _same_link(camera: str, lidar: str) -> bool:
    from ..kinematics import sensor_parent

    try:
        return sensor_parent(camera)[0] == sensor_parent(lidar)[0]
    except KeyError:
        return True


def run(
    capture_dir: str | Path,
    board: Board,
    rig: Rig,
    pairs: list[tuple[str, str]] | None = None,
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
    config: L2CConfig = L2CConfig(),
) -> L2CResult:
    """Calibrate camera-LiDAR pairs from a lidar_camera capture.

    Parameters
    ----------
    capture_dir
        Folder with ``poses.csv`` (``image_<camera>``, ``scan_<lidar>`` columns, paths relative to it).
    board
        The board, including its backing board (the LiDAR sees the backing board).
    rig
        Cameras (intrinsics, from c2c) and a starting extrinsic for every pair.
    pairs
        ``(camera, lidar)`` pairs; default: the first camera of the index with every LiDAR in it.
    out_rig, report_dir
        Where to write the updated rig (same-link pairs become ``T_<camera>_<lidar>``; estimated range
        offsets go into the LiDAR specs) and the report (``l2c.json``, ``l2c_residuals.png``).
    """
    import cv2

    capture_dir = Path(capture_dir)
    cols = read_index(capture_dir)
    import open3d as o3d

    o3d.utility.random.seed(0)  # RANSAC plane segmentation: same input, same result
    cams = [c[6:] for c in cols if c.startswith("image_")]
    lids = [c[5:] for c in cols if c.startswith("scan_")]
    if pairs is None:
        if not cams or not lids:
            raise InputDataError(f"{capture_dir}/poses.csv needs image_<camera> and scan_<lidar> columns")
        pairs = [(cams[0], lid) for lid in lids]
    for cam, lid in pairs:
        if cam not in cams:
            raise ParameterError(
                f"--camera {cam}: poses.csv has no image_{cam} column (has: {', '.join(cams)})"
            )
        if lid not in lids:
            raise ParameterError(
                f"--lidar {lid}: poses.csv has no scan_{lid} column (has: {', '.join(lids)})"
            )
        rig.camera(cam)
        if lid not in rig.lidars:
            raise InputDataError(
                f"rig '{rig.name}' has no lidar '{lid}' (has: {', '.join(rig.lidars) or 'none'})"
            )
    n = len(cols["pose"])
    poses = [str(int(p)) if isinstance(p, float) and p.is_integer() else str(p) for p in cols["pose"]]
    warnings: list[str] = []
    obj = board.object_points()
    # Camera side: board pose per image (once per camera).
    cam_pose: dict[str, dict[int, np.ndarray]] = {}
    for cam in sorted({c for c, _ in pairs}):
        cam_pose[cam] = {}
        camera = rig.camera(cam)
        for i in track(range(n), f"l2c: board poses in the {cam} images"):
            f = capture_dir / cols[f"image_{cam}"][i]
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputDataError(f"cannot read image {f} (listed in {capture_dir}/poses.csv)")
            if (img.shape[1], img.shape[0]) != tuple(camera.resolution):
                raise InputDataError(
                    f"{f}: image is {img.shape[1]}x{img.shape[0]} but camera '{cam}' in the rig is {camera.width}x{camera.height}"
                )
            c, _ = detect_corners(img, board)
            if c is None:
                warnings.append(f"pose {poses[i]}: board not found in {f.name} ({cam})")
                continue
            cam_pose[cam][i] = board_pose(camera, obj, c)
        if not cam_pose[cam]:
            raise InputDataError(
                f"{capture_dir}: the {board.cols}x{board.rows} board was not found in any {cam} image (check board.yaml / --board-file)"
            )

    results = []
    new_rig = rig
    for cam, lid in pairs:
        spec = rig.lidars[lid]
        sigma = max(spec.range_sigma_m, 0.005)
        scans = {}
        for i in cam_pose[cam]:
            f = capture_dir / cols[f"scan_{lid}"][i]
            if not f.is_file():
                raise InputDataError(
                    f"LiDAR scan missing for pose {poses[i]}: {f} (listed in {capture_dir}/poses.csv column scan_{lid})"
                )
            d = read_pcd(f)
            scans[i] = np.stack([d["x"], d["y"], d["z"]], axis=1)
        readings = {c: float(np.median(cols[c])) for c in JOINT_COLUMNS if c in cols}
        T = initial_extrinsic(rig, cam, lid, readings)
        off = spec.range_offset_m
        sol = None
        for k in range(config.passes):
            first = k == 0
            obs = []
            skipped = []
            for i, T_cb in cam_pose[cam].items():
                # Undo the current offset estimate before selecting, so the plane test is unbiased.
                P = scans[i]
                P = P - P / np.linalg.norm(P, axis=1, keepdims=True) * off
                pts = select_board_points(
                    P,
                    T_cb,
                    T,
                    board,
                    margin_m=config.crop_m if first else -config.edge_trim_m,
                    plane_tol_m=config.crop_m if first else 4 * sigma + 0.02,
                    ransac_tol_m=2.5 * sigma,
                )
                if len(pts) < config.min_points:
                    skipped.append(poses[i])
                    continue
                pts = pts + pts / np.linalg.norm(pts, axis=1, keepdims=True) * off  # back to measured ranges
                n_c = T_cb[:3, 2]
                obs.append(PoseObs(poses[i], n_c, float(n_c @ T_cb[:3, 3]), T_cb, pts))
            check_normals(np.array([o.n_cam for o in obs]), config.max_condition, f"l2c {cam}-{lid}")
            sol = solve_planes(obs, T, sigma, config.estimate_range_offset, off)
            # The next pass selects with this solution. (Until this fix the update sat after the loop, so
            # every pass selected about the starting CAD extrinsic: a 14 cm band about a plane ~10 cm off
            # cut the board's points asymmetrically.)
            T, off = sol.T_cam_lidar, sol.range_offset_m
        if config.jackknife and len(obs) >= 4:
            sol = jackknife_covariance(obs, sol, sigma, config.estimate_range_offset)
        if skipped:
            warnings.append(
                f"l2c {cam}-{lid}: too few board points in pose(s) {', '.join(skipped)}; left out"
            )
        if config.estimate_range_offset and sol.range_offset_sigma_m > config.max_offset_sigma_m:
            # Still written (it is the best estimate), but the user should know it is barely measured.
            warnings.append(
                f"l2c {cam}-{lid}: range offset {sol.range_offset_m * 100:.1f} +- {sol.range_offset_sigma_m * 100:.1f} cm "
                "is poorly determined; add board poses nearer to and farther from this LiDAR and across its view "
                "(docs/calibration.md, capture guidance), or pass --no-range-offset if its spec has none"
            )
        name = f"T_{cam}_{lid}"
        tr = Transform(
            name, sol.T_cam_lidar, covariance=sol.covariance, rms=sol.rms_m, rms_unit="m", source="l2c"
        )
        res = L2CPairResult(
            cam,
            lid,
            tr,
            sol.range_offset_m,
            sol.range_offset_sigma_m,
            tuple(o.pose for o in obs),
            tuple(skipped),
            tuple(float(v) for v in sol.per_pose_rms_m),
            tuple(len(o.points_lidar) for o in obs),
        )
        scene = {}
        if config.l2l_scene:
            idx = np.unique(np.round(np.linspace(0, len(obs) - 1, min(config.l2l_scene_poses, len(obs)))))
            by_pose = {poses[i]: i for i in cam_pose[cam]}
            for o in (obs[int(k)] for k in idx):
                P = scans[by_pose[o.pose]]
                P = P - P / np.linalg.norm(P, axis=1, keepdims=True) * sol.range_offset_m
                scene[o.pose] = scene_points(P, o.T_cam_board, sol.T_cam_lidar, board)
        results.append((res, sol, obs, scene))
        if _same_link(cam, lid):
            new_rig = new_rig.with_transform(tr)
            if config.estimate_range_offset:
                new_rig = replace(
                    new_rig,
                    lidars={
                        **new_rig.lidars,
                        lid: replace(new_rig.lidars[lid], range_offset_m=sol.range_offset_m),
                    },
                )
    # LiDAR-to-LiDAR from the same board planes (the poses both LiDARs saw), closed form.
    l2l_planes = {}
    for (ra, _, oa, sa), (rb, _, ob, sb) in ((x, y) for k, x in enumerate(results) for y in results[k + 1 :]):
        if ra.camera != rb.camera or ra.lidar == rb.lidar:
            continue
        sig = max(rig.lidars[ra.lidar].range_sigma_m, rig.lidars[rb.lidar].range_sigma_m, 0.005)
        common = sorted(set(sa) & set(sb))
        scenes = (
            (np.concatenate([sa[p] for p in common]), np.concatenate([sb[p] for p in common]))
            if common
            else None
        )
        ll = board_plane_l2l(oa, ob, ra, rb, sig, scenes, config)
        warnings += ll.get("warnings", [])
        l2l_planes[f"T_{rb.lidar}_{ra.lidar}"] = ll
    # A LiDAR calibrated only across links still gets its range offset.
    for res, *_ in results:
        if config.estimate_range_offset and not any(
            r.lidar == res.lidar and _same_link(r.camera, r.lidar) for r, *_ in results
        ):
            new_rig = replace(
                new_rig,
                lidars={
                    **new_rig.lidars,
                    res.lidar: replace(new_rig.lidars[res.lidar], range_offset_m=res.range_offset_m),
                },
            )
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(new_rig, out_rig) if out_rig is not None else None
    out = L2CResult(tuple(r for r, *_ in results), tuple(warnings), new_rig, rig_path, None, l2l_planes)
    if report_dir is not None:
        rd = Path(report_dir)
        rd.mkdir(parents=True, exist_ok=True)
        data = out.summary()
        data["per_pose"] = [
            {
                "pair": r.transform.name,
                "poses": list(r.poses_used),
                "rms_m": list(r.per_pose_rms_m),
                "points": list(r.points_per_pose),
            }
            for r, *_ in results
        ]
        _report.plot_hist(
            rd / "l2c_residuals.png",
            {r.transform.name: s.residuals_m for r, s, *_ in results},
            "range residual (m)",
            "L2C residuals",
        )
        labels = sorted({p for r, *_ in results for p in r.poses_used}, key=lambda s: (len(s), s))
        series = {
            r.transform.name: np.array(
                [dict(zip(r.poses_used, r.per_pose_rms_m, strict=True)).get(p, np.nan) for p in labels]
            )
            for r, *_ in results
        }
        _report.plot_bars(
            rd / "l2c_poses.png", labels, series, "RMS range residual (m)", "L2C per-pose residual"
        )
        out = replace(out, report_path=_report.write_json(rd / "l2c.json", data))
    return out
