"""Reprojection residuals of the stereo pair, shared by both steps.

Residuals are in pixels of the distorted image (:meth:`Camera.project_jacobian`), divided by each
measurement's ``sigma_px``; the robust loss acts on that normalised residual, so its scale is in units of
sigma.
"""

from __future__ import annotations

import numpy as np

from ...camera import Camera
from ...geometry import invert
from ..types import Observations


def camera_from_vehicle(
    T_vehicle_left: np.ndarray, T_right_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotations ``(F, 2, 3, 3)`` and translations ``(F, 2, 3)`` mapping vehicle points into [left, right]."""
    T_left_vehicle = invert(T_vehicle_left)
    T = np.stack([T_left_vehicle, T_right_left @ T_left_vehicle], axis=1)
    return T[..., :3, :3], T[..., :3, 3]


def robust_weight(s: np.ndarray, loss: str, k: float) -> tuple[np.ndarray, np.ndarray]:
    """IRLS weight ``rho'(s)`` and cost ``rho(s)`` of squared normalised residuals ``s``."""
    if loss == "none":
        return np.ones_like(s), s
    if loss == "huber":
        r = np.sqrt(s)
        inl = r <= k
        return np.where(inl, 1.0, k / np.maximum(r, 1e-300)), np.where(inl, s, 2 * k * r - k * k)
    k2 = k * k
    return 1.0 / (1.0 + s / k2), k2 * np.log1p(s / k2)


class Residuals:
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

    def subset(self, m: np.ndarray) -> Residuals:
        """The observations where ``m`` (in this object's order) is true, still sorted."""
        out = object.__new__(Residuals)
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
