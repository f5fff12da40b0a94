"""Two-step bundle adjustment (paper section VII): poses with a few thousand points, then every point alone.

The package, one module per idea: :mod:`.config` (:class:`BAConfig`, :class:`PointRefineConfig`), :mod:`.gauge` (pose priors from the
joint sensors and the gauge they fix), :mod:`.residuals` (the stereo pair's normalised reprojection
residuals and the robust loss), :mod:`.poses` (step one), :mod:`.backends` (step one through gtsam or
pycolmap), :mod:`.points` (step two: triangulation and point refinement). This module holds the two
drivers, :func:`two_step` and :func:`full_ba`, and the names callers use as ``ba.NAME``.
"""

from __future__ import annotations

import time

import numpy as np

from ...camera import Camera
from ..types import BAProblem, BAResult
from .config import BACKENDS, LOSSES, BAConfig, PointRefineConfig
from .gauge import apply_delta, pose_delta, pose_prior_covariance, prior_terms, settle_gauge
from .points import refine_points, resolve_workers, triangulate
from .poses import bundle_adjust_poses, check_problem, sample_pose_points, subproblem
from .residuals import camera_from_vehicle

# The camera model's own methods, kept callable as ``ba.project_jacobian(cam, p_cam)`` and
# ``ba.undistort_fast(cam, uv)`` as before they moved to :class:`Camera`.
project_jacobian = Camera.project_jacobian
undistort_fast = Camera.undistort_fast

__all__ = [
    "BACKENDS",
    "LOSSES",
    "BAConfig",
    "PointRefineConfig",
    "apply_delta",
    "bundle_adjust_poses",
    "camera_from_vehicle",
    "full_ba",
    "pose_delta",
    "pose_prior_covariance",
    "prior_terms",
    "project_jacobian",
    "refine_points",
    "resolve_workers",
    "sample_pose_points",
    "settle_gauge",
    "triangulate",
    "two_step",
    "undistort_fast",
]


def two_step(
    problem: BAProblem, config: BAConfig = BAConfig(), pose_points: np.ndarray | None = None
) -> BAResult:
    """The paper's two-step BA: step one on a few thousand points, then every point alone.

    Parameters
    ----------
    problem : BAProblem
        All points and observations.
    config : BAConfig
    pose_points : array of int, optional
        Points to use in step one (e.g. the tracker's FAST features); sampled by
        :func:`sample_pose_points` to ``config.pose_points`` when omitted.

    Returns
    -------
    BAResult
        ``rms_px`` keys ``initial``, ``poses`` (step one, on its points) and ``points`` (step two, all points);
        ``seconds`` keys ``poses``, ``triangulate``, ``points``.
    """
    r1, X0, t_tri = _step_one_and_triangulate(problem, config, pose_points)
    t1 = time.perf_counter()
    X, cov, rms, inlier = refine_points(
        problem.left,
        problem.right,
        r1.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        X0,
        config.point_refine(),
    )
    t2 = time.perf_counter()
    return BAResult(
        r1.T_vehicle_left,
        X,
        cov,
        inlier,
        {"initial": r1.rms_px["initial"], "poses": r1.rms_px["poses"], "points": rms},
        {
            "poses": r1.seconds["poses"],
            "triangulate": t_tri,
            "points": t2 - t1,
            "total": r1.seconds["poses"] + t_tri + t2 - t1,
        },
        r1.backend,
    )


def full_ba(
    problem: BAProblem, config: BAConfig = BAConfig(), pose_points: np.ndarray | None = None
) -> BAResult:
    """Joint BA of all poses and ALL points (Table I's "full BA" baseline).

    Started as well as we can: step one on the sampled points (as in :func:`two_step`) gives consistent
    poses, every point is triangulated from them, then Levenberg-Marquardt runs over all poses and all points
    together (points from the raw joint readings are often behind a camera: consecutive frames' readings
    disagree by ~3 degrees over a baseline of centimetres). The covariances and the final inlier mask come
    from one point-only pass at the solution, so they are comparable with :func:`two_step`'s.

    Returns
    -------
    BAResult
        ``seconds`` keys ``warm_start`` (step one and triangulation), ``joint`` and ``covariance``.
    """
    t0 = time.perf_counter()
    r1, X0, _ = _step_one_and_triangulate(problem, config, pose_points)
    t1 = time.perf_counter()
    # the joint problem keeps the priors on the joint readings, not on the warm start
    warm = BAProblem(
        problem.left,
        problem.right,
        problem.T_right_left,
        problem.T_vehicle_left_init,
        problem.pose_prior_cov,
        X0,
        problem.obs,
    )
    r = bundle_adjust_poses(warm, config, T_start=r1.T_vehicle_left)
    t2 = time.perf_counter()
    # iterations 0: one gated pass at the joint solution, for the covariances and the inlier mask
    X, cov, rms, inlier = refine_points(
        problem.left,
        problem.right,
        r.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        r.points,
        config.point_refine(iterations=0),
    )
    t3 = time.perf_counter()
    return BAResult(
        r.T_vehicle_left,
        X,
        cov,
        inlier,
        {"initial": r1.rms_px["initial"], "poses": r.rms_px["poses"], "points": rms},
        {"warm_start": t1 - t0, "joint": t2 - t1, "covariance": t3 - t2, "total": t3 - t0},
        r.backend,
    )


def _step_one_and_triangulate(problem: BAProblem, config: BAConfig, pose_points: np.ndarray | None):
    """Step one on ``pose_points`` (sampled when None), then every point triangulated from its poses:
    step one's result, the points ``(P, 3)`` and the triangulation's seconds."""
    check_problem(problem)
    F = len(problem.T_vehicle_left_init)
    if pose_points is None:
        pose_points = sample_pose_points(problem.obs, config.pose_points, F, config.min_views, config.seed)
    sub, _ = subproblem(problem, np.asarray(pose_points))
    r1 = bundle_adjust_poses(sub, config)
    t0 = time.perf_counter()
    X0, _ = triangulate(
        problem.left,
        problem.right,
        r1.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        len(problem.points_init),
        config.chunk_observations,
        config.workers,
    )
    return r1, X0, time.perf_counter() - t0
