"""The bundle adjustment's glue: the pose step's tracks as a problem over the used frames, the two
modes (``two-step``: ``ba.two_step`` for the poses, then every dense point alone; ``full``:
``ba.full_ba`` of poses and all points), and the sweep placed on every frame's joint readings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import invert
from . import ba
from .config import SurveyConfig
from .inputs import SurveyInputs
from .poses import align_chain, interpolate_poses
from .tracker import Tracks
from .types import BAProblem, Observations


@dataclass(frozen=True)
class SparseStart:
    """Where the bundle adjustment starts: the pose step's tracks triangulated on the tracked chain."""

    problem: BAProblem
    """Every frame of the sweep, at its readings' pose with their covariance; the tracks' points."""
    used: np.ndarray
    """The frames with observations (sorted)."""
    T_aligned: np.ndarray
    """(F, 4, 4) the tracked chain moved onto the readings (``poses.align_chain``), the readings' poses
    elsewhere: where the points were triangulated."""
    pose_points: np.ndarray
    """Points triangulated and seen at least three times: those ``ba.two_step`` may choose from."""
    timestamps_s: np.ndarray
    """(F,) the frames' times (``place_sweep`` interpolates in time)."""


@dataclass(frozen=True)
class AdjustedPoses:
    """The bundle adjustment's poses, placed on every frame's readings."""

    T_vehicle_left: np.ndarray
    """(F, 4, 4) every frame's left-camera pose: refined where used, interpolated between."""
    rms_px: dict
    """Reprojection RMS of the BA's steps (``ba.BAResult.rms_px``)."""
    backend: str
    """The solver that ran (``ba.BAResult.backend``)."""


@dataclass(frozen=True)
class DensePoints:
    """The dense points after the bundle adjustment."""

    points: np.ndarray
    """(P, 3) vehicle frame, NaN where not triangulated."""
    cov: np.ndarray
    """(P, 3, 3) their covariance, m2."""
    inlier: np.ndarray
    """(M,) which of the dense observations the robust gate kept."""
    rms_px: float | None
    """Reprojection RMS of the dense observations."""


def ba_config(config: SurveyConfig) -> ba.BAConfig:
    """The bundle adjustment's options for the survey."""
    # Three robust (IRLS) iterations before the gate, not the library's five: from the readings' poses
    # (21-34 px rms) three already settle which observations are inliers. Measured on the four
    # standard scenes and the robust site: the same errors to 0.003 cm, BA 0.31 -> 0.25 s.
    return ba.BAConfig(backend=config.ba_backend, seed=config.seed, robust_iterations=3)


def sparse_start(inputs: SurveyInputs, tracks: Tracks, obs: Observations, used: np.ndarray) -> SparseStart:
    """The pose step's tracks (``obs``: those on the ``used`` frames) as the start of the BA.

    Points start from the tracking poses, moved rigidly onto the joint readings' poses on average
    (the readings fix the absolute placement; the tracked chain the relative one); a point that does
    not triangulate starts at its prior intersection.
    """
    rig = inputs.rig
    L, R, T_rl = rig.camera("left"), rig.camera("right"), rig.T("T_right_left")
    n = len(tracks.points_prior)
    T_al = align_chain(tracks.T_track, inputs.T_vehicle_left, used)
    X0, valid = ba.triangulate(L, R, T_al, T_rl, obs, n)
    counts = np.bincount(obs.point, minlength=n)
    X0[~valid] = tracks.points_prior[~valid]
    problem = BAProblem(L, R, T_rl, inputs.T_vehicle_left, inputs.pose_cov, X0, obs)
    return SparseStart(problem, used, T_al, np.flatnonzero(valid & (counts >= 3)), inputs.sweep.timestamps_s)


def adjust_poses(start: SparseStart, config: SurveyConfig) -> AdjustedPoses:
    """Step one of ``two-step``: every used frame's pose with the pose step's tracks, then placed."""
    bacfg = ba_config(config)
    sel = start.pose_points
    res = ba.two_step(
        on_used_frames(start.problem, start.used),
        bacfg,
        pose_points=sel if sel.size <= bacfg.pose_points else None,
    )
    T, _ = _placed(start, res.T_vehicle_left, np.zeros((0, 3)))
    return AdjustedPoses(T, dict(res.rms_px), res.backend)


def refine_dense(start: SparseStart, T: np.ndarray, dense: Tracks) -> DensePoints:
    """Step two of ``two-step``: each dense point triangulated and refined alone with the poses ``T``."""
    p = start.problem
    Xd0, dvalid = ba.triangulate(p.left, p.right, T, p.T_right_left, dense.obs, len(dense.points_prior))
    Xd0[~dvalid] = np.nan
    Xd, covd, rms_d, inl_d = ba.refine_points(p.left, p.right, T, p.T_right_left, dense.obs, Xd0)
    return DensePoints(Xd, covd, inl_d, rms_d)


def adjust_all(start: SparseStart, dense: Tracks, config: SurveyConfig) -> tuple[AdjustedPoses, DensePoints]:
    """``full``: the poses and every point, sparse and dense, in one bundle adjustment, then placed.

    The dense points start triangulated with ``start.T_aligned`` (where the dense pass predicted them)."""
    p = start.problem
    obs, dobs = p.obs, dense.obs
    off = len(p.points_init)
    allobs = Observations.concat([obs, dobs], [0, off])
    Xd0, dvalid = ba.triangulate(
        p.left, p.right, start.T_aligned, p.T_right_left, dobs, len(dense.points_prior)
    )
    Xd0[~dvalid] = np.nan
    full = BAProblem(
        p.left,
        p.right,
        p.T_right_left,
        p.T_vehicle_left_init,
        p.pose_prior_cov,
        np.r_[p.points_init, Xd0],
        allobs,
    )
    res = ba.full_ba(on_used_frames(full, start.used), ba_config(config))
    T, Xd = _placed(start, res.T_vehicle_left, res.points[off:])
    # The placement is a rigid motion: the points' covariances turn with it.
    G = (T[start.used[0]] @ invert(res.T_vehicle_left[0]))[:3, :3]
    covd = G @ res.point_cov[off:] @ G.T
    poses = AdjustedPoses(T, dict(res.rms_px), res.backend)
    return poses, DensePoints(Xd, covd, res.inlier[len(obs) :], res.rms_px.get("points"))


def select_dense_points(
    dense: DensePoints, obs: Observations, inputs: SurveyInputs
) -> tuple[np.ndarray, np.ndarray]:
    """The dense points worth keeping: inlier observations (of ``obs``) in ``config.min_views``
    images, a vertical 1-sigma within ``config.max_point_sigma_m``, inside the ROI, and within
    ``config.prior_gate_m`` of the prior.

    Returns
    -------
    points (N, 3) and their vertical 1-sigma (N,).
    """
    config, roi = inputs.config, inputs.roi
    Xd = dense.points
    views = np.bincount(obs.point[dense.inlier], minlength=len(Xd))
    sz = np.sqrt(np.abs(dense.cov[:, 2, 2]))
    keep = (
        np.all(np.isfinite(Xd), axis=1)
        & (views >= config.min_views)
        & np.isfinite(sz)
        & (sz <= config.max_point_sigma_m)
    )
    keep &= (Xd[:, 0] >= roi[0]) & (Xd[:, 0] <= roi[1]) & (Xd[:, 1] >= roi[2]) & (Xd[:, 1] <= roi[3])
    # Gross outliers against the prior (a mismatch that survived every check) cannot be right.
    dz_prior = Xd[:, 2] - inputs.surface.height(Xd[:, 0], Xd[:, 1])
    keep &= np.abs(dz_prior) < config.prior_gate_m
    return Xd[keep], sz[keep]


def _placed(start: SparseStart, T_used: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``place_sweep`` of the BA's poses of the used frames and points ``X``."""
    p = start.problem
    T = all_frames(T_used, start.used, p.T_vehicle_left_init)
    return place_sweep(T, X, start.used, p.T_vehicle_left_init, p.pose_prior_cov, start.timestamps_s)


def on_used_frames(problem: BAProblem, used: np.ndarray) -> BAProblem:
    """The BA problem over the used frames only (frame ``used[i]`` becomes frame ``i``).

    The others have no observation, only their readings' prior, which holds them where they are:
    their poses come out as they went in, and the step's cost does not, since the reduced camera
    system is 6F x 6F over every frame of the sweep (140 where 13 are used)."""
    idx = np.full(len(problem.T_vehicle_left_init), -1, np.int64)
    idx[used] = np.arange(len(used))
    o = problem.obs
    if (idx[o.frame] < 0).any():
        raise ValueError(
            "observations on frames outside the used ones (a bug: they would map to another frame)"
        )
    return BAProblem(
        problem.left,
        problem.right,
        problem.T_right_left,
        problem.T_vehicle_left_init[used],
        problem.pose_prior_cov[used],
        problem.points_init,
        Observations(o.point, idx[o.frame], o.camera, o.uv_px, o.sigma_px),
    )


def all_frames(T_used: np.ndarray, used: np.ndarray, T_kin: np.ndarray) -> np.ndarray:
    """Poses of every frame: the used ones' refined, the others' still at their readings (``place_sweep``
    interpolates those)."""
    T = T_kin.copy()
    T[used] = T_used
    return T


def place_sweep(
    T: np.ndarray, X: np.ndarray, used: np.ndarray, T_kin: np.ndarray, cov: np.ndarray, t_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sweep moved rigidly to where every frame's joint readings put it, the unused frames included.

    The bundle adjustment sees only the frames used (a third of the sweep): the others keep their
    readings' poses, and its gauge step (``ba.settle_gauge``) lets those pull the whole sweep back
    towards the readings of the used frames alone. But every frame's reading says where the sweep
    is (2 deg each, so 140 of them fix the yaw to 0.17 deg, the used 13 to 0.55): with the unused
    frames' poses interpolated from the refined ones, their readings count too.
    """
    return ba.settle_gauge(interpolate_poses(T, used, t_s), X, T_kin, cov)
