"""A station's surface under a correction: elevation, sigma, count and the Jacobian at site points.

Both the co-registration (on the overlaps' sample points) and the fusion (on the merged grid's cells)
see a station through :func:`sample`: the corrected surface ``z'(q) = z(C^-1(q)) + dz``
(merge/correction.py) and its derivative in the correction, the DEM co-registration's linearisation
extended with the heading:

    dz'/d(dx, dy) = -g,   dz'/ddz = 1,   dz'/ddyaw = -g . J (q - c - (dx, dy))

with ``g`` the corrected surface's gradient at ``q``, ``J`` the quarter turn ``(x, y) -> (-y, x)`` and
``q - c - (dx, dy)`` the lever arm about the corrected station centre.
The gradient is that of the elevation smoothed over ``MergeConfig.gradient_window_m``: differences of
neighbouring noisy cells would give flat ground slopes of several per cent, which the least squares
would take for evidence of horizontal shifts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.dem import Dem, Grid
from .correction import rotate_xy, source_xy


@dataclass(frozen=True)
class StationSurface:
    """One station's DEM prepared for sampling."""

    grid: Grid
    values: np.ndarray
    """(ny, nx, 3) elevation, sigma (site units) and count; NaN = no data."""
    gradient: np.ndarray
    """(ny, nx, 2) dz/dx, dz/dy of the smoothed elevation; NaN where it has no data."""
    centre_xy: np.ndarray
    """(2,) the centre the heading correction turns about, site units."""
    extent: tuple[float, float, float, float]
    """Bounding box of the cells with data, ``(xmin, xmax, ymin, ymax)``, site units."""


@dataclass(frozen=True)
class Sampled:
    """A corrected station surface at N site points."""

    z: np.ndarray
    """(N,) corrected elevation, site units; NaN where the station has no data."""
    sigma: np.ndarray
    """(N,) the cells' sigma, site units."""
    count: np.ndarray
    """(N,) points fused into the cells (nearest cell)."""
    gradient: np.ndarray
    """(N, 2) dz'/dx, dz'/dy of the corrected (smoothed) surface at the points."""
    lever: np.ndarray
    """(N, 2) the points about the corrected station centre, ``q - c - (dx, dy)``, site units."""

    @property
    def jacobian(self) -> np.ndarray:
        """(N, 4) d z' / d (dx, dy, dz, dyaw) with the station's own gradient (see :func:`jacobian`)."""
        return jacobian(self.gradient, self.lever)


def jacobian(gradient: np.ndarray, lever: np.ndarray) -> np.ndarray:
    """``(N, 4)`` d z'/d (dx, dy, dz, dyaw) from the surface's gradient and the lever arms ``(N, 2)``.

    Dimensionless, and site units per radian for dyaw: ``-g . J lever``.
    """
    jac = np.empty((len(gradient), 4))
    jac[:, :2] = -gradient
    jac[:, 2] = 1.0
    jac[:, 3] = gradient[:, 0] * lever[:, 1] - gradient[:, 1] * lever[:, 0]
    return jac


def smoothed_gradient(z: np.ndarray, cell: float, window_cells: int) -> np.ndarray:
    """``(ny, nx, 2)`` dz/dx, dz/dy of ``z`` box-smoothed over ``window_cells`` (NaN-aware), north-up rows."""
    from scipy.ndimage import uniform_filter

    have = np.isfinite(z)
    w = max(1, int(window_cells) | 1)  # odd, so the box is centred
    num = uniform_filter(np.where(have, z, 0.0), w, mode="constant")
    den = uniform_filter(have.astype(np.float64), w, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        zs = np.where(have & (den > 0.25), num / den, np.nan)
    if min(z.shape) < 2:
        return np.full(z.shape + (2,), np.nan)
    d_row, d_col = np.gradient(zs, cell)
    # Row 0 is the largest y: y grows against the row index.
    return np.stack([d_col, -d_row], axis=-1)


def station_surface(dem: Dem, centre_xy: np.ndarray, gradient_window: float) -> StationSurface:
    """Stack a station DEM's bands and its smoothed gradient (``gradient_window`` in site units)."""
    g = dem.grid
    values = np.stack([dem.bands["elevation"], dem.bands["sigma"], dem.bands["count"]], axis=-1).astype(
        np.float64
    )
    window = int(round(gradient_window / g.cell_m))
    have = np.isfinite(values[..., 0])
    rows, cols = np.nonzero(have)
    extent = (
        g.x0_m + cols.min() * g.cell_m,
        g.x0_m + (cols.max() + 1) * g.cell_m,
        g.y0_m + (g.ny - 1 - rows.max()) * g.cell_m,
        g.y0_m + (g.ny - rows.min()) * g.cell_m,
    )
    gradient = smoothed_gradient(values[..., 0], g.cell_m, window)
    return StationSurface(g, values, gradient, np.asarray(centre_xy, float), tuple(float(v) for v in extent))


def _sample(grid: Grid, band: np.ndarray, x: np.ndarray, y: np.ndarray, keep_holes: bool) -> np.ndarray:
    v = grid.sample(band, x, y)
    if not keep_holes:
        return v
    # Where bilinear lacks one of its four cells, the nearest cell: holes do not grow (as site_frame does).
    row, col, inside = grid.index(x, y)
    near = np.where(inside[:, None], band[row, col], np.nan)
    return np.where(np.isfinite(v), v, near)


def sample(surface: StationSurface, theta: np.ndarray, q_xy: np.ndarray, keep_holes: bool = False) -> Sampled:
    """The station's surface corrected by ``theta`` at site points ``q_xy`` ``(N, 2)``.

    ``keep_holes``: where bilinear interpolation lacks a cell, take the nearest one (for gridding), and a
    missing gradient counts as flat; otherwise such points are NaN (for the least squares).
    """
    g = surface.grid
    u = source_xy(theta, surface.centre_xy, q_xy)
    v = _sample(g, surface.values, u[:, 0], u[:, 1], keep_holes)
    grad_u = _sample(g, surface.gradient, u[:, 0], u[:, 1], keep_holes)
    if keep_holes:
        grad_u = np.where(np.isfinite(grad_u), grad_u, 0.0)
    # The count is a number of points: the nearest cell's, never a blend.
    row, col, inside = g.index(u[:, 0], u[:, 1])
    count = np.where(inside & np.isfinite(v[:, 0]), surface.values[row, col, 2], np.nan)
    # The turn is about the vertical: gradients and lever arms turn with the surface.
    lever = np.asarray(q_xy, np.float64) - surface.centre_xy - theta[:2]
    return Sampled(v[:, 0] + theta[2], v[:, 1], count, rotate_xy(grad_u, theta[3]), lever)
