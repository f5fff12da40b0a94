"""L2C: LiDAR-to-camera extrinsic from board poses seen at the same instant by a camera and a LiDAR.

Per pose: the board's pose in the camera from PnP on its corners (:func:`~inspect_cli.calibrate.board.board_pose`)
gives the board plane and the backing board's outline in the camera frame. The board's points in the
LiDAR scan are found automatically (:func:`~inspect_cli.calibrate.board_points.select_board_points`): the
points near where the board must be (from the current extrinsic estimate), a RANSAC plane (open3d
``segment_plane``) among them, and its inliers inside the backing board's outline. The extrinsic minimises
the range residuals of those LiDAR points against the camera's board planes (how far along its ray each
point is from where the ray meets the plane: the LiDAR's noise is along its rays; robust soft-L1 loss),
optionally with the LiDAR's range offset (:func:`~inspect_cli.calibrate.board_fit.solve_planes`). Points
are re-selected with the solved extrinsic and the problem solved again. The range offset kept is the MAP
estimate under a prior at the rig's value (:mod:`~inspect_cli.calibrate.range_offset`, :func:`offset_decision`),
the extrinsic refitted at it.

From the poses two LiDARs both saw, the LiDAR-to-LiDAR transform from the board planes and the scene
(:mod:`~inspect_cli.calibrate.board_planes`), for the report.

:func:`run` is :func:`fit_pairs` (every camera-LiDAR pair solved) then :func:`result_from_fits` (the
LiDAR-to-LiDAR transforms, the updated rig, the report).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..geometry import pose_error
from ..io.tables import JOINT_COLUMNS
from ..rig import Rig, Transform, save_rig
from . import _report
from .board import Board
from .board_fit import (
    L2CSolution,
    PoseObs,
    check_normals,
    jackknife_covariance,
    solve_at_offset,
    solve_planes,
)
from .board_planes import LidarBoards, board_plane_l2l
from .board_points import scene_points, select_board_points
from .lidar_camera import LidarCameraCapture, board_poses, initial_extrinsic, read_capture, read_scans
from .range_offset import DEFAULT_PRIOR_SIGMA_M, OffsetPrior, map_offset, prior_sigma_m, why
from .repeatable import open3d_repeatable

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class L2CConfig:
    estimate_range_offset: bool = True
    """Estimate the LiDAR's constant range offset jointly with the extrinsic, and keep its MAP estimate
    under the prior below (:mod:`~inspect_cli.calibrate.range_offset`); off: the rig's value is kept."""
    range_offset_prior_sigma_m: float = DEFAULT_PRIOR_SIGMA_M
    """1-sigma of every LiDAR's range offset about the rig's ``range_offset_m`` (its spec: datasheet
    range accuracy). A capture whose 1-sigma on the offset is well below it keeps its estimate; one well
    above it keeps about the rig's value."""
    range_offset_prior_sigma_by_lidar_m: tuple[tuple[str, float], ...] = ()
    """``(lidar, sigma_m)`` pairs overriding ``range_offset_prior_sigma_m`` per LiDAR."""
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
    """Warn when the capture's 1-sigma on the range offset is above this (tiny simulated capture: 1-5 cm)."""
    jackknife: bool = True
    """Covariance from leave-one-pose-out re-solves (the larger of it and the sandwich estimate per axis):
    on simulated captures the sandwich alone was 2-3x optimistic in translation."""
    l2l_scene: bool = True
    """Refine the LiDAR-to-LiDAR transform from the board planes with the static scene both LiDARs see
    besides the boards (:func:`~inspect_cli.calibrate.board_planes.board_plane_l2l`, key ``scene_planes``): its planar patches (ground, walls,
    box faces) as more planes of the same range-residual problem, both range offsets estimated. On the
    simulated site with a wall, a container and a box it was better than the board planes alone on both
    seeds and every scene subset (docs/calibration.md, l2l); on flat ground alone it fixes tilt, height
    and the offsets but not yaw."""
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
    offset_decision: dict | None = None
    """The fits with and without the range offset and which offset was kept, why
    (:func:`offset_decision`); None when the offset was not estimated."""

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
            "range_offset_fits": self.offset_decision,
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
    from the board planes both LiDARs saw, refined with the scene's planar patches (:func:`~inspect_cli.calibrate.board_planes.board_plane_l2l`),
    and through the camera. Report only: the rig's transforms come from l2l / s2v on the boom sweep."""

    def offset_sigmas_m(self) -> tuple[tuple[str, float], ...]:
        """``(lidar, 1-sigma)`` of every range offset this result's rig carries from l2c (the same-link
        pair's, as the rig), for the next step's prior; LiDARs whose offset was not estimated left out."""
        out: dict[str, float] = {}
        for p in sorted(self.pairs, key=lambda p: _same_link(self.rig, p.camera, p.lidar)):
            if p.offset_decision is not None:
                out[p.lidar] = p.range_offset_sigma_m
        return tuple(out.items())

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


@dataclass(frozen=True)
class PairFit:
    """One camera-LiDAR pair as :func:`fit_pairs` solved it, with what board-plane L2L needs."""

    result: L2CPairResult
    solution: L2CSolution
    obs: tuple[PoseObs, ...] = field(repr=False)
    """The poses used, with the LiDAR's board points (measured ranges)."""
    scene: dict[str, np.ndarray] = field(repr=False)
    """Pose -> the scan's points besides the board ``(N, 3)``, the solved range offset removed
    (``l2l_scene_poses`` evenly spread poses; empty without ``l2l_scene``)."""

    def lidar_boards(self) -> LidarBoards:
        """This pair's side of board-plane L2L."""
        r = self.result
        return LidarBoards(self.obs, r.transform.matrix, r.range_offset_m, r.range_offset_sigma_m)


def _same_link(rig: Rig, camera: str, lidar: str) -> bool:
    """Whether the rig puts both sensors on one link: only then is the pair's transform fixed (a boom camera
    to a cabin LiDAR holds at the capture's boom angle only). A sensor on no link is not taken as the same."""
    a, b = rig.links.get(camera), rig.links.get(lidar)
    return a is not None and a == b


def fit_pair(
    capture: LidarCameraCapture,
    cam: str,
    lid: str,
    T_cam_board: dict[int, np.ndarray],
    config: L2CConfig,
    warnings: list[str],
) -> PairFit:
    """One camera-LiDAR pair: select-then-solve passes from the rig's extrinsic, the covariance, the scene.

    ``T_cam_board``: row -> the board's pose in the camera (:func:`board_poses`).
    """
    rig, poses, board = capture.rig, capture.poses, capture.board
    spec = rig.lidars[lid]
    sigma = max(spec.range_sigma_m, 0.005)
    scans = read_scans(capture, lid, T_cam_board)
    readings = {c: float(np.median(capture.columns[c])) for c in JOINT_COLUMNS if c in capture.columns}
    T = initial_extrinsic(rig, cam, lid, readings)
    off = spec.range_offset_m
    sol = None
    for k in range(config.passes):
        first = k == 0
        obs = []
        skipped = []
        for i, T_cb in T_cam_board.items():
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
        warnings.append(f"l2c {cam}-{lid}: too few board points in pose(s) {', '.join(skipped)}; left out")
    decision = None
    if config.estimate_range_offset:
        prior = OffsetPrior(
            spec.range_offset_m,
            prior_sigma_m(lid, config.range_offset_prior_sigma_m, config.range_offset_prior_sigma_by_lidar_m),
        )
        free = sol
        sol, decision = offset_decision(obs, free, sigma, prior)
        d = decision["with_vs_without"]
        text = (
            f"l2c {cam}-{lid}: {decision['why']}; RMS with / without the offset "
            f"{100 * free.rms_m:.3f} / {100 * decision['without_offset']['rms_m']:.3f} cm, their extrinsics "
            f"{d['rotation_deg']:.3f} deg / {100 * d['translation_m']:.2f} cm apart"
        )
        if free.range_offset_sigma_m > config.max_offset_sigma_m:
            warnings.append(
                f"{text}. The range offset is poorly determined by this capture: for a measured one add board "
                "poses nearer to and farther from this LiDAR and across its view (docs/calibration.md, capture guidance)"
            )
        else:
            log.info(text)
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
        decision,
    )
    scene = {}
    if config.l2l_scene:
        idx = np.unique(np.round(np.linspace(0, len(obs) - 1, min(config.l2l_scene_poses, len(obs)))))
        by_pose = {poses[i]: i for i in T_cam_board}
        for o in (obs[int(k)] for k in idx):
            P = scans[by_pose[o.pose]]
            P = P - P / np.linalg.norm(P, axis=1, keepdims=True) * sol.range_offset_m
            scene[o.pose] = scene_points(P, o.T_cam_board, sol.T_cam_lidar, board)
    return PairFit(res, sol, tuple(obs), scene)


def offset_decision(
    obs: list[PoseObs], free: L2CSolution, sigma_m: float, prior: OffsetPrior
) -> tuple[L2CSolution, dict]:
    """The solution kept from ``free`` (range offset estimated) under the spec's ``prior``, and the report
    of both fits: with the offset (``free``) and without it (held at the spec's value), the MAP offset
    kept (:func:`~inspect_cli.calibrate.range_offset.map_offset`) with the extrinsic refitted at it."""
    without = solve_planes(obs, free.T_cam_lidar, sigma_m, False, prior.offset_m)
    kept_off = map_offset(free.range_offset_m, free.range_offset_sigma_m, prior)
    kept = solve_at_offset(obs, free, sigma_m, kept_off.offset_m, kept_off.sigma_m)

    def apart(a: L2CSolution, b: L2CSolution) -> dict:
        dr, dt = pose_error(a.T_cam_lidar, b.T_cam_lidar)
        return {"rotation_deg": float(dr), "translation_m": float(dt)}

    report = {
        "rule": "map",
        "prior": {"offset_m": prior.offset_m, "sigma_m": prior.sigma_m},
        "with_offset": {
            "offset_m": free.range_offset_m,
            "sigma_m": free.range_offset_sigma_m,
            "rms_m": free.rms_m,
        },
        "without_offset": {"offset_m": prior.offset_m, "rms_m": without.rms_m},
        "with_vs_without": apart(free, without),
        "kept": {
            "offset_m": kept_off.offset_m,
            "sigma_m": kept_off.sigma_m,
            "weight": kept_off.weight,
            "rms_m": kept.rms_m,
        },
        "kept_vs_without": apart(kept, without),
        "why": why(kept_off, free.range_offset_m, free.range_offset_sigma_m, prior),
    }
    return kept, report


def fit_pairs(
    capture_dir: str | Path,
    board: Board,
    rig: Rig,
    pairs: list[tuple[str, str]] | None = None,
    config: L2CConfig = L2CConfig(),
) -> tuple[list[PairFit], list[str]]:
    """Every camera-LiDAR pair of a lidar_camera capture solved (see :func:`run`), and the warnings so far."""
    capture = read_capture(capture_dir, board, rig, pairs)
    warnings: list[str] = []
    cam_pose = board_poses(capture, warnings)
    with open3d_repeatable():  # RANSAC plane segmentation: same input, same result
        fits = [fit_pair(capture, cam, lid, cam_pose[cam], config, warnings) for cam, lid in capture.pairs]
    return fits, warnings


def lidar_pair_inputs(
    fa: PairFit, fb: PairFit, rig: Rig
) -> tuple[LidarBoards, LidarBoards, float, tuple[np.ndarray, np.ndarray] | None]:
    """Board-plane L2L's inputs for two LiDARs calibrated against the same camera: both sides, the range
    noise (the noisier LiDAR's, at least 5 mm) and the scene both saw (the poses whose scene both kept)."""
    sa, sb = fa.scene, fb.scene
    sig = max(rig.lidars[fa.result.lidar].range_sigma_m, rig.lidars[fb.result.lidar].range_sigma_m, 0.005)
    common = sorted(set(sa) & set(sb))
    scenes = (
        (np.concatenate([sa[p] for p in common]), np.concatenate([sb[p] for p in common])) if common else None
    )
    return fa.lidar_boards(), fb.lidar_boards(), sig, scenes


def lidar_to_lidar(fits: list[PairFit], rig: Rig, config: L2CConfig, warnings: list[str]) -> dict:
    """``T_<lidar b>_<lidar a>`` -> board-plane L2L's report entry, for every two LiDARs calibrated
    against the same camera (from the poses both saw)."""
    out = {}
    for fa, fb in ((x, y) for k, x in enumerate(fits) for y in fits[k + 1 :]):
        ra, rb = fa.result, fb.result
        if ra.camera != rb.camera or ra.lidar == rb.lidar:
            continue
        a, b, sig, scenes = lidar_pair_inputs(fa, fb, rig)
        ll = board_plane_l2l(
            a,
            b,
            sig,
            scenes,
            max_jump_deg=config.l2l_scene_max_jump_deg,
            max_jump_m=config.l2l_scene_max_jump_m,
        )
        warnings += ll.get("warnings", [])
        out[f"T_{rb.lidar}_{ra.lidar}"] = ll
    return out


def _updated_rig(rig: Rig, fits: list[PairFit], config: L2CConfig) -> Rig:
    """Same-link pairs' transforms and every LiDAR's estimated range offset written into the rig."""
    new_rig = rig
    for f in fits:
        res, sol = f.result, f.solution
        if _same_link(rig, res.camera, res.lidar):
            new_rig = new_rig.with_transform(res.transform)
            if config.estimate_range_offset:
                new_rig = replace(
                    new_rig,
                    lidars={
                        **new_rig.lidars,
                        res.lidar: replace(new_rig.lidars[res.lidar], range_offset_m=sol.range_offset_m),
                    },
                )
    # A LiDAR calibrated only across links still gets its range offset.
    results = [f.result for f in fits]
    for res in results:
        if config.estimate_range_offset and not any(
            r.lidar == res.lidar and _same_link(rig, r.camera, r.lidar) for r in results
        ):
            new_rig = replace(
                new_rig,
                lidars={
                    **new_rig.lidars,
                    res.lidar: replace(new_rig.lidars[res.lidar], range_offset_m=res.range_offset_m),
                },
            )
    return new_rig


def _write_report(out: L2CResult, fits: list[PairFit], rd: Path) -> L2CResult:
    """``l2c.json``, ``l2c_residuals.png`` and ``l2c_poses.png`` in ``rd``; the result with its report path."""
    rd.mkdir(parents=True, exist_ok=True)
    data = out.summary()
    data["per_pose"] = [
        {
            "pair": f.result.transform.name,
            "poses": list(f.result.poses_used),
            "rms_m": list(f.result.per_pose_rms_m),
            "points": list(f.result.points_per_pose),
        }
        for f in fits
    ]
    _report.plot_hist(
        rd / "l2c_residuals.png",
        {f.result.transform.name: f.solution.residuals_m for f in fits},
        "range residual (m)",
        "L2C residuals",
    )
    labels = sorted({p for f in fits for p in f.result.poses_used}, key=lambda s: (len(s), s))
    series = {
        f.result.transform.name: np.array(
            [
                dict(zip(f.result.poses_used, f.result.per_pose_rms_m, strict=True)).get(p, np.nan)
                for p in labels
            ]
        )
        for f in fits
    }
    _report.plot_bars(rd / "l2c_poses.png", labels, series, "RMS range residual (m)", "L2C per-pose residual")
    return replace(out, report_path=_report.write_json(rd / "l2c.json", data))


def result_from_fits(
    fits: list[PairFit],
    warnings: list[str],
    rig: Rig,
    config: L2CConfig = L2CConfig(),
    out_rig: str | Path | None = None,
    report_dir: str | Path | None = None,
) -> L2CResult:
    """The LiDAR-to-LiDAR transforms from the solved pairs, the updated rig (written to ``out_rig``) and
    the report (in ``report_dir``); ``rig`` is the one the pairs were solved from."""
    warnings = list(warnings)
    l2l_planes = lidar_to_lidar(fits, rig, config, warnings)
    new_rig = _updated_rig(rig, fits, config)
    for w in warnings:
        log.warning(w)
    rig_path = save_rig(new_rig, out_rig) if out_rig is not None else None
    out = L2CResult(tuple(f.result for f in fits), tuple(warnings), new_rig, rig_path, None, l2l_planes)
    if report_dir is not None:
        out = _write_report(out, fits, Path(report_dir))
    return out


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
    rig.needs("l2c", cameras=1, lidars=1)  # the pairs' names are checked against poses.csv and the rig
    fits, warnings = fit_pairs(capture_dir, board, rig, pairs, config)
    with open3d_repeatable():  # the scene-plane refinement of the LiDAR-to-LiDAR transforms
        return result_from_fits(fits, warnings, rig, config, out_rig, report_dir)
