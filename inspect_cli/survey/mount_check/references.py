"""What the survey gives the references to check: its poses from the images alone, and stereo pairs
(the multi-view survey's tracks seen by both cameras, or a single pair's own corners)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .. import ba
from ..adjustment import SparseStart, on_used_frames
from ..ba.poses import subproblem
from ..types import Observations


def stereo_pairs(obs: Observations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The left and right pixels ``(K, 2)`` each of the same point in the same frame, and their sigma (K,)."""
    F = int(obs.frame.max()) + 1 if len(obs) else 1
    key = obs.point.astype(np.int64) * F + obs.frame
    left, right = obs.camera == 0, obs.camera == 1
    kl, il = np.unique(key[left], return_index=True)
    kr, ir = np.unique(key[right], return_index=True)
    _, a, b = np.intersect1d(kl, kr, assume_unique=True, return_indices=True)
    li, ri = np.flatnonzero(left)[il[a]], np.flatnonzero(right)[ir[b]]
    return obs.uv_px[li], obs.uv_px[ri], np.hypot(obs.sigma_px[li], obs.sigma_px[ri])


def sparse_stereo_pairs(
    img_l: np.ndarray, img_r: np.ndarray, n: int = 600
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corners of the left image tracked into the right one (pyramidal LK, forward-backward within
    0.1 px): pixels ``(K, 2)`` each, and their sigma (K,) from the forward-backward disagreement."""
    gl = img_l if img_l.ndim == 2 else cv2.cvtColor(img_l, cv2.COLOR_BGR2GRAY)
    gr = img_r if img_r.ndim == 2 else cv2.cvtColor(img_r, cv2.COLOR_BGR2GRAY)
    p0 = cv2.goodFeaturesToTrack(gl, n, 0.01, 5)
    if p0 is None:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    lk = {
        "winSize": (15, 15),
        "maxLevel": 3,
        "criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
    }
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(gl, gr, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(gr, gl, p1, None, **lk)
    fb = np.linalg.norm((p0 - p0b).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < 0.1)
    return p0.reshape(-1, 2)[ok].astype(float), p1.reshape(-1, 2)[ok].astype(float), np.maximum(fb[ok], 0.02)


def visual_poses(start: SparseStart, T_start: np.ndarray, prior_scale: float = 1e6) -> np.ndarray:
    """``(U, 4, 4)`` the used frames' poses from their images alone: step one of the bundle adjustment
    again, its readings' priors ``prior_scale`` times wider (sigmas a thousand times: the gauge is
    still placed where the readings put it, but no relative pose is pulled towards them).

    ``T_start`` (F, 4, 4): the survey's adjusted poses, where the iterations start."""
    p = on_used_frames(start.problem, start.used)
    weak = replace(p, pose_prior_cov=p.pose_prior_cov * prior_scale)
    cfg = ba.BAConfig(robust_iterations=3)
    pts = start.pose_points
    if pts.size > cfg.pose_points:
        pts = ba.sample_pose_points(weak.obs, cfg.pose_points, len(start.used), cfg.min_views, cfg.seed)
    sub, _ = subproblem(weak, pts)
    return ba.bundle_adjust_poses(sub, cfg, T_start=T_start[start.used]).T_vehicle_left
