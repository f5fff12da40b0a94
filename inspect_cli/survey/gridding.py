"""Gridding a point cloud into the survey's DEM: a weighted plane per cell over its neighbourhood."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.dem import Dem, Grid


def grid_points(
    points: np.ndarray,
    sigma_z: np.ndarray,
    grid: Grid,
    min_count: int = 1,
    reach_cells: float = 0.75,
    breakline_m: float = 0.005,
) -> Dem:
    """DEM of a point cloud: bands elevation, sigma, count.

    A cell's elevation is a plane, fitted by weighted least squares (``np.bincount`` sums) to the
    points of the cell and its eight neighbours and evaluated at the cell's centre. A point's weight
    is its inverse variance times a Gaussian of its distance from that centre (1-sigma
    ``reach_cells`` cells). A plane rather than a mean, because a cell's elevation is the surface at
    its centre: on a 45 degree slope a point 2 cm off the centre is 2 cm off in height, and a cell
    often holds one or two points, not spread evenly. Only cells with ``min_count`` points of their
    own get an elevation (the neighbours shape the plane, they do not extend the coverage). Where
    the neighbourhood's spread is degenerate, or its points scatter about the plane by more than
    ``breakline_m`` RMS or three times their own sigma (a step or a ridge runs through it: 5 mm is
    ten times the survey's dense points' noise and four times what a 1 m radius of curvature gives
    over the Gaussian's reach), the cell's own points decide: their plane with 3 or more points,
    else their weighted mean.
    ``sigma`` is the formal one of the cell's own points, inflated by their scatter about their mean.
    """
    row, col, inside = grid.index(points[:, 0], points[:, 1])
    ok = inside & np.all(np.isfinite(points), axis=1) & np.isfinite(sigma_z) & (sigma_z > 0)
    b = _Binned(grid, row[ok], col[ok], points[ok], 1.0 / sigma_z[ok] ** 2)
    n, w, z = b.n, b.weight, b.xyz[:, 2]
    s = b.sum
    cell = b.row * grid.nx + b.col
    cnt = np.bincount(cell, minlength=n).astype(float)
    sw_own = s(cell, w)
    mean = np.where(sw_own > 0, s(cell, w * z) / np.where(sw_own > 0, sw_own, 1), np.nan)
    s2 = sigma_z[ok] ** 2

    # Neighbourhood sums (and the cell's own points' sums, for the fallback).
    M, rhs = np.zeros((n, 6)), np.zeros((n, 3))  # M: sw, swx, swy, swxx, swxy, swyy (x, y in cells)
    M0, rhs0 = np.zeros((n, 6)), np.zeros((n, 3))
    for own, t, dx, dy, g, m in b.neighbours(reach_cells):
        for acc, ra in ((M, rhs), (M0, rhs0)) if own else ((M, rhs),):
            for k, v in enumerate((g, g * dx, g * dy, g * dx * dx, g * dx * dy, g * dy * dy)):
                acc[:, k] += s(t, v)
            for k, v in enumerate((g * z[m], g * z[m] * dx, g * z[m] * dy)):
                ra[:, k] += s(t, v)
    has = cnt >= max(min_count, 1)
    coef = _planes(M, rhs, has)
    # Where the neighbourhood is not a plane (a trench wall, a bench riser: a breakline through it) its
    # plane would smear the step into the cells beside it; there the cell's own points decide. "Not a
    # plane": its points scatter about it by more than ``breakline_m`` or three times their own noise.
    r2, e2 = np.zeros(n), np.zeros(n)
    for _, t, dx, dy, g, m in b.neighbours(reach_cells):
        r2 += s(t, g * (z[m] - coef[t, 0] - coef[t, 1] * dx - coef[t, 2] * dy) ** 2)
        e2 += s(t, g * s2[m])
    with np.errstate(invalid="ignore", divide="ignore"):
        rms, noise = np.sqrt(r2 / M[:, 0]), np.sqrt(e2 / M[:, 0])
    planar = np.isfinite(coef[:, 0]) & (rms <= np.maximum(breakline_m, 3 * noise))
    own = _planes(M0, rhs0, has & ~planar & (cnt >= 3))
    elev = np.full(n, np.nan)
    elev[has] = mean[has]
    elev[np.isfinite(own[:, 0])] = own[np.isfinite(own[:, 0]), 0]
    elev[planar] = coef[planar, 0]
    sz = np.where(sw_own > 0, np.sqrt(1.0 / np.where(sw_own > 0, sw_own, 1)), np.nan)
    var = s(cell, w * z * z) / np.where(sw_own > 0, sw_own, 1) - mean**2
    sig = np.sqrt(sz**2 + np.maximum(var, 0) / np.maximum(cnt, 1))
    sig[~has] = np.nan
    shape = grid.shape
    return Dem(
        grid,
        {"elevation": elev.reshape(shape), "sigma": sig.reshape(shape), "count": cnt.reshape(shape)},
        tags={"source": "inspect survey"},
    )


@dataclass(frozen=True)
class _Binned:
    """The points that fall inside the grid, with their cells and weights."""

    grid: Grid
    row: np.ndarray
    """(N,) cell row of each point."""
    col: np.ndarray
    """(N,) cell column of each point."""
    xyz: np.ndarray
    """(N, 3) the points."""
    weight: np.ndarray
    """(N,) inverse variance of each point's height."""

    @property
    def n(self) -> int:
        """Cells of the grid."""
        return self.grid.nx * self.grid.ny

    def sum(self, idx: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(n,) sums of ``v`` per cell ``idx``."""
        return np.bincount(idx, v, minlength=self.n)

    def neighbours(self, reach_cells: float):
        """For each of the 9 neighbour offsets: (own cell?, target cell, dx, dy in cells, weight, point index).

        The weight is the point's inverse variance times a Gaussian (1-sigma ``reach_cells``) of its
        distance from the target cell's centre."""
        grid, row, col, p = self.grid, self.row, self.col, self.xyz
        Xc, Yc = grid.centers()
        Xc, Yc = Xc.ravel(), Yc.ravel()
        h = grid.cell_m
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                r, c = row + di, col + dj
                m = np.flatnonzero((r >= 0) & (r < grid.ny) & (c >= 0) & (c < grid.nx))
                t = (r * grid.nx + c)[m]
                dx = (p[m, 0] - Xc[t]) / h
                dy = (p[m, 1] - Yc[t]) / h
                g = self.weight[m] * np.exp(-0.5 * (dx * dx + dy * dy) / reach_cells**2)
                yield di == dj == 0, t, dx, dy, g, m


def _planes(M: np.ndarray, rhs: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Plane coefficients (n, 3) from the sums, NaN where the spread is degenerate or not in ``rows``.

    ``M`` (n, 6): sw, swx, swy, swxx, swxy, swyy per cell; ``rhs`` (n, 3): swz, swzx, swzy."""
    n = len(M)
    A = M[rows][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    ev = np.linalg.eigvalsh(A)
    good = ev[:, 0] > 1e-3 * np.maximum(ev[:, 2], 1e-300)
    coef = np.full((n, 3), np.nan)
    idx = np.flatnonzero(rows)[good]
    coef[idx] = np.linalg.solve(A[good], rhs[rows][good][..., None])[..., 0]
    return coef
