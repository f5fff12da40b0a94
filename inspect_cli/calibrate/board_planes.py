"""Board-plane L2L: the transform between two LiDARs from the boards both saw in the lidar_camera capture,
refined with the planar patches of the static scene they both see, and through the camera.

No camera enters the board-plane solution: closed form on the fitted board planes first
(:func:`~inspect_cli.calibrate.planes.solve_plane_pairs`), then the joint range-residual refinement of the
transform and one plane per board (:func:`refine_board_planes`). The scene's planar patches (ground,
walls, box faces: :func:`~inspect_cli.calibrate.patches.scene_plane_points`) then join the boards as more
planes of the same problem, both range offsets estimated (:func:`refine_with_scene`). Report only: the
rig's LiDAR-to-LiDAR transforms come from l2l / s2v on the boom sweep.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry import invert, pose_error
from . import _report
from .board_fit import PoseObs
from .l2l_config import L2LConfig
from .patches import scene_plane_points
from .planes import Patch, fit_plane_ranges, refine_planes_joint, solve_plane_pairs


@dataclass(frozen=True)
class LidarBoards:
    """One LiDAR's side of board-plane L2L: its board points and what l2c found for it."""

    obs: tuple[PoseObs, ...] = field(repr=False)
    """The poses l2c used, with the LiDAR's board points (measured ranges)."""
    T_cam_lidar: np.ndarray
    """l2c's extrinsic (the camera is the same for both LiDARs)."""
    range_offset_m: float
    """l2c's range offset, removed from the board points before the planes are fitted."""
    range_offset_sigma_m: float
    """Its 1-sigma (0 when not estimated)."""


@dataclass(frozen=True)
class BoardPlanes:
    """The board-plane solution ``T_b_a`` and the boards it came from."""

    points_a: list[np.ndarray] = field(repr=False)
    """Per board both LiDARs saw, its points ``(N, 3)`` in LiDAR ``a``, range offset removed."""
    points_b: list[np.ndarray] = field(repr=False)
    """The same boards' points in LiDAR ``b``."""
    T_closed_form: np.ndarray
    """``T_b_a`` in closed form on the fitted planes (:func:`~inspect_cli.calibrate.planes.solve_plane_pairs`)."""
    condition: float
    """Condition number of the board normals."""
    T: np.ndarray
    """``T_b_a`` from the joint refinement (:func:`refine_board_planes`)."""
    covariance: np.ndarray
    """6x6 left-perturbation covariance [rotvec rad, translation m] of ``T``."""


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


def shared_boards(a: LidarBoards, b: LidarBoards) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The board points of the poses both LiDARs saw (in ``b``'s order), each LiDAR's range offset removed."""

    def unbias(o: PoseObs, off: float) -> np.ndarray:
        P = o.points_lidar
        return P - P / np.linalg.norm(P, axis=1, keepdims=True) * off

    A = {o.pose: o for o in a.obs}
    both = [(unbias(A[o.pose], a.range_offset_m), unbias(o, b.range_offset_m)) for o in b.obs if o.pose in A]
    return [p for p, _ in both], [q for _, q in both]


def solve_board_planes(
    points_a: list[np.ndarray], points_b: list[np.ndarray], sigma_m: float
) -> BoardPlanes | None:
    """``T_b_a`` from boards seen by both LiDARs: closed form on the fitted planes, then the joint
    refinement. None for fewer than 3 boards."""

    def patch(P: np.ndarray) -> Patch:
        n, d = fit_plane_ranges(P)
        return Patch(n, d, P.mean(axis=0), len(P), 1.0)

    if len(points_a) < 3:
        return None
    pairs = [(patch(p), patch(q)) for p, q in zip(points_a, points_b, strict=True)]
    T0, cond = solve_plane_pairs(pairs, np.sqrt([min(p.n_points, q.n_points) for p, q in pairs]))
    T, cov = refine_board_planes(points_a, points_b, T0, sigma_m)
    return BoardPlanes(points_a, points_b, T0, cond, T, cov)


def refine_with_scene(
    bp: BoardPlanes,
    a: LidarBoards,
    b: LidarBoards,
    scenes: tuple[np.ndarray, np.ndarray],
    sigma_m: float,
    max_jump_deg: float,
    max_jump_m: float,
) -> tuple[dict, bool, str | None] | None:
    """The board-plane solution refined with the scene's planar patches, and whether it may replace it.

    Parameters
    ----------
    bp
        The board-plane solution (the start, and the reference the refinement may not move far from).
    a, b
        The two LiDARs' sides (their range offsets and 1-sigma).
    scenes
        The static scene besides the boards ``(N, 3)`` in frame ``a`` and ``b``, l2c's range offsets removed.
    sigma_m
        Range noise (robust loss scale).
    max_jump_deg, max_jump_m
        Largest move from ``bp.T`` accepted, unless 4x ``bp``'s 1-sigma (translation: plus l2c's two
        offsets' 1-sigma) is larger; in translation plus the scene's offset corrections (at most 3x their
        1-sigma each).

    Returns
    -------
    (entry, accepted, warning) or None
        The report entry ``scene_planes``, whether it is within the bounds, and the warning when not; None
        when the scene has no planar patch both LiDARs see.
    """
    pats = scene_plane_points(scenes[0], scenes[1], bp.T, L2LConfig(), sigma_m)
    if not pats:
        return None
    t0 = time.perf_counter()
    Ts, cs, off, off_sig = refine_planes_joint(
        bp.points_a + [p for p, _ in pats],
        bp.points_b + [q for _, q in pats],
        bp.T,
        sigma_m,
        estimate_offsets=True,
        sparse=True,
    )
    dr, dt = pose_error(Ts, bp.T)
    cov = bp.covariance
    s_rot = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
    s_tr = float(np.sqrt(np.trace(cov[3:, 3:]))) + float(
        np.hypot(a.range_offset_sigma_m, b.range_offset_sigma_m)
    )
    max_deg = max(max_jump_deg, 4.0 * s_rot)
    # The scene's offset corrections move the transform along the rays legitimately (a LiDAR whose
    # offset l2c did not estimate, or got wrong): that part of the jump is allowed on top, but no
    # more of it than the corrections' own 3 sigma, so that a bad patch which also inflates the
    # offsets cannot loosen its own guard.
    off_allow = np.minimum(np.abs(off), 3.0 * np.asarray(off_sig, float))
    max_m = max(max_jump_m, 4.0 * s_tr) + float(np.hypot(*off_allow))
    entry = {
        "matrix": _report.mat_list(Ts),
        "sigma": _report.sigma_summary(cs),
        "range_offset_m": [a.range_offset_m + float(off[0]), b.range_offset_m + float(off[1])],
        "range_offset_sigma_m": [float(v) for v in off_sig],
        "patches": len(pats),
        "patch_points": [[len(p), len(q)] for p, q in pats],
        "seconds": time.perf_counter() - t0,
    }
    if dr <= max_deg and dt <= max_m:
        return entry, True, None
    return (
        entry,
        False,
        f"l2l from the scene's planes moved {dr:.2f} deg / {dt * 100:.1f} cm from the board planes' result "
        f"(more than {max_deg:.2f} deg / {max_m * 100:.1f} cm): the board planes' result is kept; did "
        "something in the scene move between the poses?",
    )


def board_plane_l2l(
    a: LidarBoards,
    b: LidarBoards,
    sigma_m: float,
    scenes: tuple[np.ndarray, np.ndarray] | None,
    *,
    max_jump_deg: float,
    max_jump_m: float,
) -> dict:
    """``T_<b>_<a>`` between two LiDARs from the boards both saw, refined with the scene, and through the camera.

    Closed form on the fitted planes first, then the joint refinement of :func:`refine_board_planes`
    (``board_planes``). With ``scenes`` (the static scene besides the boards, in frame ``a`` and ``b``,
    l2c's range offsets removed): ``scene_planes`` (:func:`refine_with_scene`). The result's ``matrix`` is
    ``scene_planes`` when it is within ``max_jump_deg`` / ``max_jump_m`` (``method``), else ``board_planes``.

    Returns
    -------
    dict
        The report entry: ``matrix``, ``sigma``, ``method``, ``board_planes``, ``closed_form``, ``planes``,
        ``condition``, ``via_camera``, ``warnings`` and, with a scene, ``scene_planes``.
    """
    via = invert(b.T_cam_lidar) @ a.T_cam_lidar
    pa, pb = shared_boards(a, b)
    bp = solve_board_planes(pa, pb, sigma_m)
    if bp is None:
        return {"matrix": None, "planes": len(pa), "condition": None, "via_camera": _report.mat_list(via)}
    out = {
        "matrix": _report.mat_list(bp.T),
        "sigma": _report.sigma_summary(bp.covariance),
        "method": "board_planes",
        "board_planes": {"matrix": _report.mat_list(bp.T), "sigma": _report.sigma_summary(bp.covariance)},
        "closed_form": _report.mat_list(bp.T_closed_form),
        "planes": len(pa),
        "condition": bp.condition,
        "via_camera": _report.mat_list(via),
        "warnings": [],
    }
    if scenes is None or min(len(scenes[0]), len(scenes[1])) < 100:
        return out
    r = refine_with_scene(bp, a, b, scenes, sigma_m, max_jump_deg, max_jump_m)
    if r is not None:
        entry, accepted, warning = r
        out["scene_planes"] = entry
        if accepted:
            out.update(matrix=entry["matrix"], sigma=entry["sigma"], method="scene_planes")
        else:
            out["warnings"].append(warning)
    return out
