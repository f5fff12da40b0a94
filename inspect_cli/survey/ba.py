"""Two-step bundle adjustment (paper section VII): poses with a few thousand points, then every point alone.

Pose convention: ``T_vehicle_left`` (camera to vehicle). A pose increment ``d = [w, rho]`` (rotation vector in
rad, translation in m) is a *left* perturbation in the vehicle frame,
``R <- exp(w) R``, ``t <- exp(w) t + rho``, the same one ``BAProblem.pose_prior_cov`` is expressed in. With the
vehicle origin on the swing axis, a swing-encoder error is then a pure rotation ``w`` about z.

Residuals are in pixels of the distorted image through :meth:`Camera.project` with the analytic Jacobian of the
radtan / equidistant distortion, divided by each measurement's ``sigma_px``; the robust loss acts on that
normalised residual, so its scale is in units of sigma.

Backends of step one (``BAConfig.backend``): ``numpy`` (our own Levenberg-Marquardt with the points eliminated
by the Schur complement; the default, see docs/ba.md for why), ``gtsam`` and ``pycolmap`` (Ceres) in
:mod:`inspect_cli.survey.ba_backends`.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ..camera import Camera
from ..errors import ConvergenceError, DegenerateCaptureError, ParameterError
from ..geometry import from_rotvec, invert, make_T, rotvec, skew, so3_left_jacobian_inv
from .types import BAProblem, BAResult, Observations

log = logging.getLogger(__name__)

BACKENDS = ("numpy", "gtsam", "pycolmap")
LOSSES = ("huber", "cauchy", "none")


@dataclass(frozen=True)
class BAConfig:
    """Settings of both steps of the bundle adjustment."""

    backend: str = "numpy"
    """Step-one (and full BA) solver: ``numpy`` (Schur-complement LM, default), ``gtsam`` or ``pycolmap``."""
    loss: str = "cauchy"
    """Robust loss on the sigma-normalised residual: ``cauchy``, ``huber`` or ``none``. Cauchy gives gross
    mismatches (tens of sigma) almost no weight, where Huber still lets each pull with ``loss_scale`` sigma."""
    loss_scale: float = 2.0
    """Where the robust loss departs from least squares, in units of each measurement's sigma_px."""
    outlier_gate: float = 5.0
    """An observation whose final normalised residual exceeds this is reported as an outlier (and left out of
    the point covariances); chi-square with 2 DoF exceeds 5^2 with probability 4e-6."""
    max_iterations: int = 15
    """Levenberg-Marquardt iterations of step one / full BA."""
    robust_iterations: int = 5
    """Step-one iterations with robust IRLS weights; after them the observations within ``outlier_gate``
    are kept and solved by plain least squares (quadratic convergence). Step two does the same after
    ``point_robust_iterations`` (:func:`refine_points`)."""
    point_iterations: int = 6
    """Gauss-Newton iterations of step two (point-only)."""
    point_robust_iterations: int = 4
    """Step-two iterations with robust IRLS weights before the gated least squares. Fewer leave points
    with two gross outliers among six views inside the gate (2: 1.6 % of inliers lost and a 12 cm
    elevation standard deviation on the benchmark's dense points; 4: 0.07 % and 4 cm)."""
    pose_points: int = 4000
    """Points sampled for step one of the two-step BA (the paper: thousands suffice)."""
    min_views: int = 3
    """A point needs observations in at least this many frames to be sampled for step one."""
    function_tolerance: float = 1e-5
    """Step one stops when the relative decrease of the cost falls below this."""
    step_tolerance: float = 1e-8
    """... or when the largest pose update is below this (rad / m)."""
    point_tolerance_m: float = 1e-5
    """Step two stops refining a point once its update is below this."""
    chunk_observations: int = 2_000_000
    """Observations processed at once (bounds the memory of the vectorised steps)."""
    seed: int = 0
    """Seed of the step-one point sampling."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ParameterError(f"BA backend '{self.backend}' is not one of {BACKENDS} (--ba-backend)")
        if self.loss not in LOSSES:
            raise ParameterError(f"robust loss '{self.loss}' is not one of {LOSSES}")
        if self.loss_scale <= 0 or self.outlier_gate <= 0:
            raise ParameterError("loss_scale and outlier_gate must be positive")


# --------------------------------------------------------------------------------------------------- priors


def pose_delta(T: np.ndarray, T0: np.ndarray) -> np.ndarray:
    """Left-perturbation coordinates ``(..., 6)`` [rotvec, translation] of ``T`` relative to ``T0``.

    ``T = make_T(exp(w), rho) @ T0``: ``w = log(R R0^T)``, ``rho = t - exp(w) t0``.
    """
    dR = T[..., :3, :3] @ np.swapaxes(T0[..., :3, :3], -1, -2)
    w = rotvec(dR.reshape(-1, 3, 3)).reshape(dR.shape[:-2] + (3,))
    rho = T[..., :3, 3] - np.einsum("...ij,...j->...i", dR, T0[..., :3, 3])
    return np.concatenate([w, rho], axis=-1)


def apply_delta(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``make_T(exp(w), rho) @ T`` for stacks ``T (F, 4, 4)``, ``d (F, 6)``."""
    return make_T(from_rotvec(d[:, :3]), d[:, 3:]) @ T


def settle_gauge(
    T: np.ndarray, X: np.ndarray, T0: np.ndarray, prior_cov: np.ndarray, iterations: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Move the whole reconstruction rigidly to where the pose priors put it.

    A rigid motion of every pose and point together leaves every reprojection unchanged: only the
    joint-reading priors fix it, and weakly (2 deg per swing reading, 0.17 deg for the mean of 140),
    so Levenberg-Marquardt, whose steps are sized by the images, stops long before it has travelled
    along that direction (measured: 0.55 deg of yaw left on crater-slope, where the same priors put
    the true relative poses 0.19 deg off). This solves that 6-parameter problem on its own: Gauss-Newton on a common left
    perturbation ``G`` of all poses, ``T_k <- G T_k``, ``X <- G X``, minimising the prior cost.
    """
    info = np.linalg.inv(prior_cov)
    T = np.array(T, dtype=np.float64, copy=True)
    X = np.array(X, dtype=np.float64, copy=True)
    for _ in range(iterations):
        e, J, _ = _prior_terms(T, T0, info)
        JtL = np.swapaxes(J, 1, 2) @ info
        H = np.einsum("fij,fjk->ik", JtL, J)
        g = np.einsum("fij,fj->i", JtL, e)
        xi = -np.linalg.solve(H, g)
        G = make_T(from_rotvec(xi[:3][None])[0], xi[3:])
        T = G @ T
        X = X @ G[:3, :3].T + G[:3, 3]
        if np.abs(xi).max() < 1e-12:
            break
    return T, X


def pose_prior_covariance(
    rig,
    joints_readings_deg: np.ndarray,
    sigmas_deg: tuple[float, float, float, float] = (2.0, 0.1, 0.1, 0.1),
    floor_deg: float = 0.05,
    floor_m: float = 0.002,
    step_deg: float = 1e-3,
) -> np.ndarray:
    """Covariance ``(F, 6, 6)`` of each frame's left-camera pose from the joint sensors' accuracies.

    Parameters
    ----------
    rig : Rig
        Calibrated rig (kinematic chain and ``T_boom_left``).
    joints_readings_deg : (F, 4) array
        Swing, boom, stick and bucket readings per frame, degrees.
    sigmas_deg : 4 floats
        1-sigma of each reading (the paper: swing encoder 2 deg, boom IMU 0.1 deg).
    floor_deg, floor_m : float
        Isotropic floor added to the rotation / translation (boom vibration, mount play), so the
        covariance is never singular; the stick and bucket do not move the camera at all.
    step_deg : float
        Central-difference step of the numerical Jacobian.

    Returns
    -------
    (F, 6, 6) array
        Covariance of the left perturbation [rotation vector (rad), translation (m)] of ``T_vehicle_left``
        (see :func:`pose_delta`).
    """
    from ..kinematics import T_vehicle_sensor, joints_from_readings

    r = np.atleast_2d(np.asarray(joints_readings_deg, dtype=np.float64))
    if r.shape[-1] != 4:
        raise ParameterError(f"joint readings must be (F, 4) [swing, boom, stick, bucket], got {r.shape}")

    def pose(rd: np.ndarray) -> np.ndarray:
        return T_vehicle_sensor(rig, joints_from_readings(rig, *rd.T), "left")

    T0 = pose(r)
    J = np.zeros((len(r), 6, 4))
    for j in range(4):  # four joints, each evaluated for every frame at once
        e = np.zeros(4)
        e[j] = step_deg
        J[:, :, j] = (pose_delta(pose(r + e), T0) - pose_delta(pose(r - e), T0)) / (2 * step_deg)
    s2 = np.asarray(sigmas_deg, dtype=np.float64) ** 2
    cov = np.einsum("fij,j,fkj->fik", J, s2, J)
    cov += np.diag(np.r_[np.full(3, np.radians(floor_deg) ** 2), np.full(3, floor_m**2)])
    return cov


def _prior_terms(
    T: np.ndarray, T0: np.ndarray, info: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual ``e (F,6)``, Jacobian ``(F,6,6)`` wrt the left perturbation, and cost of the pose priors."""
    e = pose_delta(T, T0)
    J = np.zeros((len(T), 6, 6))
    J[:, :3, :3] = so3_left_jacobian_inv(e[:, :3])
    J[:, 3:, :3] = -skew(e[:, 3:])
    J[:, 3:, 3:] = np.eye(3)
    cost = float(np.einsum("fi,fij,fj->", e, info, e))
    return e, J, cost


def camera_from_vehicle(
    T_vehicle_left: np.ndarray, T_right_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotations ``(F, 2, 3, 3)`` and translations ``(F, 2, 3)`` mapping vehicle points into [left, right]."""
    T_left_vehicle = invert(T_vehicle_left)
    T = np.stack([T_left_vehicle, T_right_left @ T_left_vehicle], axis=1)
    return T[..., :3, :3], T[..., :3, 3]


def _robust_weight(s: np.ndarray, loss: str, k: float) -> tuple[np.ndarray, np.ndarray]:
    """IRLS weight ``rho'(s)`` and cost ``rho(s)`` of squared normalised residuals ``s``."""
    if loss == "none":
        return np.ones_like(s), s
    if loss == "huber":
        r = np.sqrt(s)
        inl = r <= k
        return np.where(inl, 1.0, k / np.maximum(r, 1e-300)), np.where(inl, s, 2 * k * r - k * k)
    k2 = k * k
    return 1.0 / (1.0 + s / k2), k2 * np.log1p(s / k2)


class _Residuals:
    """Vectorised residuals and Jacobians of a set of observations (one chunk).

    The observations are held sorted by image (camera, then frame) so that each image's points are
    transformed by one 3x3 product and each camera's projection runs on a contiguous slice; ``perm``
    maps back to the order given (``self.x[i]`` is ``given.x[perm[i]]``).
    """

    def __init__(
        self, left: Camera, right: Camera, obs: Observations, n_frames: int, perm: np.ndarray | None = None
    ):
        self.cams = (left, right)
        self.n_frames = n_frames
        key = obs.camera.astype(np.int64) * n_frames + obs.frame
        self.perm = np.argsort(key, kind="stable") if perm is None else perm
        self.key = key[self.perm]
        self.point = obs.point[self.perm]
        self.uv = obs.uv_px[self.perm]
        self.isig = 1.0 / obs.sigma_px[self.perm]
        self.bounds = np.searchsorted(self.key, np.arange(2 * n_frames + 1))

    def subset(self, m: np.ndarray) -> _Residuals:
        """The observations where ``m`` (in this object's order) is true, still sorted."""
        out = object.__new__(_Residuals)
        out.cams, out.n_frames = self.cams, self.n_frames
        out.perm, out.key, out.point, out.uv, out.isig = (
            self.perm[m],
            self.key[m],
            self.point[m],
            self.uv[m],
            self.isig[m],
        )
        out.bounds = np.searchsorted(out.key, np.arange(2 * self.n_frames + 1))
        return out

    def evaluate(self, R_cv, t_cv, X_obs, jacobians: bool):
        """Normalised residuals ``(N, 2)``, in-front mask and (optionally) d r / d X ``(N, 2, 3)``."""
        Rf = np.swapaxes(R_cv, 0, 1).reshape(-1, 3, 3)  # image index = camera * F + frame
        tf = np.swapaxes(t_cv, 0, 1).reshape(-1, 3)
        b = self.bounds
        n = len(X_obs)
        p = np.empty((n, 3))
        busy = np.flatnonzero(b[1:] > b[:-1])
        for i in busy:  # one product per image, not per point
            p[b[i] : b[i + 1]] = X_obs[b[i] : b[i + 1]] @ Rf[i].T + tf[i]
        uv = np.empty((n, 2))
        J = np.empty((n, 2, 3)) if jacobians else None
        front = np.empty(n, dtype=bool)
        for c, cam in enumerate(self.cams):
            lo, hi = b[c * self.n_frames], b[(c + 1) * self.n_frames]
            if hi > lo:
                u, Jc, f = cam.project_jacobian(p[lo:hi])
                uv[lo:hi], front[lo:hi] = u, f
                if jacobians:
                    J[lo:hi] = Jc
        r = (uv - self.uv) * self.isig[:, None]
        if not jacobians:
            return r, front, None
        for i in busy:
            J[b[i] : b[i + 1]] = J[b[i] : b[i + 1]] @ Rf[i]
        J *= self.isig[:, None, None]
        return r, front, J


# ----------------------------------------------------------------------------------------- triangulation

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


def _resolve_workers(workers: int | None, n_obs: int | None = None) -> int:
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
    workers = _resolve_workers(workers, len(obs))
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
    iterations: int = 6,
    loss: str = "cauchy",
    loss_scale: float = 2.0,
    outlier_gate: float = 5.0,
    tolerance_m: float = 1e-5,
    chunk: int = 2_000_000,
    robust_iterations: int = 4,
    clean_sigma: float = 3.0,
    workers: int | None = None,
    settle_m: float = 2e-3,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Point-only bundle adjustment: poses fixed, every point refined alone (step two).

    An independent 3-parameter Gauss-Newton per point, the first ``robust_iterations`` with robust (IRLS)
    weights, then on the observations within ``outlier_gate`` (plain least squares, quadratic convergence,
    and the same observations the covariance is computed from): each observation's
    2x3 Jacobian (analytic, through the distortion) is turned into its point's 3x3 normal matrix and
    gradient by ``np.bincount`` over the observations, and all 3x3 systems are solved in closed form.
    Points whose update falls below ``tolerance_m`` stop iterating. The points are split into chunks of
    whole points (``chunk`` observations at most); each chunk is a complete problem, iterated start to
    end by one of ``workers`` threads.

    Parameters
    ----------
    left, right : Camera
    T_vehicle_left : (F, 4, 4) array
        Refined (fixed) left-camera poses.
    T_right_left : (4, 4) array
    obs : Observations
    points_init : (P, 3) array
        Start (e.g. from :func:`triangulate`); NaN rows are left NaN.
    iterations : int
    loss, loss_scale : robust loss on the sigma-normalised residual (see :class:`BAConfig`).
    outlier_gate : float
        Final normalised residual above which an observation is an outlier.
    tolerance_m : float
    chunk : int
        Observations processed at once (at most; a chunk holds whole points).
    clean_sigma : float
        Points whose every normalised residual is below this after the first robust pass leave the
        robust phase early (they have no outlier); the rest continue it.
    workers : int, optional
        Threads over the chunks (default: the machine's cores, at most 4; one below 200 k
        observations); 1 runs in the caller's thread.
    settle_m : float
        A clean point (see ``clean_sigma``) whose first step is below this has converged: Gauss-Newton
        from the triangulated start converges quadratically, its next step about 0.35 step^2 / m
        (measured: under 2 um after a first step of 2 mm, against ``tolerance_m`` 10 um), so it is not
        evaluated again. Its covariance comes from the first pass (2 mm from the end: a relative change
        of ~1e-3); its residuals, inlier flags and RMS share are evaluated at its final position
        (projection only, no Jacobian). 0 evaluates every point again after the robust phase.

    Returns
    -------
    points : (P, 3) array
    cov : (P, 3, 3) array
        Inverse of each point's normal matrix over its inlier observations (pixel residuals weighted by
        ``1 / sigma_px^2``), i.e. the covariance of the point given fixed poses. NaN if under-determined.
    rms_px : float
        RMS of the inlier pixel residuals.
    inlier : (M,) bool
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
    workers = _resolve_workers(workers, len(obs))
    Rf, tf = _image_transforms(T_vehicle_left, T_right_left)
    lay = _PointLayout(obs, len(T_vehicle_left), P, chunk, workers)
    cams = (left, right)
    inlier_s = np.zeros(M, dtype=bool)  # in the layout's order
    sq_px = np.zeros(M)
    gate2, clean2 = outlier_gate**2, clean_sigma**2

    def work(c: int) -> None:
        lo, hi, a, b = lay.chunk(c)
        if hi == lo:
            return
        nP = b - a
        loc = lay.local[lo:hi]
        Xc = X[a:b]  # a view: the chunk's rows of X are its own
        okc = ok[a:b]
        # buffers of the chunk, reused by every pass (fresh large arrays would be page-faulted each time)
        q = np.empty((9, hi - lo))
        s2 = np.empty(hi - lo)
        front = np.empty(hi - lo, dtype=bool)
        # the gate-weighted normal matrix of each point, kept from the last pass that saw it: its covariance
        H_gate = np.zeros((nP, 6))

        def one_pass(active: np.ndarray, robust: bool):
            sel = None if active.all() else np.flatnonzero(active[loc])
            idx = loc if sel is None else np.take(loc, sel)
            n = len(idx)
            qn = q[:, :n]
            _point_terms(lay, cams, Rf, tf, lo, hi, sel, Xc, idx, qn, s2, front)
            s2n, fn = s2[:n], front[:n]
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
                w[dirty] = _robust_weight(s2n[dirty], loss, loss_scale)[0] * fn[dirty]
            qn *= w
            Hg = _point_sums(idx, nP, qn)
            H, g = Hg[:, :6], Hg[:, 6:]
            if sel is None:
                pos, sig = slice(lo, hi), lay.sigma[lo:hi]
            else:
                pos = sel + lo
                sig = np.take(lay.sigma, pos)
            inlier_s[pos] = gate
            sq_px[pos] = s2n * sig * sig
            if not robust:  # gated passes: the gated normal matrix is H itself
                H_gate[active] = H[active]
            return H, g, big

        def settle(calm: np.ndarray, H: np.ndarray) -> None:
            # converged clean points: gated normal matrix from the first pass (their weights were the
            # gate's); residuals and inlier flags at their final position (no Jacobians needed)
            H_gate[calm] = H[calm]
            sel = np.flatnonzero(calm[loc])
            n = len(sel)
            _point_residuals(lay, cams, Rf, tf, lo, hi, sel, Xc, np.take(loc, sel), s2, front)
            pos = sel + lo
            inlier_s[pos] = (s2[:n] < gate2) & front[:n]
            sq_px[pos] = s2[:n] * np.take(lay.sigma, pos) ** 2

        active = okc.copy()
        alive = okc.copy()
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
                one_pass(active, False)
                break
            first = it == 0 and robust_iterations > 0
            H, g, big = one_pass(active, it < robust_iterations)
            ia = np.flatnonzero(active)
            det, _, dX = _sym3_solve(H[ia], g[ia])
            good = _well_posed(det, H[ia])
            alive[ia[~good]] = False
            ig = ia[good]
            step = -dX[good]
            Xc[ig] += step
            moving = np.zeros(nP, dtype=bool)
            moving[ig] = np.abs(step).max(axis=1) > tolerance_m
            if first:
                # A point none of whose observations is beyond ``clean_sigma`` at the start has no outlier
                # to be brought clear of: it skips the rest of the robust phase (the gated passes still
                # give it the same least-squares answer), which then runs on the few that need it.
                moving &= big > 0
                if settle_m > 0:
                    calm = np.zeros(nP, dtype=bool)
                    calm[ig] = (big[ig] == 0) & (np.abs(step).max(axis=1) <= settle_m)
                    settle(calm, H)
                    settled |= calm
            active = moving
        det, inv, _ = _sym3_solve(H_gate)
        good = okc & _well_posed(det, H_gate)
        cov[a:b][good] = inv[good][:, _SYM].reshape(-1, 3, 3)

    _run_chunks(work, lay.n_chunks, workers)
    inlier[lay.perm[inlier_s]] = True
    n = int(inlier_s.sum())
    sq = float(sq_px[inlier_s].sum())
    X[~ok] = np.nan
    return X, cov, float(np.sqrt(sq / max(n, 1) / 2)), inlier


# ------------------------------------------------------------------------------------------ step one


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


def _outer2(wJ: np.ndarray, J: np.ndarray) -> np.ndarray:
    """``(wJ)^T J`` for stacks of 2-row Jacobians ``(n, 2, k)`` -> ``(n, k, k)``."""
    return np.swapaxes(wJ, 1, 2) @ J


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
    res = [_Residuals(left, right, o.subset(c[1]), F) for c in chunks]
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
                rho = _robust_weight(s2, cfg.loss, cfg.loss_scale)[1]
                total += float(np.where(front, rho, 4 * cfg.outlier_gate**2).sum())
            else:
                total += float(np.where(front, s2, 4 * cfg.outlier_gate**2)[gated[ci]].sum())
        return total + _prior_terms(T, T_init, info)[2]

    def weights(ci: int, r: np.ndarray, front: np.ndarray) -> np.ndarray:
        if gated is None:
            return _robust_weight(np.einsum("ni,ni->n", r, r), cfg.loss, cfg.loss_scale)[0] * front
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
        e, Jpr, _ = _prior_terms(T, T_init, info)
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
    rs = _Residuals(left, right, obs, len(T))
    r, front, _ = rs.evaluate(R_cv, t_cv, np.nan_to_num(X[rs.point]), False)
    s = np.einsum("ni,ni->n", r, r)
    inl_s = front & (s < cfg.outlier_gate**2) & np.all(np.isfinite(X[rs.point]), axis=1)
    r_px = r / rs.isig[:, None]
    inl = np.zeros(len(obs), dtype=bool)
    inl[rs.perm[inl_s]] = True
    r_px = r_px[inl_s if gated else front & np.all(np.isfinite(r_px), axis=1)]
    return float(np.sqrt(np.mean(r_px**2))) if r_px.size else float("nan"), inl


def _check(problem: BAProblem) -> None:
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
    _check(problem)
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
        from . import ba_backends

        T, X = ba_backends.solve(config.backend, problem, X0, o, config)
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


def _subproblem(problem: BAProblem, pts: np.ndarray) -> tuple[BAProblem, np.ndarray]:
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
    _check(problem)
    F = len(problem.T_vehicle_left_init)
    if pose_points is None:
        pose_points = sample_pose_points(problem.obs, config.pose_points, F, config.min_views, config.seed)
    sub, _ = _subproblem(problem, np.asarray(pose_points))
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
    )
    t1 = time.perf_counter()
    X, cov, rms, inlier = refine_points(
        problem.left,
        problem.right,
        r1.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        X0,
        config.point_iterations,
        config.loss,
        config.loss_scale,
        config.outlier_gate,
        config.point_tolerance_m,
        config.chunk_observations,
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
            "triangulate": t1 - t0,
            "points": t2 - t1,
            "total": r1.seconds["poses"] + t2 - t0,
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
    _check(problem)
    F = len(problem.T_vehicle_left_init)
    t0 = time.perf_counter()
    if pose_points is None:
        pose_points = sample_pose_points(problem.obs, config.pose_points, F, config.min_views, config.seed)
    sub, _ = _subproblem(problem, np.asarray(pose_points))
    r1 = bundle_adjust_poses(sub, config)
    X0, _ = triangulate(
        problem.left,
        problem.right,
        r1.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        len(problem.points_init),
        config.chunk_observations,
    )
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
    X, cov, rms, inlier = refine_points(
        problem.left,
        problem.right,
        r.T_vehicle_left,
        problem.T_right_left,
        problem.obs,
        r.points,
        0,
        config.loss,
        config.loss_scale,
        config.outlier_gate,
        config.point_tolerance_m,
        config.chunk_observations,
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
