"""Synthetic bundle-adjustment problems with ground truth (a fixture of tests/test_ba.py and
tests/benchmarks/bench_ba.py; import it as ``from ba_synthetic import make_problem``).

A swing sweep of the simulator's true rig over a terrain-like surface: true poses from the true joint
angles, readings with the paper's sensor errors, initial poses and their priors from the readings
through the *same* rig (so the only pose error is the joint-sensor error), points projected with
Gaussian pixel noise and a fraction of gross outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inspect_cli.kinematics import T_vehicle_sensor, joints_from_readings
from inspect_cli.simulate.rigs import BOOM_SURVEY_DEG, true_rig
from inspect_cli.survey.ba import camera_from_vehicle, pose_prior_covariance, triangulate
from inspect_cli.survey.types import BAProblem, Observations


@dataclass(frozen=True)
class SyntheticBA:
    problem: BAProblem
    T_true: np.ndarray
    """(F, 4, 4) true left-camera poses."""
    X_true: np.ndarray
    """(P, 3) true points."""
    outlier: np.ndarray
    """(M,) bool: observation replaced by a gross outlier."""
    readings_deg: np.ndarray


def terrain_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A gentle slope with bumps (metres)."""
    return 0.15 * (x - 5.0) + 0.08 * np.sin(1.3 * x) * np.cos(0.9 * y) + 0.03 * np.sin(4.0 * y + 1.0)


def make_problem(
    frames: int = 20,
    points: int = 1500,
    sigma_px: float = 0.3,
    outlier_fraction: float = 0.03,
    swing_range_deg: tuple[float, float] = (-20.0, 20.0),
    swing_sigma_deg: float = 2.0,
    boom_sigma_deg: float = 0.1,
    min_views: int = 2,
    max_views: int | None = None,
    seed: int = 0,
    rig_seed: int = 1,
    noise_px: float | None = None,
    point_seed: int | None = None,
) -> SyntheticBA:
    """Build a problem; ``max_views`` keeps only each point's first views (dense-track-like).

    ``sigma_px`` is the reported measurement sigma; ``noise_px`` (default: the same) the noise put in.
    ``point_seed`` draws the points from their own stream, so problems with the same ``seed`` share the
    poses and readings (e.g. sparse and dense points of one sweep).
    """
    rng = np.random.default_rng(seed)
    rig = true_rig(np.random.default_rng(rig_seed))
    left, right = rig.cameras["left"], rig.cameras["right"]
    T_rl = rig.T("T_right_left")
    swing = np.linspace(*swing_range_deg, frames)
    true_deg = np.stack(
        [swing, np.full(frames, BOOM_SURVEY_DEG), np.full(frames, 10.0), np.full(frames, -100.0)], 1
    )
    # readings: true = reading + offset (the same rig computes both, so the offsets cancel)
    T_true = T_vehicle_sensor(rig, joints_from_readings(rig, *true_deg.T), "left")
    read = true_deg.copy()
    read[:, 0] += rng.normal(0, swing_sigma_deg, frames)
    read[:, 1] += rng.normal(0, boom_sigma_deg, frames)
    T_init = T_vehicle_sensor(rig, joints_from_readings(rig, *read.T), "left")
    cov = pose_prior_covariance(rig, read, (swing_sigma_deg, boom_sigma_deg, 0.1, 0.1))

    # points on the ground under the camera's footprint: sample along the centre rays of the sweep
    R_cv, t_cv = camera_from_vehicle(T_true, T_rl)
    c = T_true[:, :3, 3]
    axis = T_true[:, :3, 2]
    foot = c + (-c[:, 2] / axis[:, 2])[:, None] * axis
    r_foot = np.hypot(foot[:, 0], foot[:, 1])
    ang = np.arctan2(foot[:, 1], foot[:, 0])
    prng = rng if point_seed is None else np.random.default_rng(point_seed)
    # candidates in chunks (bounded memory for millions of points), each projected into every image
    per_chunk = max(1000, 20_000_000 // (2 * frames))
    need = points
    parts = []
    while need > 0:
        n = min(per_chunk, 4 * need)
        rad = prng.uniform(r_foot.min() - 1.2, r_foot.max() + 1.2, n)
        th = prng.uniform(ang.min() - 0.25, ang.max() + 0.25, n)
        x, y = rad * np.cos(th), rad * np.sin(th)
        X = np.stack([x, y, terrain_z(x, y)], 1)
        pi, fi, ci, uv = [], [], [], []
        for cam_i, cam in enumerate((left, right)):
            pc = np.einsum("fij,nj->fni", R_cv[:, cam_i], X) + t_cv[:, cam_i, None, :]
            u, front = cam.project(pc.reshape(-1, 3))
            u = u.reshape(frames, n, 2)
            front = front.reshape(frames, n)
            ok = (
                front
                & (u[..., 0] > 5)
                & (u[..., 0] < cam.width - 6)
                & (u[..., 1] > 5)
                & (u[..., 1] < cam.height - 6)
            )
            f_idx, p_idx = np.nonzero(ok)
            pi.append(p_idx)
            fi.append(f_idx)
            ci.append(np.full(p_idx.size, cam_i))
            uv.append(u[f_idx, p_idx])
        pi, fi, ci, uv = (np.concatenate(a) for a in (pi, fi, ci, uv))
        o = np.lexsort((ci, fi, pi))
        pi, fi, ci, uv = pi[o], fi[o], ci[o], uv[o]
        if max_views is not None:
            start = np.searchsorted(pi, np.arange(n))
            keep = (np.arange(pi.size) - start[pi]) < max_views
            pi, fi, ci, uv = pi[keep], fi[keep], ci[keep], uv[keep]
        nviews = np.bincount(np.unique(pi * frames + fi) // frames, minlength=n)
        good = np.flatnonzero(nviews >= min_views)[:need]
        sel = np.zeros(n, dtype=bool)
        sel[good] = True
        m = sel[pi]
        parts.append((X[good], (np.cumsum(sel) - 1)[pi[m]], fi[m], ci[m], uv[m]))
        need -= good.size
        if good.size == 0:
            break
    offs = np.cumsum([0] + [len(q[0]) for q in parts])
    X = np.concatenate([q[0] for q in parts])
    pi = np.concatenate([q[1] + o for q, o in zip(parts, offs, strict=False)])
    fi, ci, uv = (np.concatenate([q[k] for q in parts]) for k in (2, 3, 4))
    uv = uv + prng.normal(0, sigma_px if noise_px is None else noise_px, uv.shape)
    outlier = prng.random(pi.size) < outlier_fraction
    uv[outlier] += prng.uniform(8, 40, (outlier.sum(), 2)) * prng.choice([-1, 1], (outlier.sum(), 2))
    obs = Observations(
        pi.astype(np.int64), fi.astype(np.int64), ci.astype(np.int8), uv, np.full(pi.size, float(sigma_px))
    )
    X0, _ = triangulate(left, right, T_init, T_rl, obs, len(X))
    problem = BAProblem(left, right, T_rl, T_init, cov, X0, obs)
    return SyntheticBA(problem, T_true, X, outlier, read)
