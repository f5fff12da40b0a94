"""After fusion: clearing spikes and thin cells, and filling gaps for seeding."""

from __future__ import annotations

import warnings

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .config import PriorConfig
from .elevation_map import ElevationMap


def despike(emap: ElevationMap, config: PriorConfig = PriorConfig()) -> tuple[ElevationMap, int]:
    """Clear upward spikes and cells with too few points (``PriorConfig.despike_m``, ``min_count``).

    Returns the map and the number of cells cleared.
    """
    if config.despike_m is None and config.min_count <= 1:
        return emap, 0
    obs = emap.observed
    # Neighbours are judged only among cells that keep min_count points: with 5 % dust, single-return
    # dust cells 4-6 m up fill whole unobserved stretches and would carry the median with them.
    trusted = obs & (emap.count >= config.min_count)
    z = np.where(trusted, emap.mean_m, np.nan)
    limit = np.inf if config.despike_m is None else config.despike_m

    def local(half: int, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observed neighbours and the median of the (2 half + 1)^2 window, at ``cells`` (flat indices)."""
        k = 2 * half + 1
        r, c = np.unravel_index(cells, z.shape)
        # Only the windows of ``cells`` are gathered (not a copy of every window of the map).
        win = sliding_window_view(np.pad(z, half, constant_values=np.nan), (k, k))[r, c].reshape(
            len(cells), k * k
        )
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: median NaN, handled below
            return np.isfinite(win).sum(axis=1) - 1, np.nanmedian(win, axis=1)

    idx = np.flatnonzero(trusted)
    n_nb, med = local(2, idx)
    # A cell at the map's edge or beside a gap may lack neighbours in 5 x 5: it is judged on 9 x 9, and
    # one that has no three observed neighbours even there is kept only if enough returns agree on it
    # (an isolated cell of two dust returns 6 m up, at the ROI's edge, passed before).
    few = n_nb < 3
    if few.any():
        n9, m9 = local(4, idx[few])
        n_nb[few], med[few] = n9, m9
    with np.errstate(invalid="ignore"):
        spike_i = (n_nb >= 3) & (z.ravel()[idx] - med > limit)
    lonely_i = (
        (n_nb < 3) & (emap.count.ravel()[idx] < 2 * config.min_count)
        if config.despike_m is not None
        else False
    )
    spike = np.zeros(z.size, bool)
    spike[idx] = spike_i | lonely_i
    spike = spike.reshape(z.shape)
    bad = spike | (obs & (emap.count < config.min_count))
    if not bad.any():
        return emap, 0
    out = emap.copy()
    out.mean_m[bad] = 0.0
    out.var_m2[bad] = np.inf
    out.count[bad] = 0
    return out, int(bad.sum())


def fill_gaps(emap: ElevationMap, config: PriorConfig = PriorConfig()) -> ElevationMap:
    """Fill no-data cells inside the convex hull of observed cells by linear (Delaunay) interpolation.

    Filled cells are flagged in ``filled``; their variance is the interpolated variance plus
    ``(fill_slope * distance to the nearest observed cell)^2``, so they stay uncertain.
    """
    if config.fill == "none":
        return emap
    from scipy.ndimage import binary_dilation, distance_transform_edt
    from scipy.spatial import Delaunay, QhullError

    obs = np.isfinite(emap.var_m2) & ~emap.filled
    holes = ~np.isfinite(emap.var_m2)
    if obs.sum() < 3 or not holes.any():
        return emap
    # Only observed cells next to a hole shape the interpolant inside it; triangulating those (and the
    # outline, which spans the hull where the observed area meets the grid's edge) keeps Qhull's work
    # proportional to the holes' boundary instead of the whole map.
    sites = (obs & binary_dilation(holes, structure=np.ones((3, 3), bool))) | _hull_cells(obs)
    sr, sc = np.nonzero(sites)
    try:
        # QJ: cell centres are cocircular everywhere, which makes exact Delaunay slow in Qhull.
        tri = Delaunay(np.c_[sc, sr].astype(np.float64), qhull_options="QJ")
    except QhullError:
        return emap  # observed cells on a line: no hull to fill
    rows, cols, lam, simp = _rasterise(tri.simplices, sc, sr, holes)
    if rows.size == 0:
        return emap
    verts = tri.simplices[simp]  # (K, 3) site indices
    zs = emap.mean_m[sr, sc]
    vs = emap.var_m2[sr, sc]
    dist_m = distance_transform_edt(~obs) * emap.grid.cell_m
    out = emap.copy()
    out.mean_m[rows, cols] = np.einsum("kj,kj->k", lam, zs[verts])
    out.var_m2[rows, cols] = (
        np.einsum("kj,kj->k", lam, vs[verts]) + (config.fill_slope * dist_m[rows, cols]) ** 2
    )
    out.filled[rows, cols] = True
    return out


def _rasterise(simplices: np.ndarray, vx: np.ndarray, vy: np.ndarray, want: np.ndarray):
    """Integer cells ``(row, col)`` inside triangles whose vertices are cells, where ``want`` is True.

    Returns rows, cols, barycentric weights ``(K, 3)`` and the triangle of each cell. Vectorised:
    every triangle's bounding box of cells is enumerated with ``np.repeat`` and tested at once (no
    ``Delaunay.find_simplex``: its per-simplex LAPACK set-up is slow when BLAS threads compete).
    """
    x = vx[simplices].astype(np.float64)  # (T, 3)
    y = vy[simplices].astype(np.float64)
    det = (y[:, 1] - y[:, 2]) * (x[:, 0] - x[:, 2]) + (x[:, 2] - x[:, 1]) * (y[:, 0] - y[:, 2])
    keep = np.abs(det) > 1e-9
    x, y, det, tid = x[keep], y[keep], det[keep], np.flatnonzero(keep)
    x0, x1 = x.min(1).astype(np.int64), x.max(1).astype(np.int64)
    y0, y1 = y.min(1).astype(np.int64), y.max(1).astype(np.int64)
    w = x1 - x0 + 1
    n = w * (y1 - y0 + 1)
    t = np.repeat(np.arange(len(n)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    cx = x0[t] + k % w[t]
    cy = y0[t] + k // w[t]
    hit = want[cy, cx]
    t, cx, cy = t[hit], cx[hit], cy[hit]
    l0 = ((y[t, 1] - y[t, 2]) * (cx - x[t, 2]) + (x[t, 2] - x[t, 1]) * (cy - y[t, 2])) / det[t]
    l1 = ((y[t, 2] - y[t, 0]) * (cx - x[t, 2]) + (x[t, 0] - x[t, 2]) * (cy - y[t, 2])) / det[t]
    lam = np.stack([l0, l1, 1.0 - l0 - l1], axis=1)
    inside = (lam >= -1e-9).all(axis=1)
    t, cx, cy, lam = t[inside], cx[inside], cy[inside], lam[inside]
    # A cell on an edge shared by two triangles appears twice; keep the first.
    flat = cy * want.shape[1] + cx
    _, first = np.unique(flat, return_index=True)
    return cy[first], cx[first], lam[first], tid[t[first]]


def _hull_cells(obs: np.ndarray) -> np.ndarray:
    """Observed cells that are the first or last observed one of their row or column (outline of the area)."""
    out = np.zeros_like(obs)
    ny, nx = obs.shape
    for axis, n in ((1, nx), (0, ny)):
        anyo = obs.any(axis=axis)
        first = np.argmax(obs, axis=axis)
        last = n - 1 - np.argmax(np.flip(obs, axis=axis), axis=axis)
        idx = np.flatnonzero(anyo)
        if axis == 1:
            out[idx, first[idx]] = True
            out[idx, last[idx]] = True
        else:
            out[first[idx], idx] = True
            out[last[idx], idx] = True
    return out
