"""The filter of the paper's section V: equations (1) and (2) per cell, and ``fuse``, its pure in-memory use."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputDataError
from ..io.dem import Grid
from .config import PriorConfig
from .elevation_map import ElevationMap
from .heap import keep_heap


@dataclass(frozen=True)
class FuseStats:
    """What one call of ``fuse`` did."""

    points_in: int
    points_used: int
    rejected: dict
    """Points dropped by reason (``gate``, ``roi``)."""
    windows: int
    cells_reset: int
    """Cell resets by the bucket (equation (1) case A), summed over windows."""
    seconds: float


class MapFilter:
    """Equations (1) and (2) on flat ``(ny*nx,)`` arrays, updated in place; one instance per fusion run."""

    def __init__(self, emap: ElevationMap, config: PriorConfig):
        keep_heap()
        self.map = emap
        self.g = emap.grid
        self.cfg = config
        self.n = emap.grid.nx * emap.grid.ny
        self.mean = emap.mean_m.reshape(-1)
        self.var = emap.var_m2.reshape(-1)
        self.count = emap.count.reshape(-1)
        self.filled = emap.filled.reshape(-1)
        # Working copies with one spare bin past the last cell for points outside the grid (finite
        # variance there, so those points never take the first-observation path).
        self.mean_e = np.r_[self.mean, 0.0]
        self.var_e = np.r_[self.var, 1.0]
        self.count_e = np.r_[self.count, 0]
        self.filled_e = np.r_[self.filled, False]
        self.rejected = {"gate": 0, "roi": 0}
        self.used = 0
        self.resets = 0
        self.seconds = 0.0

    def cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat cell index, squared horizontal distance to the cell centre (in cells^2) and inside-mask.

        Written with in-place operations on contiguous ``x``, ``y``: at 13 M points/s every pass counts.
        """
        g = self.g
        inv = 1.0 / g.cell_m
        # Coordinates in cells, shifted by half a cell so that rint() gives the cell and the remainder
        # is the offset from its centre, in [-0.5, 0.5].
        fx = np.multiply(x, inv)
        fx -= g.x0_m * inv + 0.5
        fy = np.multiply(y, -inv)
        fy += (g.y0_m + g.ny * g.cell_m) * inv - 0.5  # rows count down from the largest y
        col = np.rint(fx)
        row = np.rint(fy)
        fx -= col
        fy -= row
        d2 = np.square(fx, out=fx)
        d2 += np.square(fy, out=fy)
        ci = col.astype(np.int64)
        flat = row.astype(np.int64)
        # Negative indices wrap to huge unsigned ones: one comparison per axis tests both bounds.
        inside = ci.view(np.uint64) < g.nx
        inside &= flat.view(np.uint64) < g.ny
        flat *= g.nx
        flat += ci
        return flat, d2, inside

    def predict(self, dt_s: float, tip_m: np.ndarray | None = None) -> None:
        """Equation (1): drift every observed cell by ``Q_w dt``; reset cells the bucket swept below ground.

        ``tip_m`` is ``(M, 3)`` samples of the bucket's cutting edge in the map frame during the window.
        """
        seen = np.isfinite(self.var_e)
        if dt_s > 0 and self.cfg.Q_w_m2_per_s > 0:
            self.var_e[seen] += self.cfg.Q_w_m2_per_s * dt_s
        if tip_m is None or len(tip_m) == 0:
            return
        flat, _, inside = self.cells(np.ascontiguousarray(tip_m[:, 0]), np.ascontiguousarray(tip_m[:, 1]))
        flat, z = flat[inside], tip_m[inside, 2]
        if flat.size == 0:
            return
        # Lowest tip elevation per cell: sort by (cell, z) and keep each cell's first entry.
        order = np.lexsort((z, flat))
        flat, z = flat[order], z[order]
        first = np.r_[True, flat[1:] != flat[:-1]]
        flat, z = flat[first], z[first]
        dig = seen[flat] & (z < self.mean_e[flat])
        c = flat[dig]
        self.mean_e[c] = z[dig]
        self.var_e[c] = self.cfg.Q_u_m2
        self.count_e[c] = 0
        self.filled_e[c] = False
        self.resets += int(c.size)

    def update(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, v_m2: np.ndarray | float) -> np.ndarray:
        """Equation (2) and the MAP update with the points of one window (contiguous coordinate arrays,
        map frame); ``v_m2`` is the range variance, a scalar or per point. Returns the inside-grid mask.

        No boolean compression of the point arrays (it costs five times an arithmetic pass): points
        outside the grid go to one spare bin past the last cell, rejected points get zero weight.
        """
        cfg = self.cfg
        n = self.n
        flat, d2, inside = self.cells(x, y)
        y = z
        n_out = int(inside.size - np.count_nonzero(inside))
        if n_out:
            self.rejected["roi"] += n_out
            np.putmask(flat, ~inside, n)
        # Equation (2): the point's variance as a measurement of the cell-centre elevation.
        var_pt = d2
        var_pt *= cfg.C_per_m2 * self.g.cell_m**2  # d2 is in cells^2
        var_pt += 1.0
        var_pt *= v_m2
        P = self.var_e[flat]
        r = y - self.mean_e[flat]
        g2 = cfg.gate * cfg.gate
        # A never-observed cell has P = inf, so the test below is False for it: it is gated further down.
        lim = P + var_pt
        lim *= g2
        bad = np.square(r) > lim
        w = np.reciprocal(var_pt, out=var_pt)
        new = np.flatnonzero(np.isinf(P))
        if new.size:
            # A cell seen for the first time has no prior to gate against: gate against this window's own
            # weighted mean instead, so a dust return among ground returns does not join the first estimate.
            fn, wn, yn = flat[new], w[new], y[new]
            sw = np.bincount(fn, wn, n + 1)
            swy = np.bincount(fn, wn * yn, n + 1)
            rn = yn - swy[fn] / sw[fn]
            r[new] = rn
            bad[new] = np.square(rn) > g2 * (1.0 / wn + 1.0 / sw[fn])
        if n_out:
            bad &= inside
        n_bad = int(np.count_nonzero(bad))
        if n_bad:
            self.rejected["gate"] += n_bad
            low = np.flatnonzero(bad & (r < 0))
            if cfg.gate_inflate > 0 and low.size:
                nb = np.bincount(flat[low], minlength=n + 1)
                hit = np.flatnonzero(nb)
                self.var_e[hit] *= (1.0 + cfg.gate_inflate) ** nb[hit]
            np.putmask(w, bad, 0.0)
        good = np.logical_not(bad, out=bad)
        if n_out:
            good &= inside
        self.used += int(inside.size - n_out - n_bad)
        sw = np.bincount(flat, w, n + 1)
        swy = np.bincount(flat, w * y, n + 1)
        cnt = np.bincount(flat, good, n + 1)
        c = np.flatnonzero(cnt[:n])
        P0 = self.var_e[c]
        info0 = np.where(np.isfinite(P0), 1.0 / P0, 0.0)
        info = info0 + sw[c]
        self.mean_e[c] = (np.where(info0 > 0, self.mean_e[c] * info0, 0.0) + swy[c]) / info
        self.var_e[c] = 1.0 / info
        self.count_e[c] += cnt[c].astype(np.int64)
        self.filled_e[c] = False
        return inside

    def finish(self) -> ElevationMap:
        """Copy the working arrays back into the map (the spare bin is dropped)."""
        n = self.n
        self.mean[:] = self.mean_e[:n]
        self.var[:] = self.var_e[:n]
        self.count[:] = self.count_e[:n]
        self.filled[:] = self.filled_e[:n]
        return self.map


def window_index(t_s: np.ndarray, t0_s: float, window_s: float) -> np.ndarray:
    """Index of the fusion window of each time ``t_s`` (windows of ``window_s`` from ``t0_s``), int64."""
    return np.floor((np.asarray(t_s, float) - t0_s) / window_s + 1e-9).astype(np.int64)


def fuse(
    points_m: np.ndarray,
    var_m2: np.ndarray | float,
    t_s: np.ndarray | float,
    grid: Grid | ElevationMap,
    config: PriorConfig = PriorConfig(),
    *,
    tip_m: np.ndarray | None = None,
    tip_t_s: np.ndarray | None = None,
    t0_s: float | None = None,
) -> tuple[ElevationMap, FuseStats]:
    """Fuse points into an elevation map, window by window (pure: the input map is not changed).

    Parameters
    ----------
    points_m
        ``(N, 3)`` points in the map frame, already free of the excavator's body and of NaNs.
    var_m2
        The ``v`` of equation (2): range variance, a scalar or ``(N,)``.
    t_s
        Scan time of each point ``(N,)`` (or one scalar): points are grouped into ``config.window_s`` windows.
    grid
        A ``Grid`` to start from an empty map, or an ``ElevationMap`` to continue from.
    config
        Filter options.
    tip_m, tip_t_s
        Optional bucket cutting-edge samples ``(M, 3)`` in the map frame and their times ``(M,)`` for the
        reset case (A) of equation (1).
    t0_s
        Start of the first window (default: the earliest time, or the map's ``t_s`` when continuing).

    Returns
    -------
    ElevationMap, FuseStats
    """
    tic = time.perf_counter()
    config.validate()
    emap = ElevationMap.empty(grid) if isinstance(grid, Grid) else grid.copy()
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputDataError(f"fuse: points must be (N, 3), got {p.shape}")
    n = len(p)
    t = np.broadcast_to(np.asarray(t_s, float), (n,))
    v = np.asarray(var_m2, float)
    if v.ndim:
        v = np.broadcast_to(v, (n,))
    f = MapFilter(emap, config)
    if n == 0:
        return emap, FuseStats(0, 0, dict(f.rejected), 0, 0, time.perf_counter() - tic)
    p = np.ascontiguousarray(p)
    # A sum is one pass without a temporary, and is NaN/inf exactly when some element is.
    if not (np.isfinite(p.reshape(-1).sum()) and np.isfinite(t.sum())):
        raise InputDataError("fuse: points and times must be finite (drop NaN points first)")
    w_s = config.window_s
    in_order = t.strides == (0,) or bool(np.all(t[1:] >= t[:-1]))
    if t0_s is None:
        t0_s = float(emap.t_s) if math.isfinite(emap.t_s) else float(t[0] if in_order else t.min())
    if in_order:
        # Points come in time order (a stream): find the windows' first points by bisection
        # instead of computing a window index per point.
        k0, k1 = window_index(np.array([t[0], t[-1]]), t0_s, w_s)
        ks = np.arange(k0, k1 + 2)
        bounds = np.searchsorted(t, t0_s + (ks - 1e-9) * w_s, side="left")
        bounds[0], bounds[-1] = 0, n
        keep = bounds[1:] > bounds[:-1]
        win, starts, ends = ks[:-1][keep], bounds[:-1][keep], bounds[1:][keep]
    else:
        k = window_index(t, t0_s, w_s)
        order = np.argsort(k, kind="stable")
        p, k = p[order], k[order]
        if v.ndim:
            v = v[order]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        ends = np.r_[starts[1:], n]
        win = k[starts]
    tip_k = None
    if tip_m is not None and tip_t_s is not None and len(tip_m):
        tip_m = np.asarray(tip_m, float)
        tip_k = window_index(tip_t_s, t0_s, w_s)
    # ``prev`` is the last window already in the map; the first new window predicts over (prev, k].
    if math.isfinite(emap.t_s):
        prev = int(window_index(np.array([emap.t_s]), t0_s, w_s)[0]) - 1
    else:
        prev = int(win[0]) - 1
    for kk, s, e in zip(win.tolist(), starts, ends, strict=True):
        dt = max(0, kk - prev) * w_s
        tips = None if tip_k is None else tip_m[(tip_k > prev) & (tip_k <= kk)]
        f.predict(dt, tips)
        # Columns of one window: transposed while the window is in cache, cheaper than one big transpose.
        x, y, z = np.ascontiguousarray(p[s:e].T)
        f.update(x, y, z, v[s:e] if v.ndim else v)
        prev = kk
    f.finish()
    emap = replace(emap, t_s=t0_s + (int(win[-1]) + 1) * w_s)
    stats = FuseStats(n, f.used, dict(f.rejected), len(starts), f.resets, time.perf_counter() - tic)
    return emap, stats
