"""The prior-seeded initial guess: where a feature lands in another image, and with what affine warp.

A feature's ray is intersected with the prior surface (``PriorSurface.intersect``), the point is
projected into the other image for the predicted position, and the local tangent plane of the prior
gives the predicted affine ``A`` (the homography of that plane, linearised by projecting two nearby
rays through it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ...camera import Camera
from ...errors import InputDataError
from ...geometry import invert
from ...io.dem import Dem, Grid

EDGE_PAD_CELLS = 2
"""The prior surface extends this many cells beyond the prior DEM, at its edge cells' heights."""


class PriorSurface:
    """A DEM used as the prior terrain surface: heights, ray intersections and local tangent planes."""

    def __init__(self, dem: Dem) -> None:
        z = _holes_filled(np.asarray(dem.elevation, dtype=np.float64).copy())
        # Edge cells repeated outward: heights and slopes then exist up to the prior's own border and
        # a little beyond (otherwise the outer half cell had no height and the outer cell and a half
        # no slope, and the rays there found no surface: 7 % of the dense patches of a standard
        # sweep, the whole strip of ROI nearest the machine). Only initial guesses come from it.
        pad = EDGE_PAD_CELLS
        z = np.pad(z, pad, mode="edge")
        g = dem.grid
        self.dem = dem
        self.grid = Grid(
            g.x0_m - pad * g.cell_m, g.y0_m - pad * g.cell_m, g.cell_m, g.nx + 2 * pad, g.ny + 2 * pad
        )
        self.z = z
        self._hzg = _heights_and_slopes(z, self.grid.cell_m)

    def _sample(self, x: np.ndarray, y: np.ndarray, bands: slice) -> np.ndarray:
        """Bilinear interpolation of bands ``[h, dh/dx, dh/dy][bands]`` at points, (N, k); NaN off the grid."""
        # NaN coordinates (rays that missed) are moved off the grid, where the result is NaN.
        x = np.where(np.isfinite(x), x, -1e9)
        y = np.where(np.isfinite(y), y, -1e9)
        return self.grid.sample(self._hzg[..., bands], x, y)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._sample(np.asarray(x, float), np.asarray(y, float), slice(0, 1))[..., 0]

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self._sample(np.asarray(x, float), np.asarray(y, float), slice(1, 3))
        return v[..., 0], v[..., 1]

    def intersect(
        self, origin: np.ndarray, direction: np.ndarray, iterations: int = 30
    ) -> tuple[np.ndarray, np.ndarray]:
        """First crossing of rays ``origin + t direction`` (both (N, 3), vehicle frame) with the surface.

        Newton on f(t) = z(t) - h(x(t), y(t)) with the local slope, started at the ray's crossing of
        the mean elevation; returns points (N, 3) and a mask of rays that converged inside the grid.
        """
        o = np.asarray(origin, float)
        d = np.asarray(direction, float)
        if o.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros(0, bool)
        z0 = float(np.nanmedian(self.z))
        t = (z0 - o[:, 2]) / np.where(np.abs(d[:, 2]) > 1e-9, d[:, 2], -1e-9)
        t = np.maximum(t, 0.1)
        for _ in range(iterations):
            p = o + t[:, None] * d
            hzg = self._sample(p[:, 0], p[:, 1], slice(0, 3))
            f = p[:, 2] - hzg[:, 0]
            df = d[:, 2] - hzg[:, 1] * d[:, 0] - hzg[:, 2] * d[:, 1]
            df = np.where(np.abs(df) > 1e-3, df, np.sign(df) * 1e-3 + (df == 0) * -1e-3)
            step = np.clip(-f / df, -1.0, 1.0)
            step = np.where(np.isfinite(step), step, 0.0)
            t = np.maximum(t + step, 0.05)
            if np.nanmax(np.abs(step)) < 1e-6:
                break
        p = o + t[:, None] * d
        f = p[:, 2] - self.height(p[:, 0], p[:, 1])
        ok = np.isfinite(f) & (np.abs(f) < 1e-3)
        return p, ok

    def normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        gx, gy = self.gradient(x, y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def _holes_filled(z: np.ndarray) -> np.ndarray:
    """Heights ``z`` (ny, nx) with every NaN cell given its nearest valid cell's height."""
    bad = ~np.isfinite(z)
    if bad.all():
        raise InputDataError("prior DEM has no valid elevation (band 'elevation' is all NaN)")
    if not bad.any():
        return z
    # Holes get the nearest valid cell, so a ray through a hole still meets a plausible surface.
    # (OpenCV's labelled distance transform: every cell gets the label of its nearest valid
    # cell, the valid cells numbered in row-major order.)
    _, lab = cv2.distanceTransformWithLabels(
        bad.astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    rows, cols = np.nonzero(~bad)
    return z[rows[lab - 1], cols[lab - 1]]


def _heights_and_slopes(z: np.ndarray, cell_m: float) -> np.ndarray:
    """``(ny, nx, 3)`` bands [h, dh/dx, dh/dy] of the grid of heights ``z``; NaN slopes on its border.

    The slope is the central difference over one cell either side of the point. Bilinear interpolation
    is linear in the grid values, so that difference of two interpolated heights is the interpolation
    of the grid of central differences: heights and both slopes then come from one set of weights (five
    interpolations per Newton step became one). NaN where the difference would reach off the grid, as
    the two heights would.
    """
    e = cell_m
    hzg = np.full(z.shape + (3,), np.nan)
    hzg[..., 0] = z
    hzg[:, 1:-1, 1] = (z[:, 2:] - z[:, :-2]) / (2 * e)
    # rows run towards -y
    hzg[1:-1, :, 2] = (z[:-2, :] - z[2:, :]) / (2 * e)
    return hzg


def rays_vehicle(cam: Camera, T_vehicle_cam: np.ndarray, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and unit directions (N, 3) in the vehicle frame through pixels ``uv_px``; one pose or (N, 4, 4)."""
    xy = cam.undistort_normalized(uv_px)
    d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    T = np.asarray(T_vehicle_cam)
    if T.ndim == 2:
        return np.broadcast_to(T[:3, 3], d_cam.shape).copy(), d_cam @ T[:3, :3].T
    return T[:, :3, 3].copy(), np.einsum("nij,nj->ni", T[:, :3, :3], d_cam)


def project_vehicle(
    cam: Camera, T_vehicle_cam: np.ndarray, p_vehicle: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project vehicle-frame points (N, 3) into a camera at pose ``T_vehicle_cam`` (one (4, 4) or (N, 4, 4))."""
    T = invert(np.asarray(T_vehicle_cam))
    if T.ndim == 2:
        p_cam = p_vehicle @ T[:3, :3].T + T[:3, 3]
    else:
        p_cam = np.einsum("nij,nj->ni", T[:, :3, :3], p_vehicle) + T[:, :3, 3]
    uv, front = cam.project(p_cam)
    return uv, front


@dataclass(frozen=True)
class RefRays:
    """Rays of reference features and of their +-step neighbours, cast once and reused for every target."""

    origin: np.ndarray
    """(N, 3) camera centre (vehicle frame)."""
    d: np.ndarray
    """(5, N, 3) unit directions through uv, uv + (s, 0), uv - (s, 0), uv + (0, s), uv - (0, s)."""
    step_px: float


def ref_rays(cam: Camera, T_vehicle_cam: np.ndarray, uv: np.ndarray, step_px: float = 2.0) -> RefRays:
    offs = np.array([[0, 0], [step_px, 0], [-step_px, 0], [0, step_px], [0, -step_px]], float)
    n = uv.shape[0]
    o, d = rays_vehicle(cam, T_vehicle_cam, (uv[None] + offs[:, None]).reshape(-1, 2))
    return RefRays(o[:n], d.reshape(5, n, 3), step_px)


@dataclass(frozen=True)
class TangentPoints:
    """What a prediction needs that does not depend on the target: for each reference feature, its
    point on the prior and where the rays of its +-step neighbours meet the prior's tangent plane there."""

    q: np.ndarray
    """(5, N, 3) vehicle-frame points: the feature's, then those of the rays in ``RefRays.d[1:]``."""
    ok: np.ndarray
    """(N,) bool: the ray met the prior."""
    step_px: float


def tangent_points(surface: PriorSurface, rays: RefRays, points: np.ndarray | None = None) -> TangentPoints:
    """Intersect the features' rays with the prior (or take ``points`` (N, 3)) and their neighbours'
    rays with the prior's tangent plane there; computed once per keyframe, reused for every target."""
    o = rays.origin
    if points is None:
        points, ok = surface.intersect(o, rays.d[0])
    else:
        ok = np.all(np.isfinite(points), axis=1)
    n = surface.normal(points[:, 0], points[:, 1])
    n = np.where(np.isfinite(n), n, [0.0, 0.0, 1.0])
    t = np.einsum("ni,ni->n", points - o, n)[None] / np.einsum("kni,ni->kn", rays.d[1:], n)
    q = np.concatenate([points[None], o[None] + t[..., None] * rays.d[1:]], axis=0)
    return TangentPoints(q, ok, rays.step_px)


def predict_tangent(
    tp: TangentPoints, cam_tgt: Camera, T_vehicle_tgt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted position (N, 2), affine warp (N, 2, 2) and validity (N,) of the features in a target.

    All five points are projected in one call; central differences of the four neighbours give the
    2x2 affine (the plane-induced homography linearised at the feature, lens distortion included).
    """
    N = tp.q.shape[1]
    uv_all, front = project_vehicle(cam_tgt, T_vehicle_tgt, tp.q.reshape(-1, 3))
    uv_all = uv_all.reshape(5, N, 2)
    ok = tp.ok & front.reshape(5, N).all(axis=0)
    A = np.empty((N, 2, 2))
    A[:, :, 0] = (uv_all[1] - uv_all[2]) / (2 * tp.step_px)
    A[:, :, 1] = (uv_all[3] - uv_all[4]) / (2 * tp.step_px)
    uv_t = uv_all[0]
    ok &= np.all(np.isfinite(uv_t), axis=1) & np.all(np.isfinite(A.reshape(-1, 4)), axis=1)
    return uv_t, A, ok


def predict(
    surface: PriorSurface,
    rays: RefRays,
    cam_tgt: Camera,
    T_vehicle_tgt: np.ndarray,
    points: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Predicted position and affine warp of reference features in a target image, from the prior.

    Each feature's ray is intersected with the prior (or ``points`` (N, 3) are used when given), the
    prior's tangent plane there is taken as the local surface, and the rays through ``uv +- step``
    are intersected with that plane and projected into the target (``tangent_points`` then
    ``predict_tangent``; a caller with many targets computes the first once).

    Returns
    -------
    uv_tgt : (N, 2) predicted position in the target.
    A : (N, 2, 2) predicted affine from reference offsets to target offsets.
    points : (N, 3) the prior points (vehicle frame).
    ok : (N,) bool, ray met the prior and the point is in front of the target camera.
    """
    tp = tangent_points(surface, rays, points)
    uv_t, A, ok = predict_tangent(tp, cam_tgt, T_vehicle_tgt)
    return uv_t, A, tp.q[0], ok
