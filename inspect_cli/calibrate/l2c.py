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

from ..errors import InputDataError, ParameterError
from ..geometry import invert, pose_error
from ..io.pcd import read_pcd
from ..io.tables import JOINT_COLUMNS, read_table
from ..progress import track
from ..rig import Rig, Transform, save_rig
from . import _report
from .board import Board, board_pose, detect_corners
from .board_fit import PoseObs, check_normals, jackknife_covariance, solve_planes
from .board_points import scene_points, select_board_points
from .l2l import ground_points, icp_scene, refine_planes_scene_joint
from .l2l_config import L2LConfig
from .patches import scene_plane_points
from .planes import Patch, fit_plane_ranges, refine_planes_joint, solve_plane_pairs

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
