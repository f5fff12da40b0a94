"""Fusing the corrected stations into one DEM: inverse-variance weights, sigma with the shared placement.

Each station is resampled onto the merged grid with its correction (bilinear, the nearest cell where a
neighbour is missing, so holes do not grow). A station's value in a cell has two errors:

- its cell's own error, variance ``sigma_cell^2`` (the survey's sigma band), independent between cells
  and stations;
- the error left in its placement after co-registration, ``e_s(q) = a_s(q) . delta_s`` with ``a_s`` the
  Jacobian of merge/surface.py (slope times horizontal error, the vertical error, slope times lever arm
  times heading error) and ``delta_s`` the correction's error, covariance ``C_ss``. It is the same
  ``delta_s`` for every cell of the station, and after a joint adjustment the stations' errors are
  correlated (``C_st``: the common motion the prior decides is shared by all of them).

Weights are inverse variances of the sum, ``w_s = 1 / (sigma_cell^2 + a_s C_ss a_s)``; the fused value is
``z = sum_s alpha_s z_s`` with ``alpha_s = w_s / sum w``. Its variance is that of this weighted sum, with
the correlations: ``sum_s alpha_s^2 sigma_cell_s^2 + b^T C b`` where ``b`` stacks ``alpha_s a_s`` over
the stations, i.e. the cross terms ``2 alpha_s alpha_t a_s C_st a_t`` of overlapping stations included.
So cells seen twice average their cell noise down but not the placement error both stations share;
``1 / sum w`` would claim that too.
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
    rows: slice
    cols: slice
    ok: np.ndarray
    z: np.ndarray
    var_cell: np.ndarray
    weight: np.ndarray
    jac: np.ndarray
    count: np.ndarray


def _layer(surface: StationSurface, theta: np.ndarray, cov: np.ndarray, grid: Grid) -> _Layer:
    rows, cols = _window(grid, corrected_extent(surface, theta))
    # The window's centres only: the whole grid's per station would make the cost grow as S x cells.
    xs, ys = np.meshgrid(
        grid.x0_m + (np.arange(cols.start, cols.stop) + 0.5) * grid.cell_m,
        grid.y0_m + (grid.ny - np.arange(rows.start, rows.stop) - 0.5) * grid.cell_m,
    )
    shape = xs.shape
    s = sample(surface, theta, np.stack([xs.ravel(), ys.ravel()], axis=1), keep_holes=True)
    ok = np.isfinite(s.z) & np.isfinite(s.sigma)
    var_cell = np.where(ok, s.sigma**2, 0.0)
    jac = np.where(ok[:, None], s.jacobian, 0.0)
    var_place = np.einsum("ni,ij,nj->n", jac, cov, jac)
    total = var_cell + var_place
    weight = np.divide(1.0, total, out=np.zeros_like(total), where=ok & (total > 0))
    return _Layer(
        rows,
        cols,
        ok.reshape(shape),
        np.where(ok, s.z, 0.0).reshape(shape),
        var_cell.reshape(shape),
        weight.reshape(shape),
        jac.reshape(shape + (4,)),
        np.where(ok, np.nan_to_num(s.count), 0.0).reshape(shape),
    )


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
    W = np.zeros(grid.shape)
    WZ = np.zeros(grid.shape)
    count = np.zeros(grid.shape)
    seen = np.zeros(grid.shape, np.int64)
    best = np.zeros(grid.shape)
    station = np.zeros(grid.shape)
    layers = []
    for k, (s, t) in enumerate(zip(surfaces, theta, strict=True)):
        L = _layer(s, t, covariance[4 * k : 4 * k + 4, 4 * k : 4 * k + 4], grid)
        win = (L.rows, L.cols)
        W[win] += L.weight
        WZ[win] += L.weight * L.z
        count[win] += L.count
        seen[win] += L.ok
        better = L.weight > best[win]
        best[win] = np.where(better, L.weight, best[win])
        station[win] = np.where(better, k + 1, station[win])
        layers.append(L)
    have = W > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        Winv = np.where(have, 1.0 / W, 0.0)
    var = np.zeros(grid.shape)
    scaled = []
    for L in layers:
        win = (L.rows, L.cols)
        alpha = L.weight * Winv[win]
        var[win] += alpha**2 * L.var_cell
        scaled.append(L.jac * alpha[..., None])
    for k, (L, b) in enumerate(zip(layers, scaled, strict=True)):
        C = covariance[4 * k : 4 * k + 4, 4 * k : 4 * k + 4]
        var[L.rows, L.cols] += np.einsum("...i,ij,...j->...", b, C, b)
        for m in range(k + 1, len(layers)):
            M = layers[m]
            r0, r1 = max(L.rows.start, M.rows.start), min(L.rows.stop, M.rows.stop)
            c0, c1 = max(L.cols.start, M.cols.start), min(L.cols.stop, M.cols.stop)
            if r0 >= r1 or c0 >= c1:
                continue
            bk = b[r0 - L.rows.start : r1 - L.rows.start, c0 - L.cols.start : c1 - L.cols.start]
            bm = scaled[m][r0 - M.rows.start : r1 - M.rows.start, c0 - M.cols.start : c1 - M.cols.start]
            C_km = covariance[4 * k : 4 * k + 4, 4 * m : 4 * m + 4]
            var[r0:r1, c0:c1] += 2.0 * np.einsum("...i,ij,...j->...", bk, C_km, bm)
    nan = np.float32(np.nan)
    bands = {
        "elevation": np.where(have, WZ * Winv, nan).astype(np.float32),
        "sigma": np.where(have, np.sqrt(np.maximum(var, 0.0)), nan).astype(np.float32),
        "count": np.where(have, count, nan).astype(np.float32),
        "station": np.where(have, station, nan).astype(np.float32),
    }
    dem = Dem(grid, bands, crs, {"source": "inspect merge"})
    return Fused(dem, int(have.sum()), int((seen >= 2).sum()), tuple(int(L.ok.sum()) for L in layers))
