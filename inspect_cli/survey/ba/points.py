"""Step two: every point alone, the poses fixed (linear triangulation, then point-only Gauss-Newton).

Each point is an independent 3-parameter problem: the observations are regrouped into chunks of whole
points (``_PointLayout``), each chunk a complete problem that one worker thread takes start to end.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ...camera import Camera
from ..types import Observations
from .config import PointRefineConfig
from .residuals import camera_from_vehicle, robust_weight

_SYM = (0, 1, 2, 1, 3, 4, 2, 4, 5)
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _sym3_solve(H: np.ndarray, g: np.ndarray | None = None):
    """Closed-form inverse (and solve) of symmetric 3x3 stacks given by their upper triangle ``(P, 6)``.

    Elementwise (adjugate over determinant): several times faster than batched LAPACK on tiny matrices.
    Returns ``(det (P,), inverse upper triangle (P, 6), x (P, 3) or None)``.
    """
    with np.errstate(all="ignore"):  # singular systems come out non-finite and are rejected by the caller
        return _sym3_solve_raw(H, g)


def _sym3_solve_raw(H: np.ndarray, g: np.ndarray | None):
    a, b, c, d, e, f = H.T  # [[a b c] [b d e] [c e f]]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    inv = np.stack([A, B, C, a * f - c * c, b * c - a * e, a * d - b * b], axis=1) / det[:, None]
    x = None
    if g is not None:
        i = inv
        x = np.stack(
            [
                i[:, 0] * g[:, 0] + i[:, 1] * g[:, 1] + i[:, 2] * g[:, 2],
                i[:, 1] * g[:, 0] + i[:, 3] * g[:, 1] + i[:, 4] * g[:, 2],
                i[:, 2] * g[:, 0] + i[:, 4] * g[:, 1] + i[:, 5] * g[:, 2],
            ],
            axis=1,
        )
    return det, inv, x


def _well_posed(det: np.ndarray, H: np.ndarray, rel: float = 1e-9) -> np.ndarray:
    """Determinant clearly positive relative to the scale of the matrix (trace^3)."""
    tr = H[:, 0] + H[:, 3] + H[:, 5]
    with np.errstate(all="ignore"):
        return np.isfinite(det) & np.isfinite(tr) & (det > rel * np.maximum(tr, 1e-300) ** 3 / 27)


def _n_points(obs: Observations, n_points: int | None) -> int:
    return int(n_points if n_points is not None else (obs.point.max() + 1 if len(obs) else 0))


_BLOCK = 32768
"""Observations per vectorised block of step two: a block's temporaries stay in the core's cache, where
whole-array passes over millions of observations run from memory (``project_jacobian`` on 1.9 M points:
0.32 s at once, 0.15 s in blocks of 16-64 k)."""


_THREADED_OBS = 200_000
"""Below this many observations step two runs in the caller's thread unless told otherwise: the pool and
the extra chunks cost more than they give (20 k points, 240 k observations: 1.2x the CPU on two
threads), and the survey's per-frame stereo triangulations are tiny."""


def resolve_workers(workers: int | None, n_obs: int | None = None) -> int:
    """Threads of step two: ``None`` takes the machine's cores, at most 4 (one for small problems)."""
    if workers is None:
        workers = 1 if n_obs is not None and n_obs < _THREADED_OBS else min(4, os.cpu_count() or 1)
    return max(1, int(workers))


def _run_chunks(fn, n_chunks: int, workers: int) -> None:
    """``fn(c)`` for every chunk, on ``workers`` threads (numpy's and OpenCV's kernels release the GIL)."""
    if workers <= 1 or n_chunks <= 1:
        for c in range(n_chunks):
            fn(c)
        return
    with ThreadPoolExecutor(max_workers=min(workers, n_chunks)) as pool:
        for _ in pool.map(fn, range(n_chunks)):  # re-raises a chunk's error here
            pass


class _PointLayout:
    """Observations regrouped for step two: chunks of whole points, sorted by image within a chunk.

    Every point of step two is solved alone, so a chunk holding all the observations of a range of
    points is a complete problem that one worker thread takes start to end, writing only its own rows.
    Within a chunk the observations are sorted by image (camera, then frame): each image's transform
    is one 3x3 product and each camera's projection runs on contiguous blocks. ``perm`` maps back to
    the order given (``self.uv[i]`` is ``obs.uv_px[perm[i]]``); ``local`` is the point index within
    its chunk.
    """

    def __init__(self, obs: Observations, n_frames: int, n_points: int, max_obs: int, workers: int):
        M = len(obs)
        self.n_frames = n_frames
        n_chunks = max(1, -(-M // max(1, max_obs)))
        if workers > 1:  # a few chunks per thread, a multiple of the threads: none waits for the last
            n_chunks = workers * max(2, -(-n_chunks // workers))
        cum = np.cumsum(np.bincount(obs.point, minlength=n_points))
        # chunk c ends after the last point whose cumulative count is within (c + 1) M / n_chunks
        cuts = np.searchsorted(cum, (M / n_chunks) * np.arange(1, n_chunks), side="right")
        self.point_bounds = np.unique(np.r_[0, cuts, n_points]).astype(np.int64)
        nc = len(self.point_bounds) - 1
        # one stable sort (a radix sort when the key fits 16 bits) by chunk, then image (camera, frame)
        n_img = 2 * n_frames
        kdt = np.int16 if nc * n_img < 2**15 else np.int64
        cid = np.repeat(np.arange(nc, dtype=kdt), np.diff(self.point_bounds))[obs.point]
        key = cid * kdt(n_img) + obs.camera.astype(kdt) * kdt(n_frames) + obs.frame.astype(kdt)
        order = np.argsort(key, kind="stable")
        self.perm = order
        cid = cid[order]
        self.key = key[order] - cid * kdt(n_img)  # the image key: camera * F + frame
        self.local = obs.point[order] - self.point_bounds[cid]
        self.uv = np.take(obs.uv_px, order, axis=0)
        self.sigma = obs.sigma_px[order]
        self.obs_bounds = np.r_[0, cum[self.point_bounds[1:] - 1]].astype(np.int64)
        self.n_chunks = nc

    def chunk(self, c: int) -> tuple[int, int, int, int]:
        """Observation range ``lo:hi`` and point range ``a:b`` of chunk ``c``."""
        return (
            int(self.obs_bounds[c]),
            int(self.obs_bounds[c + 1]),
            int(self.point_bounds[c]),
            int(self.point_bounds[c + 1]),
        )

    def blocks(self, keys: np.ndarray):
        """``(camera, s, e)`` blocks of at most ``_BLOCK`` observations of one camera, over sorted keys."""
        cb = int(np.searchsorted(keys, self.n_frames))
        for cam, s0, e0 in ((0, 0, cb), (1, cb, len(keys))):
            for s in range(s0, e0, _BLOCK):
                yield cam, s, min(s + _BLOCK, e0)

    @staticmethod
    def pieces(kb: np.ndarray):
        """``(image, s, e)`` runs of one image within a block of sorted image keys."""
        cut = np.flatnonzero(kb[1:] != kb[:-1]) + 1
        starts = np.r_[0, cut]
        ends = np.r_[cut, len(kb)]
        return list(zip(kb[starts].tolist(), starts.tolist(), ends.tolist(), strict=True))


def _point_sums(idx: np.ndarray, n_points: int, q: np.ndarray) -> np.ndarray:
    """Per-point sums ``(n_points, k)`` of the columns of ``q (k, n)``, column ``i`` of point ``idx[i]``."""
    return np.stack([np.bincount(idx, row, minlength=n_points) for row in q], axis=1)


def _image_transforms(T_vehicle_left: np.ndarray, T_right_left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-from-vehicle rotations ``(2F, 3, 3)`` and translations ``(2F, 3)`` by image key."""
    R_cv, t_cv = camera_from_vehicle(T_vehicle_left, T_right_left)
    return np.swapaxes(R_cv, 0, 1).reshape(-1, 3, 3), np.swapaxes(t_cv, 0, 1).reshape(-1, 3)


def triangulate(
    left: Camera,
    right: Camera,
    T_vehicle_left: np.ndarray,
    T_right_left: np.ndarray,
    obs: Observations,
    n_points: int | None = None,
    chunk: int = 2_000_000,
    workers: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear multi-view triangulation of every point from all its observations, vectorised.

    Each observation's undistorted normalised coordinates (x, y) give two linear equations in the point
    ``X``: ``(x r3 - r1) . X = t1 - x t3`` and likewise for y, with ``[r | t]`` the camera-from-vehicle
    transform (the inhomogeneous DLT, fine for terrain at finite range). The 3x3 normal equations of every
    point are summed with ``np.bincount`` and solved in closed form, in chunks of whole points
    (``chunk`` observations at most) on ``workers`` threads (default: the cores, at most 4; one below
    200 k observations).

    Returns
    -------
    points : (P, 3) array
        NaN where a point cannot be triangulated.
    valid : (P,) bool
        At least two observations, a well-conditioned system and positive depth in every view.
    """
    P = _n_points(obs, n_points)
    X = np.full((P, 3), np.nan)
    valid = np.zeros(P, dtype=bool)
    if P == 0 or len(obs) == 0:
        return X, valid
    workers = resolve_workers(workers, len(obs))
    Rf, tf = _image_transforms(T_vehicle_left, T_right_left)
    lay = _PointLayout(obs, len(T_vehicle_left), P, chunk, workers)
    cams = (left, right)
    # With r_k the rows of an image's rotation, an observation's equations are rx = x r3 - r1 and
    # ry = y r3 - r2 (right-hand sides t1 - x t3, t2 - y t3): its normal-matrix terms
    # w (rx rx^T + ry ry^T) and right-hand side are w [(x^2 + y^2), x, y, 1] times per-image constants,
    # so each image's 9 terms are one (9, 4) x (4, n) product.
    R0, R1, R2 = Rf[:, 0], Rf[:, 1], Rf[:, 2]
    t0, t1, t2 = tf[:, :1], tf[:, 1:2], tf[:, 2:]
    iu, iv = np.array(_UPPER).T

    def sym(Ma, Mb):  # upper triangle of Ma Mb^T + Mb Ma^T for stacks of row vectors
        return Ma[:, iu] * Mb[:, iv] + Mb[:, iu] * Ma[:, iv]

    C = np.stack(
        [
            np.concatenate([sym(R2, R2) / 2, -R2 * t2], axis=1),
            np.concatenate([-sym(R2, R0), R2 * t0 + R0 * t2], axis=1),
            np.concatenate([-sym(R2, R1), R2 * t1 + R1 * t2], axis=1),
            np.concatenate([(sym(R0, R0) + sym(R1, R1)) / 2, -(R0 * t0 + R1 * t1)], axis=1),
        ],
        axis=2,
    )  # (2F, 9, 4)

    def work(c: int) -> None:
        lo, hi, a, b = lay.chunk(c)
        if hi == lo:
            return
        idx = lay.local[lo:hi]
        keys = lay.key[lo:hi]
        n, nP = hi - lo, b - a
        q = np.empty((9, n))  # per observation: normal-matrix upper triangle, right-hand side
        for cam, s, e in lay.blocks(keys):
            xy = cams[cam].undistort_start(lay.uv[lo + s : lo + e])
            S = np.empty((4, e - s))  # [w (x^2 + y^2), w x, w y, w]
            S[3] = 1.0 / lay.sigma[lo + s : lo + e] ** 2
            np.multiply(S[3], xy[:, 0], out=S[1])
            np.multiply(S[3], xy[:, 1], out=S[2])
            S[0] = S[1] * xy[:, 0] + S[2] * xy[:, 1]
            for img, ps, pe in lay.pieces(keys[s:e]):
                np.matmul(C[img], S[:, ps:pe], out=q[:, s + ps : s + pe])
        Ab = _point_sums(idx, nP, q)
        A, rhs = Ab[:, :6], Ab[:, 6:]
        det, _, Xc = _sym3_solve(A, rhs)
        ok = (np.bincount(idx, minlength=nP) >= 2) & _well_posed(det, A)
        # positive depth in every view
        Xz = np.nan_to_num(Xc)
        z = np.empty(n)
        for _, s, e in lay.blocks(keys):
            Xo = np.take(Xz, idx[s:e], axis=0)
            for img, ps, pe in lay.pieces(keys[s:e]):
                z[s + ps : s + pe] = Xo[ps:pe] @ Rf[img, 2] + tf[img, 2]
        ok &= np.bincount(idx, z <= 0, minlength=nP) == 0
        Xc[~ok] = np.nan
        X[a:b] = Xc
        valid[a:b] = ok

    _run_chunks(work, lay.n_chunks, workers)
    return X, valid


# ------------------------------------------------------------------------------------------ step two


def _in_cameras(Xo: np.ndarray, pieces: list, Rf: np.ndarray, tf: np.ndarray) -> np.ndarray:
    """Vehicle-frame points ``Xo (n, 3)`` in their observations' camera frames, one product per image
    run (``_PointLayout.pieces``)."""
    p = np.empty((len(Xo), 3))
    for img, ps, pe in pieces:
        np.matmul(Xo[ps:pe], Rf[img].T, out=p[ps:pe])
        p[ps:pe] += tf[img]
    return p


def _point_terms(
    lay: _PointLayout,
    cams: tuple[Camera, Camera],
    Rf: np.ndarray,
    tf: np.ndarray,
    lo: int,
    hi: int,
    sel: np.ndarray | None,
    Xc: np.ndarray,
    idx: np.ndarray,
    q: np.ndarray,
    s2: np.ndarray,
    front: np.ndarray,
) -> None:
    """Squared normalised residuals, in-front mask and per-observation normal terms of one chunk.

    Fills ``q (n, 9)`` with the upper triangle of ``J^T J`` and ``J^T r`` of each
    observation, unweighted (the robust weights need all the residuals of a point first), ``J`` the
    sigma-normalised 2x3 Jacobian wrt the vehicle-frame point; ``s2[:n]``, ``front[:n]``. ``sel``:
    the chunk's observations taken (all when None); ``idx`` their chunk-local points.
    """
    keys = lay.key[lo:hi] if sel is None else np.take(lay.key[lo:hi], sel)
    for cam, s, e in lay.blocks(keys):
        if sel is None:
            uv_o, sig = lay.uv[lo + s : lo + e], lay.sigma[lo + s : lo + e]
        else:
            rows = sel[s:e] + lo
            uv_o, sig = np.take(lay.uv, rows, axis=0), np.take(lay.sigma, rows)
        pcs = lay.pieces(keys[s:e])
        p = _in_cameras(np.take(Xc, idx[s:e], axis=0), pcs, Rf, tf)
        uv, Jc, f = cams[cam].project_jacobian(p)
        J = np.empty_like(Jc)
        for img, ps, pe in pcs:  # d uv / d X = (d uv / d p) R, one 3x3 product per image
            np.matmul(Jc[ps:pe].reshape(-1, 3), Rf[img], out=J[ps:pe].reshape(-1, 3))
        isig = 1.0 / sig
        r = (uv - uv_o) * isig[:, None]
        J *= isig[:, None, None]
        s2[s:e] = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        front[s:e] = f
        Ju, Jv = J[:, 0], J[:, 1]
        for j, (a, b) in enumerate(_UPPER):
            q[j, s:e] = Ju[:, a] * Ju[:, b] + Jv[:, a] * Jv[:, b]
        for a in range(3):
            q[6 + a, s:e] = Ju[:, a] * r[:, 0] + Jv[:, a] * r[:, 1]


def _point_residuals(
    lay: _PointLayout,
    cams: tuple[Camera, Camera],
    Rf: np.ndarray,
    tf: np.ndarray,
    lo: int,
    hi: int,
    sel: np.ndarray,
    Xc: np.ndarray,
    idx: np.ndarray,
    s2: np.ndarray,
    front: np.ndarray,
) -> None:
    """Squared normalised residuals ``s2[:n]`` and in-front mask of the chunk's observations ``sel``."""
    keys = np.take(lay.key[lo:hi], sel)
    for cam, s, e in lay.blocks(keys):
        rows = sel[s:e] + lo
        p = _in_cameras(np.take(Xc, idx[s:e], axis=0), lay.pieces(keys[s:e]), Rf, tf)
        uv, f = cams[cam].project(p)
        r = (uv - np.take(lay.uv, rows, axis=0)) / np.take(lay.sigma, rows)[:, None]
        s2[s:e] = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        front[s:e] = f


def refine_points(
    left: Camera,
    right: Camera,
    T_vehicle_left: np.ndarray,
    T_right_left: np.ndarray,
    obs: Observations,
    points_init: np.ndarray,
    config: PointRefineConfig = PointRefineConfig(),
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Point-only bundle adjustment: poses fixed, every point refined alone (step two).

    An independent 3-parameter Gauss-Newton per point, the first ``config.robust_iterations`` with robust
    (IRLS) weights, then on the observations within ``config.outlier_gate`` (plain least squares,
    quadratic convergence, and the same observations the covariance is computed from): each observation's
    2x3 Jacobian (analytic, through the distortion) is turned into its point's 3x3 normal matrix and
    gradient by ``np.bincount`` over the observations, and all 3x3 systems are solved in closed form.
    Points whose update falls below ``config.tolerance_m`` stop iterating. The points are split into
    chunks of whole points (``config.chunk_observations`` observations at most); each chunk is a complete
    problem, iterated start to end by one of ``config.workers`` threads.

    Parameters
    ----------
    left, right : Camera
    T_vehicle_left : (F, 4, 4) array
        Refined (fixed) left-camera poses.
    T_right_left : (4, 4) array
    obs : Observations
    points_init : (P, 3) array
        Start (e.g. from :func:`triangulate`); NaN rows are left NaN.
    config : PointRefineConfig

    Returns
    -------
    points : (P, 3) array
    cov : (P, 3, 3) array
        Inverse of each point's normal matrix over its inlier observations (pixel residuals weighted by
        ``1 / sigma_px^2``), i.e. the covariance of the point given fixed poses. NaN if under-determined.
    rms_px : float
        RMS of the inlier pixel residuals.
    inlier : (M,) bool

    Notes
    -----
    ``config.settle_m``: Gauss-Newton from the triangulated start converges quadratically, its next step
    about 0.35 step^2 / m (measured: under 2 um after a first step of 2 mm, against ``tolerance_m`` 10 um),
    so a clean point whose first step is below ``settle_m`` is not evaluated again. Its covariance comes
    from the first pass (2 mm from the end: a relative change of ~1e-3); its residuals, inlier flags and
    RMS share are evaluated at its final position (projection only, no Jacobian).
    """
    P = len(points_init)
    M = len(obs)
    X = np.array(points_init, dtype=np.float64, copy=True)
    ok = np.all(np.isfinite(X), axis=1)
    cov = np.full((P, 3, 3), np.nan)
    inlier = np.zeros(M, dtype=bool)
    if P == 0 or M == 0:
        X[~ok] = np.nan
        return X, cov, 0.0, inlier
    workers = resolve_workers(config.workers, len(obs))
    Rf, tf = _image_transforms(T_vehicle_left, T_right_left)
    lay = _PointLayout(obs, len(T_vehicle_left), P, config.chunk_observations, workers)
    # inlier flags and squared pixel residuals in the layout's order
    st = _StepTwo(lay, (left, right), Rf, tf, config, X, ok, cov, np.zeros(M, dtype=bool), np.zeros(M))
    _run_chunks(lambda c: _refine_chunk(st, c), lay.n_chunks, workers)
    inlier[lay.perm[st.inlier_s]] = True
    n = int(st.inlier_s.sum())
    sq = float(st.sq_px[st.inlier_s].sum())
    X[~ok] = np.nan
    return X, cov, float(np.sqrt(sq / max(n, 1) / 2)), inlier


@dataclass(frozen=True)
class _StepTwo:
    """What every chunk of :func:`refine_points` shares; each chunk writes only its own rows of the arrays."""

    lay: _PointLayout
    cams: tuple[Camera, Camera]
    Rf: np.ndarray
    """(2F, 3, 3) camera-from-vehicle rotations by image key."""
    tf: np.ndarray
    """(2F, 3) their translations."""
    config: PointRefineConfig
    X: np.ndarray
    """(P, 3) the points, refined in place."""
    ok: np.ndarray
    """(P,) bool: the point's start is finite."""
    cov: np.ndarray
    """(P, 3, 3) the covariances, written when a chunk ends."""
    inlier_s: np.ndarray
    """(M,) bool: inlier flags in the layout's order."""
    sq_px: np.ndarray
    """(M,) squared pixel residuals in the layout's order."""


class _Chunk:
    """One chunk of whole points: its ranges, its buffers and its points' gated normal matrices."""

    def __init__(self, st: _StepTwo, c: int) -> None:
        self.lo, self.hi, self.a, self.b = st.lay.chunk(c)
        self.nP = self.b - self.a
        self.loc = st.lay.local[self.lo : self.hi]
        self.Xc = st.X[self.a : self.b]  # a view: the chunk's rows of X are its own
        self.okc = st.ok[self.a : self.b]
        # buffers of the chunk, reused by every pass (fresh large arrays would be page-faulted each time)
        n = self.hi - self.lo
        self.q = np.empty((9, n))
        self.s2 = np.empty(n)
        self.front = np.empty(n, dtype=bool)
        # the gate-weighted normal matrix of each point, kept from the last pass that saw it: its covariance
        self.H_gate = np.zeros((self.nP, 6))


def _refine_chunk(st: _StepTwo, c: int) -> None:
    """Step two of the points of chunk ``c``, start to end: the passes, then their covariances."""
    ch = _Chunk(st, c)
    if ch.hi == ch.lo:
        return
    _iterate(st, ch)
    det, inv, _ = _sym3_solve(ch.H_gate)
    good = ch.okc & _well_posed(det, ch.H_gate)
    st.cov[ch.a : ch.b][good] = inv[good][:, _SYM].reshape(-1, 3, 3)


def _iterate(st: _StepTwo, ch: _Chunk) -> None:
    """The chunk's Gauss-Newton iterations: robust passes, then gated ones, each on the moving points."""
    cfg = st.config
    iterations, robust_iterations = cfg.iterations, cfg.robust_iterations
    nP = ch.nP
    active = ch.okc.copy()
    alive = ch.okc.copy()
    settled = np.zeros(nP, dtype=bool)
    for it in range(iterations + 1):
        if it == robust_iterations:
            # Every point ends on gated passes (its covariance and inlier flags come from them), also
            # one that reached its robust (IRLS) fixed point early and stopped there; not one that
            # settled on its first, already gated, pass.
            active = alive & ~settled
        if not active.any():
            if it < robust_iterations:
                continue
            break
        if it == iterations:  # the last pass only refreshes residuals and covariances of moving points
            _pass(st, ch, active, False)
            break
        first = it == 0 and robust_iterations > 0
        H, g, big = _pass(st, ch, active, it < robust_iterations)
        ia = np.flatnonzero(active)
        det, _, dX = _sym3_solve(H[ia], g[ia])
        good = _well_posed(det, H[ia])
        alive[ia[~good]] = False
        ig = ia[good]
        step = -dX[good]
        ch.Xc[ig] += step
        moving = np.zeros(nP, dtype=bool)
        moving[ig] = np.abs(step).max(axis=1) > cfg.tolerance_m
        if first:
            # A point none of whose observations is beyond ``clean_sigma`` at the start has no outlier
            # to be brought clear of: it skips the rest of the robust phase (the gated passes still
            # give it the same least-squares answer), which then runs on the few that need it.
            moving &= big > 0
            if cfg.settle_m > 0:
                calm = np.zeros(nP, dtype=bool)
                calm[ig] = (big[ig] == 0) & (np.abs(step).max(axis=1) <= cfg.settle_m)
                _settle(st, ch, calm, H)
                settled |= calm
        active = moving


def _pass(st: _StepTwo, ch: _Chunk, active: np.ndarray, robust: bool):
    """One pass over the observations of the ``active`` points: their normal matrices ``H (nP, 6)`` and
    gradients ``g (nP, 3)``, and (robust passes) each point's count of residuals beyond ``clean_sigma``."""
    cfg, lay = st.config, st.lay
    lo, hi, loc, nP = ch.lo, ch.hi, ch.loc, ch.nP
    gate2, clean2 = cfg.outlier_gate**2, cfg.clean_sigma**2
    sel = None if active.all() else np.flatnonzero(active[loc])
    idx = loc if sel is None else np.take(loc, sel)
    n = len(idx)
    qn = ch.q[:, :n]
    _point_terms(lay, st.cams, st.Rf, st.tf, lo, hi, sel, ch.Xc, idx, qn, ch.s2, ch.front)
    s2n, fn = ch.s2[:n], ch.front[:n]
    gate = (s2n < gate2) & fn
    # robust (IRLS) weights bring each point clear of its outliers; then Gauss-Newton on the gated
    # inliers converges quadratically (IRLS weights that move with r only converge linearly)
    w = gate.astype(np.float64)
    big = None
    if robust:
        big = np.bincount(idx, (s2n > clean2) | ~fn, minlength=nP)
        # A point without a residual beyond ``clean_sigma`` has no outlier to be brought clear
        # of: it takes a plain Gauss-Newton step now (and then leaves the robust phase). Its
        # chunk holds all of its observations, so this is decided on all of them.
        dirty = big[idx] > 0
        w[dirty] = robust_weight(s2n[dirty], cfg.loss, cfg.loss_scale)[0] * fn[dirty]
    qn *= w
    Hg = _point_sums(idx, nP, qn)
    H, g = Hg[:, :6], Hg[:, 6:]
    if sel is None:
        pos, sig = slice(lo, hi), lay.sigma[lo:hi]
    else:
        pos = sel + lo
        sig = np.take(lay.sigma, pos)
    st.inlier_s[pos] = gate
    st.sq_px[pos] = s2n * sig * sig
    if not robust:  # gated passes: the gated normal matrix is H itself
        ch.H_gate[active] = H[active]
    return H, g, big


def _settle(st: _StepTwo, ch: _Chunk, calm: np.ndarray, H: np.ndarray) -> None:
    """Converged clean points ``calm``: their gated normal matrix from the first pass (their weights were
    the gate's); residuals and inlier flags at their final position (no Jacobians needed)."""
    lay = st.lay
    gate2 = st.config.outlier_gate**2
    ch.H_gate[calm] = H[calm]
    sel = np.flatnonzero(calm[ch.loc])
    n = len(sel)
    _point_residuals(
        lay, st.cams, st.Rf, st.tf, ch.lo, ch.hi, sel, ch.Xc, np.take(ch.loc, sel), ch.s2, ch.front
    )
    pos = sel + ch.lo
    st.inlier_s[pos] = (ch.s2[:n] < gate2) & ch.front[:n]
    st.sq_px[pos] = ch.s2[:n] * np.take(lay.sigma, pos) ** 2
