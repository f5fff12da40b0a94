"""Step one: all camera poses with a few thousand points, under the kinematic pose priors.

Our own Levenberg-Marquardt with the points eliminated by the Schur complement (backend ``numpy``, the
default; docs/ba.md says why), or the gtsam / pycolmap solvers of :mod:`.backends`. Either way the gauge
is settled on the priors afterwards (:func:`.gauge.settle_gauge`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ...camera import Camera
from ...errors import ConvergenceError, DegenerateCaptureError, ParameterError
from ...geometry import skew
from ..types import BAProblem, BAResult, Observations
from . import backends
from .config import BAConfig
from .gauge import apply_delta, prior_terms, settle_gauge
from .residuals import Residuals, camera_from_vehicle, robust_weight

log = logging.getLogger(__name__)


@dataclass
class _Structure:
    """Index bookkeeping of the Schur complement, computed once per problem."""

    order: np.ndarray  # observations sorted by (point, frame)
    obs_pair: np.ndarray  # (M,) pair index of each sorted observation
    pair_start: np.ndarray  # (K,) first sorted observation of each (point, frame) pair
    pair_point: np.ndarray
    pair_frame: np.ndarray
    point_pair_start: np.ndarray  # (P,) first pair of each point
    point_obs_start: np.ndarray  # (P,) first sorted observation of each point


def _structure(obs: Observations, F: int, P: int) -> _Structure:
    order = np.lexsort((obs.frame, obs.point))
    pt = obs.point[order]
    fr = obs.frame[order]
    key = pt * F + fr
    new_pair = np.r_[True, key[1:] != key[:-1]]
    pair_start = np.flatnonzero(new_pair)
    obs_pair = np.cumsum(new_pair) - 1
    pair_point = pt[pair_start]
    pair_frame = fr[pair_start]
    counts = np.bincount(pair_point, minlength=P)
    if np.any(counts == 0):
        raise DegenerateCaptureError("bundle adjustment: some points have no observations (drop them first)")
    point_pair_start = np.r_[0, np.cumsum(counts)[:-1]]
    point_obs_start = np.r_[0, np.cumsum(np.bincount(pt, minlength=P))[:-1]]
    return _Structure(order, obs_pair, pair_start, pair_point, pair_frame, point_pair_start, point_obs_start)


def _chunks(st: _Structure, P: int, max_obs: int) -> list[tuple[slice, slice, slice]]:
    """Point ranges with at most ~``max_obs`` observations: (points, sorted obs, pairs)."""
    M = len(st.order)
    obs_end = np.r_[st.point_obs_start[1:], M]
    bounds = [0]
    while bounds[-1] < P:
        limit = st.point_obs_start[bounds[-1]] + max_obs
        nxt = int(np.searchsorted(obs_end, limit, side="right"))
        bounds.append(min(P, max(nxt, bounds[-1] + 1)))
    K = len(st.pair_point)
    pair_bounds = np.r_[st.point_pair_start, K]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        o_end = st.point_obs_start[b] if b < P else M
        out.append(
            (
                slice(a, b),
                slice(int(st.point_obs_start[a]), int(o_end)),
                slice(int(pair_bounds[a]), int(pair_bounds[b])),
            )
        )
    return out


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for every (s, c), vectorised."""
    total = int(counts.sum())
    return np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(total)


def _indicator(rows: np.ndarray, n_rows: int):
    """Sparse ``(n_rows, len(rows))`` 0/1 matrix summing items into groups: a fast segmented sum
    (scipy's CSR product: 0.2 s for 7.5 M rows of 9 into 1.5 M groups, where ``np.bincount`` per
    column took 1.6 s and ``np.add.reduceat`` 1.5 s)."""
    n = len(rows)
    return scipy.sparse.csr_matrix((np.ones(n), (rows, np.arange(n))), shape=(n_rows, n))


def _gsum(G, A: np.ndarray) -> np.ndarray:
    """Group sums ``G @ A`` of ``A (n, ...)`` -> ``(groups, ...)``."""
    return np.asarray(G @ A.reshape(len(A), -1)).reshape((G.shape[0],) + A.shape[1:])


def _lm_schur(
    left: Camera,
    right: Camera,
    T_right_left: np.ndarray,
    T_init: np.ndarray,
    prior_cov: np.ndarray,
    X_init: np.ndarray,
    obs: Observations,
    cfg: BAConfig,
    T_start: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Levenberg-Marquardt over all poses and points, the points eliminated by the Schur complement.

    With the left pose perturbation, an observation's pose Jacobian is its point Jacobian times
    ``B(X) = [[X]x, -I]`` (3x6), the same for every observation of a point. So only each (point, frame)
    pair's 3x3 ``V_k = sum J_X^T w J_X`` and gradient ``g_k`` are summed from the observations; the
    pose-point block is ``W_k = B^T V_k`` and the pose-pose block ``B^T V_k B``. The reduced camera system
    ``S = U - W V^-1 W^T`` (6F x 6F, dense: F is a few hundred) gets a 6x6 block for every pair of frames
    sharing a point. Damping acts on the camera block only (the points are each well determined), so
    ``S`` is built once per iteration and a rejected step costs just one more Cholesky solve. Group
    sums are products with precomputed sparse 0/1 matrices; work is done in chunks of points so that
    memory stays bounded for the full BA over millions of points.
    """
    F, P = len(T_init), len(X_init)
    st = _structure(obs, F, P)
    o = obs.subset(st.order)
    chunks = _chunks(st, P, cfg.chunk_observations)
    res = [Residuals(left, right, o.subset(c[1]), F) for c in chunks]
    pf = st.pair_frame
    # frames seen by each point: first and last (pairs of a point are sorted by frame)
    n_pairs = np.bincount(st.pair_point, minlength=P)
    f_first = pf[st.point_pair_start]
    f_last = pf[st.point_pair_start + n_pairs - 1]
    window = max(1, int(np.median(f_last - f_first)) + 1)
    ops = []
    for (sp, so, sk), rs in zip(chunks, res, strict=True):
        # points grouped by their first frame in windows of about one track length: each group's
        # contribution W V^-1 W^T to S is one dense product over the few frames the group sees
        pts = np.arange(sp.start, sp.stop)
        gid = f_first[pts] // window
        groups = []
        for g in np.unique(gid):
            q = pts[gid == g]
            lo, hi = int(f_first[q].min()), int(f_last[q].max()) + 1
            kk = _ranges(st.point_pair_start[q], n_pairs[q])
            lp = np.repeat(np.arange(len(q)), n_pairs[q])
            groups.append((kk, lp, pf[kk] - lo, lo, hi, len(q)))
        ops.append((_indicator(st.obs_pair[so][rs.perm] - sk.start, sk.stop - sk.start), groups))
    info = np.linalg.inv(prior_cov)
    # the priors are centred on T_init; the iterations may start elsewhere (a warm start)
    T, X = (T_init if T_start is None else T_start).copy(), X_init.copy()
    K = len(st.pair_point)
    G_point_all = _indicator(st.pair_point, P)
    G_frame_all = _indicator(pf, F)
    sym = [0, 1, 2, 1, 3, 4, 2, 4, 5]

    # After ``robust_iterations`` the observations within the gate are frozen and the rest is plain
    # least squares on them: Gauss-Newton then converges quadratically, where IRLS weights that move
    # with the residuals only converge linearly.
    gated: list | None = None

    def cost_of(T, X):
        R_cv, t_cv = camera_from_vehicle(T, T_right_left)
        total = 0.0
        for ci, rs in enumerate(res):
            r, front, _ = rs.evaluate(R_cv, t_cv, X[rs.point], False)
            s2 = np.einsum("ni,ni->n", r, r)
            if gated is None:
                rho = robust_weight(s2, cfg.loss, cfg.loss_scale)[1]
                total += float(np.where(front, rho, 4 * cfg.outlier_gate**2).sum())
            else:
                total += float(np.where(front, s2, 4 * cfg.outlier_gate**2)[gated[ci]].sum())
        return total + prior_terms(T, T_init, info)[2]

    def weights(ci: int, r: np.ndarray, front: np.ndarray) -> np.ndarray:
        if gated is None:
            return robust_weight(np.einsum("ni,ni->n", r, r), cfg.loss, cfg.loss_scale)[0] * front
        return gated[ci] * front

    def B_of(Xk: np.ndarray) -> np.ndarray:
        B = np.zeros((len(Xk), 3, 6))
        B[:, :, :3] = skew(Xk)
        B[:, :, 3:] = -np.eye(3)
        return B

    lam = 1e-4
    cost = cost_of(T, X)
    info_out = {"iterations": 0, "initial_cost": cost}
    for it in range(cfg.max_iterations):
        R_cv, t_cv = camera_from_vehicle(T, T_right_left)
        Vk = np.empty((K, 3, 3))
        gk = np.empty((K, 3))
        if gated is None and it >= cfg.robust_iterations and cfg.loss != "none":
            gated = []
            for rs in res:
                r, front, _ = rs.evaluate(R_cv, t_cv, X[rs.point], False)
                gated.append((np.einsum("ni,ni->n", r, r) < cfg.outlier_gate**2) & front)
            cost = cost_of(T, X)
        for ci, ((_, _, sk), rs, (G_pair, _)) in enumerate(zip(chunks, res, ops, strict=True)):
            r, front, JX = rs.evaluate(R_cv, t_cv, X[rs.point], True)
            w = weights(ci, r, front)
            wJ = JX * w[:, None, None]
            h = np.stack(
                [
                    np.einsum("ni,ni->n", wJ[:, :, a], JX[:, :, b])
                    for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
                ],
                1,
            )
            Vk[sk] = _gsum(G_pair, h)[:, sym].reshape(-1, 3, 3)
            gk[sk] = _gsum(G_pair, np.einsum("nij,ni->nj", wJ, r))
        V = _gsum(G_point_all, Vk)
        gp = _gsum(G_point_all, gk)
        V += (1e-12 * np.trace(V, axis1=1, axis2=2) + 1e-300)[:, None, None] * np.eye(3)
        Vinv = np.linalg.inv(V)
        Bt = np.swapaxes(B_of(X[st.pair_point]), 1, 2)  # (K, 6, 3)
        Wk = Bt @ Vk  # (K, 6, 3) pose-point blocks
        U = _gsum(G_frame_all, Wk @ np.swapaxes(Bt, 1, 2))
        gc = _gsum(G_frame_all, (Bt @ gk[:, :, None])[..., 0])
        Y = Wk @ Vinv[st.pair_point]
        rhs_red = _gsum(G_frame_all, (Y @ gp[st.pair_point][:, :, None])[..., 0])
        S_red = np.zeros((6 * F, 6 * F))
        for _, groups in ops:
            for kk, lp, fl, lo, hi, n in groups:
                Ym = np.zeros((hi - lo, 6, n, 3))
                Wm = np.zeros((hi - lo, 6, n, 3))
                Ym[fl, :, lp, :] = Y[kk]
                Wm[fl, :, lp, :] = Wk[kk]
                Ym = Ym.reshape(6 * (hi - lo), 3 * n)
                S_red[6 * lo : 6 * hi, 6 * lo : 6 * hi] += Ym @ Wm.reshape(6 * (hi - lo), 3 * n).T
        e, Jpr, _ = prior_terms(T, T_init, info)
        JtL = np.swapaxes(Jpr, 1, 2) @ info
        U += JtL @ Jpr
        gc += (JtL @ e[:, :, None])[..., 0]
        S0 = -S_red
        for f in range(F):  # the block diagonal of U (F is the frames: a few to a few hundred)
            S0[6 * f : 6 * f + 6, 6 * f : 6 * f + 6] += U[f]
        rhs = (rhs_red - gc).ravel()
        dU = np.concatenate([np.diagonal(u) for u in U])
        rel = 0.0
        while True:
            S = S0 + np.diag(lam * dU)
            try:
                # Cholesky first: it refuses a system that is not positive definite (more damping)
                np.linalg.cholesky(S)
                dc = np.linalg.solve(S, rhs).reshape(F, 6)
            except (np.linalg.LinAlgError, ValueError):
                lam *= 10
                if lam > 1e8:
                    raise ConvergenceError(
                        "bundle adjustment: the reduced camera system is singular"
                    ) from None
                continue
            # dp = -V^-1 (g_p + sum_k W_k^T dc_f)
            Wtd = (np.swapaxes(Wk, 1, 2) @ dc[pf][:, :, None])[..., 0]
            dp = -(Vinv @ (gp + _gsum(G_point_all, Wtd))[:, :, None])[..., 0]
            T_new = apply_delta(T, dc)
            X_new = X + dp
            c_new = cost_of(T_new, X_new)
            if c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-300)
                T, X, cost = T_new, X_new, c_new
                lam = max(lam / 3, 1e-9)
                break
            lam *= 10
            if lam > 1e8:
                break
        info_out["iterations"] = it + 1
        if rel < cfg.function_tolerance or np.abs(dc).max() < cfg.step_tolerance:
            break
    info_out["final_cost"] = cost
    return T, X, info_out


def _pixel_stats(
    problem_like, T, X, obs: Observations, cfg: BAConfig, gated: bool = True
) -> tuple[float, np.ndarray]:
    """RMS pixel residual over inliers and the inlier mask (normalised residual below the gate).

    With ``gated=False`` the RMS is over every observation in front of its camera: the figure for a
    start, where the joint readings' 2 degrees may put every observation beyond the gate.
    """
    left, right, T_rl = problem_like
    R_cv, t_cv = camera_from_vehicle(T, T_rl)
    rs = Residuals(left, right, obs, len(T))
    r, front, _ = rs.evaluate(R_cv, t_cv, np.nan_to_num(X[rs.point]), False)
    s = np.einsum("ni,ni->n", r, r)
    inl_s = front & (s < cfg.outlier_gate**2) & np.all(np.isfinite(X[rs.point]), axis=1)
    r_px = r / rs.isig[:, None]
    inl = np.zeros(len(obs), dtype=bool)
    inl[rs.perm[inl_s]] = True
    r_px = r_px[inl_s if gated else front & np.all(np.isfinite(r_px), axis=1)]
    return float(np.sqrt(np.mean(r_px**2))) if r_px.size else float("nan"), inl


def check_problem(problem: BAProblem) -> None:
    """Raise if ``problem`` cannot be adjusted: a prior of the wrong shape, no observations, or
    observation indices out of range (``ParameterError`` / ``DegenerateCaptureError``)."""
    F = len(problem.T_vehicle_left_init)
    o = problem.obs
    if problem.pose_prior_cov.shape != (F, 6, 6):
        raise ParameterError(f"pose_prior_cov must be ({F}, 6, 6), got {problem.pose_prior_cov.shape}")
    if len(o) == 0:
        raise DegenerateCaptureError(
            "bundle adjustment: no observations (the sweep is too short or textureless)"
        )
    if (
        o.frame.max() >= F
        or o.frame.min() < 0
        or o.point.max() >= len(problem.points_init)
        or o.point.min() < 0
    ):
        raise ParameterError("bundle adjustment: observation frame/point indices out of range")


def bundle_adjust_poses(
    problem: BAProblem, config: BAConfig = BAConfig(), T_start: np.ndarray | None = None
) -> BAResult:
    """Step one: all camera poses and the problem's points jointly, with the kinematic pose priors.

    The right camera follows the left through the fixed ``T_right_left``; the priors
    (``problem.pose_prior_cov``, centred on ``problem.T_vehicle_left_init``) fix the gauge. Points with a
    non-finite start are dropped (their observations are reported as outliers).

    Returns
    -------
    BAResult
        Refined poses and points; ``point_cov`` is None; ``rms_px`` has ``initial`` and ``poses``.
    """
    check_problem(problem)
    t0 = time.perf_counter()
    keep_pt = np.all(np.isfinite(problem.points_init), axis=1)
    keep_obs = keep_pt[problem.obs.point]
    remap = np.cumsum(keep_pt) - 1
    o = problem.obs.subset(keep_obs)
    o = Observations(remap[o.point], o.frame, o.camera, o.uv_px, o.sigma_px)
    X0 = problem.points_init[keep_pt]
    cams = (problem.left, problem.right, problem.T_right_left)
    rms0, _ = _pixel_stats(
        cams, problem.T_vehicle_left_init if T_start is None else T_start, X0, o, config, gated=False
    )
    if config.backend == "numpy":
        T, X, _ = _lm_schur(
            problem.left,
            problem.right,
            problem.T_right_left,
            problem.T_vehicle_left_init,
            problem.pose_prior_cov,
            X0,
            o,
            config,
            T_start,
        )
    else:
        if T_start is not None:
            raise ParameterError(f"BA backend '{config.backend}' takes no warm start (use backend 'numpy')")
        T, X = backends.solve(config.backend, problem, X0, o, config)
    T, X = settle_gauge(T, X, problem.T_vehicle_left_init, problem.pose_prior_cov)
    rms1, inl = _pixel_stats(cams, T, X, o, config)
    points = np.full_like(problem.points_init, np.nan)
    points[keep_pt] = X
    inlier = np.zeros(len(problem.obs), dtype=bool)
    inlier[np.flatnonzero(keep_obs)[inl]] = True
    dt = time.perf_counter() - t0
    log.info(
        "BA poses (%s): %d frames, %d points, %d obs, %.3f -> %.3f px in %.2f s",
        config.backend,
        len(T),
        len(X),
        len(o),
        rms0,
        rms1,
        dt,
    )
    return BAResult(T, points, None, inlier, {"initial": rms0, "poses": rms1}, {"poses": dt}, config.backend)


def sample_pose_points(
    obs: Observations, n_points: int, n_frames: int, min_views: int = 3, seed: int = 0
) -> np.ndarray:
    """Indices of about ``n_points`` points for step one: long tracks, spread over every frame.

    Each frame contributes its longest tracks (ties broken at random) until the budget is spread evenly;
    points seen in fewer than ``min_views`` frames are skipped.
    """
    P = int(obs.point.max()) + 1
    pf = np.unique(obs.point * n_frames + obs.frame)
    views = np.bincount(pf // n_frames, minlength=P)
    cand = views[pf // n_frames] >= min_views
    pf = pf[cand]
    if pf.size == 0:
        raise DegenerateCaptureError(
            f"no point is tracked over {min_views} frames: the sweep is too short or textureless"
        )
    pt, fr = pf // n_frames, pf % n_frames
    rng = np.random.default_rng(seed)
    jitter = rng.random(P)
    o = np.lexsort((jitter[pt], -views[pt], fr))
    pt, fr = pt[o], fr[o]
    start = np.searchsorted(fr, np.arange(n_frames))
    rank = np.arange(len(fr)) - start[fr]
    # each point counts in ~views frames, so per-frame quota * n_frames / mean(views) ~ n_points
    mean_views = float(np.mean(views[views >= min_views]))
    quota = max(1, int(np.ceil(n_points * mean_views / n_frames)))
    chosen = np.unique(pt[rank < quota])
    if chosen.size > n_points:
        chosen = np.sort(rng.choice(chosen, n_points, replace=False))
    return chosen


def subproblem(problem: BAProblem, pts: np.ndarray) -> tuple[BAProblem, np.ndarray]:
    """The problem on points ``pts`` (renumbered 0..len(pts)-1) and the mask ``(M,)`` of the observations kept."""
    sel = np.zeros(len(problem.points_init), dtype=bool)
    sel[pts] = True
    m = sel[problem.obs.point]
    remap = np.cumsum(sel) - 1
    o = problem.obs.subset(m)
    o = Observations(remap[o.point], o.frame, o.camera, o.uv_px, o.sigma_px)
    return BAProblem(
        problem.left,
        problem.right,
        problem.T_right_left,
        problem.T_vehicle_left_init,
        problem.pose_prior_cov,
        problem.points_init[pts],
        o,
    ), m
