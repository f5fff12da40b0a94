"""Moving DEMs and points between the vehicle frame and site coordinates, at the stages' edges.

The stages work in the vehicle frame (metres, small numbers). A site with a CRS places the vehicle
with ``T_site_vehicle`` (rigid; its translation in the CRS's units). Vehicle metres become site units
by the CRS's scale first, so the map from vehicle to site is the similarity ``M_site_vehicle =
[k R | t]`` with ``k`` = site units per metre (1 for metric CRSs). All of it in float64: at northing
6,580,000 a float32 step is 0.5 m.

A DEM is a surface z(x, y) in its own frame. Moving it to another frame is a resampling, not a
transform of cell centres: for each target cell centre the surface point straight above it (along the
target's z) is found by a fixed-point iteration on the source surface; with a level placement the
first step is exact, and with a tilt t over a slope s each step shrinks the error by about t * s.
Values are interpolated bilinearly where the four source cells hold data and taken from the nearest
cell elsewhere, so holes do not grow.
"""

from __future__ import annotations

import numpy as np

from .geometry import make_T
from .io.dem import Dem, Grid


def similarity(T_site_vehicle: np.ndarray, units_per_m: float = 1.0) -> np.ndarray:
    """``M_site_vehicle`` (4x4): vehicle metres to site coordinates."""
    M = np.array(T_site_vehicle, dtype=np.float64, copy=True)
    M[:3, :3] = M[:3, :3] * units_per_m
    return M


def invert_similarity(M: np.ndarray) -> np.ndarray:
    """Inverse of a similarity ``[k R | t]``."""
    A = M[:3, :3]
    k2 = float(np.mean(np.sum(A * A, axis=0)))  # k^2: columns of k R have length k
    A_inv = A.T / k2
    return make_T(A_inv, -A_inv @ M[:3, 3])


def apply(M: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` mapped by a 4x4 (rigid or similarity) matrix, float64."""
    p = np.asarray(p, np.float64)
    return p @ M[:3, :3].T + M[:3, 3]


def grid_covering(
    roi: tuple[float, float, float, float], M_dst_src: np.ndarray, cell: float, z: float = 0.0
) -> Grid:
    """A north-up grid in the destination frame covering a source-frame rectangle (its corners at height ``z``)."""
    x0, x1, y0, y1 = roi
    c = apply(M_dst_src, np.array([[x0, y0, z], [x1, y0, z], [x0, y1, z], [x1, y1, z]], np.float64))
    return Grid.covering(c[:, 0].min(), c[:, 0].max(), c[:, 1].min(), c[:, 1].max(), cell)


CONTINUOUS = ("elevation", "sigma")
"""Bands interpolated bilinearly; the others (counts, flags, station numbers) take the nearest cell."""


def resample_dem(
    dem: Dem,
    M_dst_src: np.ndarray,
    grid: Grid,
    crs: str | None,
    tags: dict | None = None,
    iterations: int = 6,
) -> Dem:
    """The surface of ``dem`` (in frame src) on ``grid`` (in frame dst), all its bands.

    Parameters
    ----------
    dem : the source DEM; its ``elevation`` band is the surface, ``sigma`` (if any) is vertical.
    M_dst_src : 4x4 rigid or similarity matrix from the source frame to the destination frame.
    grid : destination grid; ``crs`` and ``tags`` label the result (None crs = vehicle frame).
    """
    M_src_dst = invert_similarity(M_dst_src)
    A, b = M_src_dst[:3, :3], M_src_dst[:3, 3]
    X, Y = grid.centers()
    x, y = X.ravel(), Y.ravel()
    src = dem.grid
    zs = dem.elevation.astype(np.float64)

    def sample(band: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        # Bilinear where the four neighbours hold data, else the nearest cell: a DEM with holes keeps
        # every cell it had instead of losing a border around each hole.
        v = src.sample(band, px, py)
        row, col, inside = src.index(px, py)
        near = np.where(inside, band[row, col], np.nan)
        return np.where(np.isfinite(v), v, near)

    def src_xy(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = np.stack([x, y, z], axis=1)
        p = q @ A.T + b
        return p[:, 0], p[:, 1], p[:, 2]

    # z of the destination point whose source image lies on the surface: p_z(z) = Zs(p_x(z), p_y(z)).
    z = np.zeros_like(x)
    px, py, pz = src_xy(z)
    z = z + (sample(zs, px, py) - pz) / A[2, 2]
    for _ in range(iterations - 1):
        px, py, pz = src_xy(z)
        z = z + (sample(zs, px, py) - pz) / A[2, 2]
    px, py, _ = src_xy(z)
    z = np.where(np.isfinite(sample(zs, px, py)), z, np.nan)
    # The destination's vertical per source vertical: a height difference dz_src is dz_src / A[2, 2].
    bands = {"elevation": z.reshape(grid.shape).astype(np.float32)}
    row, col, inside = src.index(px, py)
    for name, band in dem.bands.items():
        if name == "elevation":
            continue
        if name in CONTINUOUS:
            v = sample(band.astype(np.float64), px, py) / abs(A[2, 2])
        else:
            v = np.where(inside, band[row, col].astype(np.float64), np.nan)
        bands[name] = np.where(np.isfinite(z), v, np.nan).reshape(grid.shape).astype(np.float32)
    return Dem(grid, bands, crs, tags if tags is not None else dem.tags)
