"""The batched affine KLT kernel: templates, inverse-compositional Gauss-Newton, the forward-backward check.

Each patch is warped into the target image by ``x_tgt = c + A o`` (``o`` the template offset, ``A``
2x2) with gain/bias ``I(W(o)) ~ alpha T(o) + beta``, over an image pyramid coarse to fine. All patches
are solved at once: one ``cv2.remap`` per pyramid level and iteration samples every warped patch,
every 8x8 normal matrix is built from gradient-product patches times one fixed matrix of patch-offset
monomials, and is inverted once per template. Bad tracks are rejected by a forward-backward check and
a normalised cross-correlation threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sampling import sample, to_level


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
    S, tx, ty = _gradient_sums(P, T, h)
    mean = T.mean(axis=1)
    Tc = T - mean[:, None]
    ss = np.einsum("ij,ij->i", Tc, Tc).astype(np.float64)
    H_inv = _inverse_normal_matrices(S, ss, mean.astype(np.float64) * T.shape[1], T.shape[1])
    return Template(T, np.ascontiguousarray(tx), np.ascontiguousarray(ty), H_inv, mean, ss)


def _gradient_sums(P: np.ndarray, T: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The template's gradients ``tx, ty`` (N, n) (central differences inside the bordered patches ``P``)
    and the patch sums of the normal matrix, ``S`` (N, 7, 6): the products ``tx tx, tx ty, ty ty, tx T,
    ty T, tx, ty`` against the monomials [1, ox, oy, ox^2, ox oy, oy^2]."""
    N, side = P.shape[0], P.shape[1]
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
    return S, tx, ty


def _inverse_normal_matrices(S: np.ndarray, ss: np.ndarray, sT: np.ndarray, n: int) -> np.ndarray:
    """``(N, 8, 8)`` inverses of the templates' normal matrices from their patch sums ``S``, sums of
    squared deviations ``ss`` and sums ``sT`` over ``n`` pixels (NaN where not finite)."""
    N = S.shape[0]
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
    return H_inv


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
    valid = np.all(np.isfinite(c), axis=1) & np.all(np.isfinite(A.reshape(N, 4)), axis=1)
    w = _Warps(c, A, np.ones(N), np.zeros(N), valid)
    f_lev = min(config.finest_level, n_lev - 1)
    for lev in range(n_lev - 1, f_lev - 1, -1):
        _track_level(w, tmpl_pyr[lev], tgt_pyr[lev], lev, lev == f_lev, config, basis, mono3)
    ncc, sigma = _match_quality(w, tmpl_pyr[f_lev], tgt_pyr[f_lev], f_lev, basis)
    det = np.linalg.det(np.where(np.isfinite(w.A), w.A, 0.0))
    ok = w.valid & (ncc >= config.min_ncc) & (det > config.min_det) & (det < 1.0 / config.min_det)
    ok &= np.linalg.norm(w.c - uv_init, axis=1) <= config.max_shift_px
    ok &= np.isfinite(sigma)
    return KltResult(w.c, w.A, ncc, sigma, ok)


@dataclass
class _Warps:
    """The N patches' warps as :func:`track` iterates them (updated in place)."""

    c: np.ndarray
    """(N, 2) centres in the target, level 0."""
    A: np.ndarray
    """(N, 2, 2) affine warps."""
    alpha: np.ndarray
    """(N,) gain."""
    beta: np.ndarray
    """(N,) bias."""
    valid: np.ndarray
    """(N,) bool: still a candidate track (inside the image, finite)."""


def _track_level(
    w: _Warps,
    tp: Template,
    img: np.ndarray,
    lev: int,
    finest: bool,
    config: KltConfig,
    basis: np.ndarray,
    mono3: np.ndarray,
) -> None:
    """The Gauss-Newton iterations of one pyramid level, until every patch has converged or left."""
    # A coarse level whose larger footprint leaves the image (template or target) is skipped by
    # that patch, not fatal: the finer levels still see it whole.
    usable = np.isfinite(tp.H_inv[:, 0, 0])
    if finest:
        w.valid &= usable
    active = np.flatnonzero(w.valid & usable)
    eps = config.eps_px if finest else 3 * config.eps_px
    scale = 2.0**lev
    for _it in range(config.iterations):
        if active.size == 0:
            break
        active = _step(w, tp, img, active, scale, eps, finest, basis, mono3)


def _step(
    w: _Warps,
    tp: Template,
    img: np.ndarray,
    active: np.ndarray,
    scale: float,
    eps: float,
    finest: bool,
    basis: np.ndarray,
    mono3: np.ndarray,
) -> np.ndarray:
    """One inverse-compositional iteration of the patches ``active`` at one level; those still moving."""
    na = active.size
    # While every patch is still iterating, slices instead of copies of the template arrays.
    sel = slice(None) if na == len(w.c) else active
    Aa = w.A[active]
    X, Y = _warp_rows((w.c[active] + 0.5) / scale - 0.5, Aa, basis)
    e = sample(img, X, Y)
    T = tp.T[sel]
    e -= T * w.alpha[active, None].astype(np.float32)
    e -= w.beta[active, None].astype(np.float32)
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
            w.valid[active[~inside]] = False
        active, b, Aa = active[inside], b[inside], Aa[inside]
        if active.size == 0:
            return active
    q = np.einsum("nij,nj->ni", tp.H_inv[active], b)
    # A patch whose gain collapsed matches nothing: NaN steps reject it at the next iteration.
    a = np.where(np.abs(w.alpha[active]) > 1e-3, w.alpha[active], np.nan)
    dc = q[:, [0, 3]] / a[:, None]
    dA = (q[:, [1, 2, 4, 5]] / a[:, None]).reshape(-1, 2, 2)
    # Inverse compositional: W(o) <- W(W_d^-1(o)), W_d(o) = dc + (I + dA) o, i.e.
    # A <- A (I + dA)^-1 and c <- c - A_new dc.
    A_new = Aa @ _inv2(np.eye(2) + dA)
    step_l = -np.einsum("nij,nj->ni", A_new, dc)
    w.c[active] += step_l * scale
    w.A[active] = A_new
    w.alpha[active] = a + q[:, 6]
    w.beta[active] += q[:, 7]
    return active[np.abs(step_l).max(axis=1) > eps]


def _match_quality(
    w: _Warps, tmpl: Template, img: np.ndarray, f_lev: int, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """NCC (N,) and centre 1-sigma (N,) of every valid patch, once, at the warp where it stopped."""
    c, A, valid = w.c, w.A, w.valid
    N = len(c)
    ncc = np.zeros(N)
    sigma = np.full(N, np.inf)
    valid &= np.isfinite(c).all(axis=1) & np.isfinite(A.reshape(N, 4)).all(axis=1)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return ncc, sigma
    tp = tmpl[idx]
    scale = 2.0**f_lev
    X, Y = _warp_rows((c[idx] + 0.5) / scale - 0.5, A[idx], basis)
    Ic = sample(img, X, Y)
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
    return ncc, sigma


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
