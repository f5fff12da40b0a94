"""Fusing the corrected stations into one DEM: inverse variance, with the placement error they share.

Each station is resampled onto the merged grid with its correction (bilinear, the nearest cell where a
neighbour is missing, so holes do not grow). A station's value in a cell has two errors:

- its cell's own error, variance ``c_s = sigma_cell^2`` (the survey's sigma band), independent between
  cells and stations;
- the error left in its placement after co-registration, ``e_s(q) = a_s(q) . delta_s`` with ``a_s`` the
  Jacobian of merge/surface.py (slope times horizontal error, the vertical error, slope times lever arm
  times heading error) and ``delta_s`` the correction's error, covariance ``C_ss``. It is the same
  ``delta_s`` for every cell of the station, and after the joint adjustment the stations' errors are
  correlated (``C_st``): the common motion the prior decides is shared by all of them.

In a cell seen by stations ``s = 1..k`` the values' covariance is therefore
``Sigma_st = delta_st c_s + a_s C_st a_t``, not diagonal. The fused value is the weighted mean with the
generalised least-squares weights ``w = Sigma^-1 1 / (1^T Sigma^-1 1)`` and its variance
``w^T Sigma w`` (``= 1 / (1^T Sigma^-1 1)``): with uncorrelated stations that is inverse-variance
fusion of ``c_s + a_s C_ss a_s``, and with correlated ones it neither averages the shared placement error
down (as ``1 / sum(1 / Sigma_ss)`` would) nor ends above the best single station's. Weights that would
come out negative (strongly correlated stations, an extrapolation) are clipped to zero; with two
stations that leaves the better one alone, so the bound holds there too. Cells are
grouped by the set of stations that see them, and each group is one batched solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.dem import Dem, Grid
from .correction import apply
from .surface import StationSurface, sample

BANDS = ("elevation", "sigma", "count", "station")
"""The merged DEM's bands; ``station`` is the 1-based number of the station with the largest weight."""


@dataclass(frozen=True)
class Fused:
    """The merged DEM and how much of it more than one station saw."""

    dem: Dem
    """Bands elevation, sigma (site units), count (points), station (1-based id); NaN = no data."""
    cells: int
    """Cells with data."""
    shared_cells: int
    """Cells two or more stations contributed to."""
    station_cells: tuple[int, ...]
    """Cells each station contributed to."""


def corrected_extent(surface: StationSurface, theta: np.ndarray) -> tuple[float, float, float, float]:
    """Bounding box ``(xmin, xmax, ymin, ymax)`` of a station's data after its correction."""
    x0, x1, y0, y1 = surface.extent
    c = np.array([[x0, y0, 0], [x1, y0, 0], [x0, y1, 0], [x1, y1, 0]], np.float64)
    p = apply(theta, surface.centre_xy, c)
    return p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()


def merged_grid(surfaces: list[StationSurface], theta: np.ndarray, cell: float) -> Grid:
    """A north-up grid of edge ``cell`` over every corrected station."""
    e = np.array([corrected_extent(s, t) for s, t in zip(surfaces, theta, strict=True)])
    return Grid.covering(e[:, 0].min(), e[:, 1].max(), e[:, 2].min(), e[:, 3].max(), cell)


def _window(grid: Grid, extent: tuple[float, float, float, float]) -> tuple[slice, slice]:
    """Rows and columns of ``grid`` covering ``extent``."""
    x0, x1, y0, y1 = extent
    c0 = max(0, int(np.floor((x0 - grid.x0_m) / grid.cell_m)))
    c1 = min(grid.nx, int(np.ceil((x1 - grid.x0_m) / grid.cell_m)))
    r0 = max(0, grid.ny - int(np.ceil((y1 - grid.y0_m) / grid.cell_m)))
    r1 = min(grid.ny, grid.ny - int(np.floor((y0 - grid.y0_m) / grid.cell_m)))
    return slice(r0, r1), slice(c0, c1)


@dataclass(frozen=True)
class _Layer:
    """A corrected station on its window of the merged grid (arrays of the window's shape)."""

    rows: slice
    cols: slice
    ok: np.ndarray
    z: np.ndarray
    var_cell: np.ndarray
    jac: np.ndarray
    """(h, w, 4) the Jacobian of merge/surface.py: how the correction's error moves each cell."""
    count: np.ndarray


def _layer(surface: StationSurface, theta: np.ndarray, grid: Grid) -> _Layer:
    rows, cols = _window(grid, corrected_extent(surface, theta))
    # The window's centres only: the whole grid's per station would make the cost grow as S x cells.
    xs, ys = np.meshgrid(
        grid.x0_m + (np.arange(cols.start, cols.stop) + 0.5) * grid.cell_m,
        grid.y0_m + (grid.ny - np.arange(rows.start, rows.stop) - 0.5) * grid.cell_m,
    )
    shape = xs.shape
    s = sample(surface, theta, np.stack([xs.ravel(), ys.ravel()], axis=1), keep_holes=True)
    ok = np.isfinite(s.z) & np.isfinite(s.sigma)
    return _Layer(
        rows,
        cols,
        ok.reshape(shape),
        np.where(ok, s.z, 0.0).reshape(shape),
        np.where(ok, s.sigma**2, 0.0).reshape(shape),
        np.where(ok[:, None], s.jacobian, 0.0).reshape(shape + (4,)),
        np.where(ok, np.nan_to_num(s.count), 0.0).reshape(shape),
    )


def _groups(layers: list[_Layer], grid: Grid) -> list[tuple[np.ndarray, list[int]]]:
    """Cells grouped by the set of stations that hold data there: (flat cell indices, station indices)."""
    words = (len(layers) + 63) // 64
    cover = np.zeros((grid.ny, grid.nx, words), np.uint64)
    for k, L in enumerate(layers):
        cover[L.rows, L.cols, k // 64] |= L.ok.astype(np.uint64) << np.uint64(k % 64)
    cover = cover.reshape(-1, words)
    cells = np.flatnonzero(cover.any(axis=1))
    if not len(cells):
        return []
    keys, inverse = np.unique(cover[cells], axis=0, return_inverse=True)
    order = np.argsort(inverse.ravel(), kind="stable")
    bounds = np.cumsum(np.bincount(inverse.ravel(), minlength=len(keys)))[:-1]
    out = []
    for key, idx in zip(keys, np.split(cells[order], bounds), strict=True):
        members = [k for k in range(len(layers)) if int(key[k // 64]) >> (k % 64) & 1]
        out.append((idx, members))
    return out


def fuse(
    surfaces: list[StationSurface], theta: np.ndarray, covariance: np.ndarray, grid: Grid, crs: str
) -> Fused:
    """The merged DEM of the corrected stations on ``grid`` (see the module for the weights and sigma).

    Parameters
    ----------
    surfaces : the stations.
    theta : (S, 4) their corrections.
    covariance : (4S, 4S) the corrections' covariance (merge/coregister.py).
    grid : the merged grid (:func:`merged_grid`); ``crs`` labels the result.
    """
    layers = [_layer(s, t, grid) for s, t in zip(surfaces, theta, strict=True)]
    n = grid.nx * grid.ny
    elevation, var, count, station = (np.full(n, np.nan) for _ in range(4))
    shared = 0
    for cells, members in _groups(layers, grid):
        k = len(members)
        row, col = np.divmod(cells, grid.nx)
        z = np.empty((len(cells), k))
        c = np.empty((len(cells), k))
        A = np.empty((len(cells), k, 4))
        cnt = np.zeros(len(cells))
        for m, s in enumerate(members):
            L = layers[s]
            r, q = row - L.rows.start, col - L.cols.start
            z[:, m], c[:, m], A[:, m], cnt = L.z[r, q], L.var_cell[r, q], L.jac[r, q], cnt + L.count[r, q]
        blocks = np.array(
            [[covariance[4 * s : 4 * s + 4, 4 * t : 4 * t + 4] for t in members] for s in members]
        )
        # The covariance of the k stations' values in each cell: own cell noise plus shared placement.
        Sigma = np.einsum("nsi,stij,ntj->nst", A, blocks, A)
        Sigma[:, np.arange(k), np.arange(k)] += c
        if k == 1:
            w = np.ones((len(cells), 1))
        else:
            shared += len(cells)
            x = np.linalg.solve(Sigma, np.ones((len(cells), k, 1)))[..., 0]
            # Strongly correlated stations would get negative weights (an extrapolation): not for heights.
            w = np.clip(x / x.sum(axis=1, keepdims=True), 0.0, None)
            w /= w.sum(axis=1, keepdims=True)
        elevation[cells] = np.sum(w * z, axis=1)
        var[cells] = np.einsum("ns,nst,nt->n", w, Sigma, w)
        count[cells] = cnt
        station[cells] = np.asarray(members)[np.argmax(w, axis=1)] + 1
    shape = grid.shape
    bands = {
        "elevation": elevation.reshape(shape).astype(np.float32),
        "sigma": np.sqrt(np.maximum(var, 0.0)).reshape(shape).astype(np.float32),
        "count": count.reshape(shape).astype(np.float32),
        "station": station.reshape(shape).astype(np.float32),
    }
    dem = Dem(grid, bands, crs, {"source": "inspect merge"})
    cells = int(np.isfinite(elevation).sum())
    return Fused(dem, cells, shared, tuple(int(L.ok.sum()) for L in layers))
