"""Features and batched affine KLT tracking seeded by the LiDAR prior (paper section VII).

- FAST corners with grid bucketing: the highest-scoring few per cell, so the pose step sees the
  whole image rather than the most textured corner of it.
- Affine KLT: each patch is warped into the target image by ``x_tgt = c + A o`` (``o`` the
  template offset, ``A`` 2x2) with gain/bias ``I(W(o)) ~ alpha T(o) + beta``; Gauss-Newton in the
  forward-compositional form over an image pyramid. All patches are solved at once: one
  ``cv2.remap`` per pyramid level and iteration samples every warped patch (with a one-pixel
  border, so that the gradients are taken inside the warped patch by central differences), every
  8x8 normal matrix is built from gradient-product patches times one fixed matrix of patch-offset
  monomials, and ``np.linalg.solve`` solves the whole (N, 8, 8) stack.
- The initial guess comes from the prior: a feature's ray is intersected with the prior surface
  (``PriorSurface.intersect``), the point is projected into the other image for the predicted
  position, and the local tangent plane of the prior gives the predicted affine ``A`` (the
  homography of that plane, linearised by projecting two nearby rays through it).
- Bad tracks are rejected by a forward-backward check and a normalised cross-correlation threshold.

Pixel convention: pixel (0, 0) is the centre of the top-left pixel; pyramid level ``l`` maps a
level-0 position ``x`` to ``(x + 0.5) / 2**l - 0.5``.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..geometry import invert
from ..io.dem import Dem, Grid

EDGE_PAD_CELLS = 2
"""The prior surface extends this many cells beyond the prior DEM, at its edge cells' heights."""

REMAP_MAX_ROWS = 32000
"""cv2.remap refuses maps with 32,767 rows or more; batched maps are folded below this."""


# --------------------------------------------------------------------------------------------
# Features


def detect_fast(
    img: np.ndarray,
    n_max: int = 500,
    grid: tuple[int, int] = (8, 12),
    threshold: int = 10,
    border_px: int = 12,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """FAST corners spread over the image by grid bucketing.

    Parameters
    ----------
    img : (H, W) uint8 image.
    n_max : total number of corners wanted; each of the ``grid`` cells keeps its best ``n_max / cells``.
    grid : rows and columns of the bucketing grid.
    threshold : FAST intensity threshold (grey levels).
    border_px : corners closer than this to the image edge are dropped (the patch must fit).
    mask : optional (H, W) bool, corners only where True.

    Returns
    -------
    uv_px : (N, 2) float64 corner positions, best first within each cell.
    score : (N,) FAST response.
    """
    fast = cv2.FastFeatureDetector_create(threshold=int(threshold), nonmaxSuppression=True)
    kps = fast.detect(img, None)
    if not kps:
        return np.zeros((0, 2)), np.zeros(0)
    # ~5,000 corners per image: OpenCV's converter and a C-level map instead of list comprehensions
    # (5 ms per image)
    uv = cv2.KeyPoint_convert(kps).astype(np.float64)
    score = np.fromiter(map(operator.attrgetter("response"), kps), np.float64, len(kps))
    h, w = img.shape[:2]
    keep = (
        (uv[:, 0] >= border_px)
        & (uv[:, 0] < w - border_px)
        & (uv[:, 1] >= border_px)
        & (uv[:, 1] < h - border_px)
    )
    if mask is not None:
        ui = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
        keep &= mask[vi, ui]
    uv, score = uv[keep], score[keep]
    return bucket(uv, score, (w, h), n_max, grid)


def bucket(
    uv: np.ndarray, score: np.ndarray, size: tuple[int, int], n_max: int, grid: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Keep the best ``n_max / cells`` points of each grid cell (vectorised rank within cell)."""
    if uv.shape[0] == 0:
        return uv, score
    w, h = size
    rows, cols = grid
    cell = np.minimum((uv[:, 1] * rows / h).astype(int), rows - 1) * cols + np.minimum(
        (uv[:, 0] * cols / w).astype(int), cols - 1
    )
    order = np.lexsort((-score, cell))
    cs = cell[order]
    first = np.searchsorted(cs, cs, side="left")
    rank = np.arange(cs.size) - first
    quota = max(1, int(np.ceil(n_max / (rows * cols))))
    sel = order[rank < quota]
    sel = sel[np.argsort(-score[sel], kind="stable")][:n_max]
    return uv[sel], score[sel]


# --------------------------------------------------------------------------------------------
# Pyramids and batched sampling


def pyramid(img: np.ndarray, levels: int) -> list[np.ndarray]:
    """Gaussian pyramid of float32 images, level 0 = the image."""
    out = [np.asarray(img, dtype=np.float32)]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at arrays ``x, y`` of any shape (one ``cv2.remap`` call).

    Outside the image the value is NaN. A 2D map of fewer than 32,767 rows (e.g. one row per patch)
    is passed as it is; anything else is folded into rows of 4,096 (below remap's row limit).
    """
    shape = x.shape
    if x.ndim == 2 and x.shape[0] < REMAP_MAX_ROWS and x.shape[0] > 0:
        mx = np.ascontiguousarray(x, dtype=np.float32)
        my = np.ascontiguousarray(y, dtype=np.float32)
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    n = x.size
    width = max(4096, int(np.ceil(n / REMAP_MAX_ROWS)))
    rows = max(1, int(np.ceil(n / width)))
    mx = np.full(rows * width, -10.0, np.float32)
    my = np.full(rows * width, -10.0, np.float32)
    mx[:n] = x.ravel()
    my[:n] = y.ravel()
    mx = mx.reshape(rows, width)
    my = my.reshape(rows, width)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.ravel()[:n].reshape(shape)


def to_level(uv: np.ndarray, level: int) -> np.ndarray:
    s = 2.0**level
    return (uv + 0.5) / s - 0.5


# --------------------------------------------------------------------------------------------
# Batched affine KLT


@dataclass(frozen=True)
class KltConfig:
    """Options of the affine KLT."""

    half_px: int = 5
    """Patch half-size: patches are (2 h + 1)^2 pixels (11 x 11 by default)."""
    levels: int = 3
    """Pyramid levels (level 0 = full resolution)."""
    iterations: int = 8
    """Gauss-Newton iterations per level at most (converged patches stop early)."""
    eps_px: float = 0.02
    """A patch has converged when its centre moves less than this (level pixels; 3x at coarser levels).
    cv2.remap interpolates at 1/32 pixel, so steps below ~0.02 px are quantisation jitter."""
    min_ncc: float = 0.8
    """Tracks whose final normalised cross-correlation with the template is below this are rejected."""
    fb_px: float = 0.5
    """Forward-backward check: tracking back must land within this of the start (level-0 pixels);
    0 turns the check off (for callers that check the tracks otherwise, e.g. across many views)."""
    max_shift_px: float = 30.0
    """A track may move at most this far from its predicted position (level-0 pixels)."""
    finest_level: int = 0
    """Pyramid level at which tracking stops. 1 tracks at half resolution: for fine images whose texture
    is smooth at the patch scale (the standard preset's 1280x720), a half-resolution 11x11 patch sees as
    much texture as a 21x21 one at full resolution for a quarter of the work, with half the noise."""
    min_det: float = 0.25
    """Reject warps that shrink or mirror the patch (det A below this) or blow it up (above 1/this)."""


@dataclass(frozen=True)
class KltResult:
    """Per patch: where it went, with what warp and how well it matched."""

    uv_px: np.ndarray
    """(N, 2) tracked centre in the target image (level 0)."""
    A: np.ndarray
    """(N, 2, 2) affine warp from template offsets to target offsets."""
    ncc: np.ndarray
    """(N,) normalised cross-correlation of the final warped patch with the template."""
    sigma_px: np.ndarray
    """(N,) 1-sigma of the centre from the Gauss-Newton covariance (residual variance times H^-1)."""
    ok: np.ndarray
    """(N,) bool: converged inside the image, plausible warp, above the NCC threshold."""


def _offsets(h: int, border: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-h - border, h + border + 1, dtype=np.float64)
    oy, ox = np.meshgrid(r, r, indexing="ij")
    return ox.ravel(), oy.ravel()


def _monomials(h: int) -> np.ndarray:
    """(n, 6) patch-offset monomials [1, ox, oy, ox^2, ox oy, oy^2]; the first three are m3 = [1, ox, oy]."""
    ox, oy = _offsets(h, 0)
    one = np.ones_like(ox)
    return np.stack([one, ox, oy, ox * ox, ox * oy, oy * oy], axis=1).astype(np.float32)


# Index into the 6 products of m3[i] * m3[j] (m3 = [1, ox, oy]).
_PAIR = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


@dataclass(frozen=True)
class Template:
    """One pyramid level of N template patches with everything the inverse-compositional KLT reuses.

    The Jacobian of a pixel, ``[tx m3, ty m3, T, 1]`` for the unknowns
    ``[dcx, da11, da12, dcy, da21, da22, dalpha, dbeta]`` (``tx, ty`` the template's gradients,
    ``m3 = [1, ox, oy]``), depends on the template only, so its 8x8 normal matrix is inverted once
    here and serves every iteration of every target the template is tracked into.
    """

    T: np.ndarray
    """(N, n) float32 patch values."""
    tx: np.ndarray
    """(N, n) float32 gradient along x (central differences, level pixels)."""
    ty: np.ndarray
    """(N, n) float32 gradient along y."""
    H_inv: np.ndarray
    """(N, 8, 8) inverse normal matrices (NaN where singular)."""
    mean: np.ndarray
    """(N,) float32 patch mean."""
    ss: np.ndarray
    """(N,) float64 sum of squared deviations from the mean (for the NCC)."""

    def __getitem__(self, idx) -> Template:
        return Template(
            self.T[idx], self.tx[idx], self.ty[idx], self.H_inv[idx], self.mean[idx], self.ss[idx]
        )

    def __len__(self) -> int:
        return self.T.shape[0]


def _warp_rows(c: np.ndarray, A: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions ``c + A o`` of every patch, (N, n) each, from one float32 GEMM."""
    N = c.shape[0]
    rows = np.empty((2, N, 3), np.float32)
    rows[0, :, 0], rows[0, :, 1:] = c[:, 0], A[:, 0]
    rows[1, :, 0], rows[1, :, 1:] = c[:, 1], A[:, 1]
    XY = rows.reshape(-1, 3) @ basis
    return XY[:N], XY[N:]


def _basis(h: int, border: int) -> np.ndarray:
    ox, oy = _offsets(h, border)
    return np.stack([np.ones_like(ox), ox, oy]).astype(np.float32)


def _inv2(M: np.ndarray) -> np.ndarray:
    """Inverses of a stack of 2x2 matrices in closed form (np.linalg.inv is ten times slower on them)."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    out = np.empty_like(M)
    out[:, 0, 0] = M[:, 1, 1]
    out[:, 1, 1] = M[:, 0, 0]
    out[:, 0, 1] = -M[:, 0, 1]
    out[:, 1, 0] = -M[:, 1, 0]
    return out / det[:, None, None]


def _template(img: np.ndarray, c: np.ndarray, h: int) -> Template:
    """Axis-aligned template patches of half-size ``h`` at level positions ``c`` (N, 2)."""
    side = 2 * h + 3
    N = c.shape[0]
    X, Y = _warp_rows(c, np.broadcast_to(np.eye(2), (N, 2, 2)), _basis(h, 1))
    P = sample(img, X, Y).reshape(N, side, side)
    T = np.ascontiguousarray(P[:, 1:-1, 1:-1]).reshape(N, -1)
    n = T.shape[1]
    # Every patch sum of the normal matrix is one row of a single GEMM: (N * 7, n) @ (n, 6).
    G = np.empty((N, 7, n), np.float32)
    tx, ty = G[:, 5], G[:, 6]
    np.subtract(P[:, 1:-1, 2:], P[:, 1:-1, :-2], out=tx.reshape(N, side - 2, side - 2))
    np.subtract(P[:, 2:, 1:-1], P[:, :-2, 1:-1], out=ty.reshape(N, side - 2, side - 2))
    tx *= 0.5
    ty *= 0.5
    np.multiply(tx, tx, out=G[:, 0])
    np.multiply(tx, ty, out=G[:, 1])
    np.multiply(ty, ty, out=G[:, 2])
    np.multiply(tx, T, out=G[:, 3])
    np.multiply(ty, T, out=G[:, 4])
    S = (G.reshape(-1, n) @ _monomials(h)).reshape(N, 7, 6).astype(np.float64)
    mean = T.mean(axis=1)
    Tc = T - mean[:, None]
    ss = np.einsum("ij,ij->i", Tc, Tc).astype(np.float64)
    sT = mean.astype(np.float64) * n
    H = np.empty((N, 8, 8))
    H[:, 0:3, 0:3] = S[:, 0][:, _PAIR]
    H[:, 0:3, 3:6] = S[:, 1][:, _PAIR]
    H[:, 3:6, 0:3] = S[:, 1][:, _PAIR]
    H[:, 3:6, 3:6] = S[:, 2][:, _PAIR]
    H[:, 0:3, 6] = S[:, 3, :3]
    H[:, 3:6, 6] = S[:, 4, :3]
    H[:, 0:3, 7] = S[:, 5, :3]
    H[:, 3:6, 7] = S[:, 6, :3]
    H[:, 6, :6] = H[:, :6, 6]
    H[:, 7, :6] = H[:, :6, 7]
    H[:, 6, 6] = ss + sT * sT / n
    H[:, 6, 7] = H[:, 7, 6] = sT
    H[:, 7, 7] = n
    # A little Levenberg damping keeps textureless or edge-only patches from exploding.
    d = np.arange(8)
    H[:, d, d] = H[:, d, d] * (1.0 + 1e-6) + 1e-6
    good = np.isfinite(H.reshape(N, -1)).all(axis=1)
    H_inv = np.full((N, 8, 8), np.nan)
    if good.any():
        H_inv[good] = np.linalg.inv(H[good])
    return Template(T, np.ascontiguousarray(tx), np.ascontiguousarray(ty), H_inv, mean, ss)


def templates(
    ref_pyr: list[np.ndarray], uv_ref: np.ndarray, half_px: int, finest_level: int = 0
) -> list[Template | None]:
    """Templates of every pyramid level (``None`` below ``finest_level``, which tracking never visits)."""
    return [
        _template(img, to_level(uv_ref, lev), half_px) if lev >= finest_level else None
        for lev, img in enumerate(ref_pyr)
    ]


def track(
    tmpl_pyr: list[Template | None],
    tgt_pyr: list[np.ndarray],
    uv_init: np.ndarray,
    A_init: np.ndarray,
    config: KltConfig = KltConfig(),
) -> KltResult:
    """Track template patches into a target image pyramid with the affine + gain/bias model.

    Inverse-compositional Gauss-Newton (Baker & Matthews 2004) coarse to fine: the residual
    ``e = I(W(o)) - alpha T(o) - beta`` is linearised on the template side, so an iteration is one
    ``cv2.remap`` of every warped patch, two products and one small GEMM for ``J^T e``, and a
    multiplication by the template's stored inverse normal matrix; the warp is updated by
    ``W <- W o W(dp)^-1``. Gain enters the geometric Jacobian as a constant factor, which changes the
    step length but not where the iteration stops.

    Parameters
    ----------
    tmpl_pyr : per level, the ``Template`` of the N patches (``templates``).
    tgt_pyr : target image pyramid (``pyramid``), at least as many levels as ``tmpl_pyr``.
    uv_init : (N, 2) predicted centres in the target (level 0).
    A_init : (N, 2, 2) predicted affine warps.

    Returns
    -------
    KltResult
    """
    h = config.half_px
    n_lev = min(len(tmpl_pyr), len(tgt_pyr))
    N = uv_init.shape[0]
    mono3 = np.ascontiguousarray(_monomials(h)[:, :3])
    basis = _basis(h, 0)
    c = uv_init.astype(np.float64).copy()
    A = A_init.astype(np.float64).copy()
    alpha = np.ones(N)
    beta = np.zeros(N)
    valid = np.all(np.isfinite(c), axis=1) & np.all(np.isfinite(A.reshape(N, 4)), axis=1)
    f_lev = min(config.finest_level, n_lev - 1)
    for lev in range(n_lev - 1, f_lev - 1, -1):
        img = tgt_pyr[lev]
        tp = tmpl_pyr[lev]
        # A coarse level whose larger footprint leaves the image (template or target) is skipped by
        # that patch, not fatal: the finer levels still see it whole.
        finest = lev == f_lev
        usable = np.isfinite(tp.H_inv[:, 0, 0])
        if finest:
            valid &= usable
        active = np.flatnonzero(valid & usable)
        eps = config.eps_px if lev == f_lev else 3 * config.eps_px
        scale = 2.0**lev
        for _it in range(config.iterations):
            if active.size == 0:
                break
            na = active.size
            # While every patch is still iterating, slices instead of copies of the template arrays.
            sel = slice(None) if na == N else active
            Aa = A[active]
            X, Y = _warp_rows((c[active] + 0.5) / scale - 0.5, Aa, basis)
            e = sample(img, X, Y)
            T = tp.T[sel]
            e -= T * alpha[active, None].astype(np.float32)
            e -= beta[active, None].astype(np.float32)
            G = np.empty((na, 2, e.shape[1]), np.float32)
            np.multiply(tp.tx[sel], e, out=G[:, 0])
            np.multiply(tp.ty[sel], e, out=G[:, 1])
            b = np.empty((na, 8))
            b[:, 0:6] = (G.reshape(-1, e.shape[1]) @ mono3).reshape(na, 6)
            b[:, 6] = np.einsum("ij,ij->i", T, e)
            b[:, 7] = e.sum(axis=1)
            # A patch that left the image has NaN samples, hence a NaN gradient: it is dropped here.
            inside = np.isfinite(b).all(axis=1)
            if not inside.all():
                if finest:
                    valid[active[~inside]] = False
                active, b, Aa = active[inside], b[inside], Aa[inside]
                if active.size == 0:
                    break
            q = np.einsum("nij,nj->ni", tp.H_inv[active], b)
            # A patch whose gain collapsed matches nothing: NaN steps reject it at the next iteration.
            a = np.where(np.abs(alpha[active]) > 1e-3, alpha[active], np.nan)
            dc = q[:, [0, 3]] / a[:, None]
            dA = (q[:, [1, 2, 4, 5]] / a[:, None]).reshape(-1, 2, 2)
            # Inverse compositional: W(o) <- W(W_d^-1(o)), W_d(o) = dc + (I + dA) o, i.e.
            # A <- A (I + dA)^-1 and c <- c - A_new dc.
            A_new = Aa @ _inv2(np.eye(2) + dA)
            step_l = -np.einsum("nij,nj->ni", A_new, dc)
            c[active] += step_l * scale
            A[active] = A_new
            alpha[active] = a + q[:, 6]
            beta[active] += q[:, 7]
            active = active[np.abs(step_l).max(axis=1) > eps]
    # Match quality and covariance, once, at the warp where each patch stopped.
    ncc = np.zeros(N)
    sigma = np.full(N, np.inf)
    valid &= np.isfinite(c).all(axis=1) & np.isfinite(A.reshape(N, 4)).all(axis=1)
    idx = np.flatnonzero(valid)
    if idx.size:
        tp = tmpl_pyr[f_lev][idx]
        scale = 2.0**f_lev
        X, Y = _warp_rows((c[idx] + 0.5) / scale - 0.5, A[idx], basis)
        Ic = sample(tgt_pyr[f_lev], X, Y)
        n = Ic.shape[1]
        # All from three sums of the patch centred on the template's mean (no float64 copy of it):
        # the NCC, and the residual sum of squares of the final gain/bias fit.
        Ic -= tp.mean[:, None]
        s1 = Ic.sum(axis=1).astype(np.float64)
        s2 = np.einsum("ij,ij->i", Ic, Ic).astype(np.float64)
        sti = np.einsum("ij,ij->i", tp.T - tp.mean[:, None], Ic).astype(np.float64)
        ssi = np.maximum(s2 - s1 * s1 / n, 0.0)
        inside = np.isfinite(s2)
        ncc[idx] = np.where(inside, sti / np.sqrt(tp.ss * ssi + 1e-12), 0.0)
        # Least-squares gain/bias of I on T leaves ssi (1 - ncc^2) of residual.
        rss = ssi * (1.0 - np.minimum(ncc[idx] ** 2, 1.0))
        s2_res = rss / max(n - 8, 1)
        a = np.where(tp.ss > 0, sti / np.maximum(tp.ss, 1e-12), 1.0)
        a = np.where(np.abs(a) > 1e-3, a, 1e-3)
        # Marginal covariance of the centre: its 2x2 block of H^-1 (the other six unknowns marginalised),
        # in template offsets scaled by 1 / gain, mapped into the target through A.
        Ai = A[idx]
        Hcc = tp.H_inv[:, [0, 3]][:, :, [0, 3]]
        cov = np.einsum("nij,njk,nlk->nil", Ai, Hcc, Ai) * (s2_res * scale**2 / a**2)[:, None, None]
        sig = np.sqrt(np.maximum(np.trace(cov, axis1=1, axis2=2) / 2.0, 0.0))
        sigma[idx] = np.where(inside & np.isfinite(sig), sig, np.inf)
        valid[idx] &= inside
    det = np.linalg.det(np.where(np.isfinite(A), A, 0.0))
    ok = valid & (ncc >= config.min_ncc) & (det > config.min_det) & (det < 1.0 / config.min_det)
    ok &= np.linalg.norm(c - uv_init, axis=1) <= config.max_shift_px
    ok &= np.isfinite(sigma)
    return KltResult(c, A, ncc, sigma, ok)


def track_fb(
    ref_pyr: list[np.ndarray],
    tgt_pyr: list[np.ndarray],
    uv_ref: np.ndarray,
    uv_init: np.ndarray,
    A_init: np.ndarray,
    config: KltConfig = KltConfig(),
    tmpl: list[Template | None] | None = None,
) -> KltResult:
    """``track`` from ``ref_pyr`` at ``uv_ref`` into ``tgt_pyr``, then back, rejecting tracks that do not return.

    The backward pass tracks an axis-aligned patch of the target at the found position into the
    reference with the inverse warp as its guess; it must land within ``config.fb_px`` of ``uv_ref``.
    """
    if tmpl is None:
        tmpl = templates(ref_pyr[: config.levels], uv_ref, config.half_px, config.finest_level)
    fwd = track(tmpl, tgt_pyr[: config.levels], uv_init, A_init, config)
    idx = np.flatnonzero(fwd.ok)
    if idx.size == 0 or config.fb_px <= 0:
        return fwd
    # Back-tracking starts at the answer: the finest level and a few iterations are enough.
    back_cfg = KltConfig(
        **{**config.__dict__, "levels": config.finest_level + 1, "iterations": min(4, config.iterations)}
    )
    btmpl = templates(tgt_pyr[: back_cfg.levels], fwd.uv_px[idx], config.half_px, config.finest_level)
    bwd = track(btmpl, ref_pyr[: back_cfg.levels], uv_ref[idx], _inv2(fwd.A[idx]), back_cfg)
    ok = fwd.ok.copy()
    ok[idx] = bwd.ok & (np.linalg.norm(bwd.uv_px - uv_ref[idx], axis=1) <= config.fb_px)
    return KltResult(fwd.uv_px, fwd.A, fwd.ncc, fwd.sigma_px, ok)


# --------------------------------------------------------------------------------------------
# The prior surface: ray casting and the predicted affine warp


class PriorSurface:
    """A DEM used as the prior terrain surface: heights, ray intersections and local tangent planes."""

    def __init__(self, dem: Dem) -> None:
        z = np.asarray(dem.elevation, dtype=np.float64).copy()
        bad = ~np.isfinite(z)
        if bad.all():
            from ..errors import InputDataError

            raise InputDataError("prior DEM has no valid elevation (band 'elevation' is all NaN)")
        if bad.any():
            # Holes get the nearest valid cell, so a ray through a hole still meets a plausible surface.
            # (OpenCV's labelled distance transform: every cell gets the label of its nearest valid
            # cell, the valid cells numbered in row-major order.)
            _, lab = cv2.distanceTransformWithLabels(
                bad.astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
            )
            rows, cols = np.nonzero(~bad)
            z = z[rows[lab - 1], cols[lab - 1]]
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
        # The slope is the central difference over one cell either side of the point. Bilinear
        # interpolation is linear in the grid values, so that difference of two interpolated heights
        # is the interpolation of the grid of central differences: heights and both slopes then come
        # from one set of weights (five interpolations per Newton step became one). NaN where the
        # difference would reach off the grid, as the two heights would.
        e = self.grid.cell_m
        hzg = np.full(z.shape + (3,), np.nan)
        hzg[..., 0] = z
        hzg[:, 1:-1, 1] = (z[:, 2:] - z[:, :-2]) / (2 * e)
        # rows run towards -y
        hzg[1:-1, :, 2] = (z[:-2, :] - z[2:, :]) / (2 * e)
        self._hzg = hzg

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


def in_image(cam: Camera, uv: np.ndarray, margin_px: float) -> np.ndarray:
    return (
        (uv[:, 0] >= margin_px)
        & (uv[:, 0] <= cam.width - 1 - margin_px)
        & (uv[:, 1] >= margin_px)
        & (uv[:, 1] <= cam.height - 1 - margin_px)
    )
