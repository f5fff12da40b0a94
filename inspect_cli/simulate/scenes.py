"""Terrain of the simulated scenes: a design surface and the as-built surface that departs from it.

Scenes follow the paper's Table II (smooth slope, slope with a crater, uneven slope, flat ground) and
its experiment (a 45 degree upward slope, 3.5 m wide and 1.5 m high, cut into gravel and soil).
All heights are in the vehicle frame (x forward, y left, z up, metres) on a regular grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError
from ..io.dem import Grid

SCENES = ("smooth-slope", "crater-slope", "uneven-slope", "flat", "cut-45")
EXTENT_M = (-3.0, 12.0, -9.0, 9.0)
"""xmin, xmax, ymin, ymax of the simulated terrain, vehicle frame."""


@dataclass(frozen=True)
class Terrain:
    scene: str
    grid: Grid
    """Cell centres are the mesh vertices."""
    design_m: np.ndarray
    """(ny, nx) design elevation."""
    asbuilt_m: np.ndarray
    """(ny, nx) as-built elevation (the truth every stage is measured against)."""
    stones: np.ndarray
    """(K, 4) stones as x, y, diameter (m), albedo factor; drives both geometry and texture."""
    roi: tuple[float, float, float, float]
    """xmin, xmax, ymin, ymax of the region the survey inspects."""


def _softramp(x: np.ndarray, x0: float, x1: float, h: float, r: float = 0.15) -> np.ndarray:
    """Elevation of a ramp from (x0, 0) to (x1, h), flat either side, corners rounded over ``r`` metres."""
    s = h / (x1 - x0)

    def softplus(u):
        return r * np.logaddexp(0.0, u / r)

    return s * (softplus(x - x0) - softplus(x - x1))


def design_height(scene: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Design elevation of ``scene`` at points (any shape)."""
    if scene not in SCENES:
        raise ParameterError(
            f"unknown scene '{scene}' (choose one of: {', '.join(SCENES)})", parameter="scene"
        )
    if scene == "flat":
        return np.zeros_like(x)
    if scene in ("smooth-slope", "crater-slope", "uneven-slope"):
        # Upward slope 1:1.73 (30 deg) from a toe at x = 5 m to a 1.5 m bench.
        return _softramp(x, 5.0, 5.0 + 1.5 / np.tan(np.radians(30.0)), 1.5)
    # cut-45: a 1.5 m bank ahead, with a 3.5 m wide cut whose face rises at 45 deg from x = 5.5 m.
    bank = _softramp(x, 4.0, 4.8, 1.5)
    face = _softramp(x, 5.5, 7.0, 1.5, r=0.05)
    w = 1.75
    # Side walls of the cut at about 60 deg: blend between face and bank over 0.87 m.
    t = np.clip((np.abs(y) - w) / 0.87, 0.0, 1.0)
    t = t * t * (3 - 2 * t)
    return face * (1 - t) + np.maximum(bank, face) * t


def _smooth_noise(shape: tuple[int, int], corr_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std noise correlated over ``corr_px`` cells."""
    n = rng.normal(size=shape).astype(np.float32)
    k = int(2 * round(3 * corr_px) + 1)
    s = cv2.GaussianBlur(n, (k, k), corr_px, borderType=cv2.BORDER_REFLECT)
    return (s / (s.std() + 1e-12)).astype(np.float64)


def extent_m(length_m: float = 0.0) -> tuple[float, float, float, float]:
    """``EXTENT_M`` extended by ``length_m`` along +y: the landscape of a job of stations along the cut."""
    x0, x1, y0, y1 = EXTENT_M
    return (x0, x1, y0, y1 + length_m)


def make_stones(scene: str, grid: Grid, rng: np.random.Generator, length_m: float = 0.0) -> np.ndarray:
    """Gravel up to 10 cm: a power-law size distribution (many small, few large), over ``extent_m(length_m)``."""
    x0, x1, y0, y1 = extent_m(length_m)
    area = (x1 - x0) * (y1 - y0)
    density = 80.0 if scene in ("uneven-slope", "cut-45") else 40.0  # stones >= 2 cm per m2
    k = rng.poisson(density * area)
    d = 0.02 * (1 - rng.random(k)) ** (-1 / 1.6)
    d = d[d <= 0.10]
    k = d.size
    return np.stack([rng.uniform(x0, x1, k), rng.uniform(y0, y1, k), d, rng.uniform(0.45, 1.6, k)], axis=1)


def splat(grid: Grid, xs: np.ndarray, ys: np.ndarray, values: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """Sum of Gaussian bumps of peak ``values`` and 1-sigma ``radius_m`` on ``grid``, by size class (vectorised)."""
    out = np.zeros(grid.shape, np.float32)
    r_px = radius_m / grid.cell_m
    classes = np.unique(np.clip(np.round(np.log2(np.maximum(r_px, 0.25)) * 2) / 2, -2, 8))
    cls_of = np.clip(np.round(np.log2(np.maximum(r_px, 0.25)) * 2) / 2, -2, 8)
    for c in classes:  # a handful of size classes, not a loop over stones
        m = cls_of == c
        row, col, inside = grid.index(xs[m], ys[m])
        flat = row[inside] * grid.nx + col[inside]
        img = (
            np.bincount(flat, values[m][inside], minlength=grid.nx * grid.ny)
            .reshape(grid.shape)
            .astype(np.float32)
        )
        sigma = float(2.0**c)
        if sigma < 0.5:
            out += img
            continue
        k = int(2 * np.ceil(3 * sigma) + 1)
        out += cv2.GaussianBlur(img, (k, k), sigma) * np.float32(2 * np.pi * sigma**2)
    return out.astype(np.float64)


def make_terrain(scene: str, cell_m: float, rng: np.random.Generator, length_m: float = 0.0) -> Terrain:
    """Design and as-built heights of ``scene`` on a grid of ``cell_m``.

    ``length_m`` (a whole number of cells) extends the landscape along +y beyond ``EXTENT_M``: the
    ground of a job of stations along the cut, each station a window of it (``station_window``). The
    random draws are the grid's, so a landscape of another length is another landscape; ``length_m``
    0 gives the single site's exactly.
    """
    x0, x1, y0, y1 = EXTENT_M
    grid = Grid.covering(x0, x1, y0, y1, cell_m)
    extra = _cells(length_m, cell_m)
    if extra:
        grid = Grid(grid.x0_m, grid.y0_m, grid.cell_m, grid.nx, grid.ny + extra)
    X, Y = grid.centers()
    design = design_height(scene, X, Y)
    per_m = 1.0 / cell_m
    # Under/over-cut patches of a few cm, correlated over about 0.6 m, as a bucket leaves them.
    dev = 0.02 * _smooth_noise(grid.shape, 0.6 * per_m, rng)
    if scene == "uneven-slope":
        dev += 0.05 * _smooth_noise(grid.shape, 0.35 * per_m, rng)
    if scene == "crater-slope":
        cx, cy, r = 6.2, -1.2, 0.8
        rr = np.hypot(X - cx, Y - cy) / r
        dev -= 0.25 * np.exp(-(rr**4))
    # Spoil pile at the side of the working area.
    dev += 0.35 * np.exp(-(((X - 3.6) ** 2 + (Y + 5.3) ** 2) / (2 * 0.5**2)))
    stones = make_stones(scene, grid, rng, length_m)
    # Stones stand about 40% of their diameter proud of the soil.
    gravel = splat(grid, stones[:, 0], stones[:, 1], 0.4 * stones[:, 2], stones[:, 2] / 3.0)
    asbuilt = design + dev + gravel
    roi = (3.5, 9.5, -6.5, 6.5)
    return Terrain(scene, grid, design, asbuilt, stones, roi)


def _cells(length_m: float, cell_m: float) -> int:
    """``length_m`` as a whole number of ``cell_m`` cells, or a ParameterError."""
    n = int(round(length_m / cell_m))
    if n < 0 or abs(n * cell_m - length_m) > 1e-9:
        raise ParameterError(
            f"length_m {length_m} is not a whole number of {cell_m} m terrain cells", parameter="length_m"
        )
    return n


def station_window(terrain: Terrain, offset_m: float) -> Terrain:
    """The ``EXTENT_M`` window of a long landscape seen from a vehicle standing ``offset_m`` along +y.

    The window's heights are the landscape's own cells (``offset_m`` a whole number of cells), in the
    station's vehicle frame: the ground two stations share is the same ground, cell for cell.
    """
    g = terrain.grid
    base = Grid.covering(*EXTENT_M, g.cell_m)
    k = _cells(offset_m, g.cell_m)
    top = g.ny - base.ny - k  # rows count from the largest y
    if top < 0 or base.nx != g.nx:
        raise ParameterError(
            f"offset_m {offset_m} is beyond the landscape ({g.ny * g.cell_m:g} m along y)",
            parameter="offset_m",
        )
    rows = slice(top, top + base.ny)
    stones = terrain.stones - np.array([0.0, offset_m, 0.0, 0.0])
    x0, x1, y0, y1 = terrain.roi
    return Terrain(
        terrain.scene, base, terrain.design_m[rows], terrain.asbuilt_m[rows], stones, (x0, x1, y0, y1)
    )


def albedo_raster(
    terrain: Terrain, cell_m: float, rng: np.random.Generator, length_m: float = 0.0
) -> tuple[Grid, np.ndarray]:
    """Soil texture: multi-scale noise (4 octaves from 1.5 cm to 40 cm) plus the stones, in [0.05, 1],
    over ``extent_m(length_m)``."""
    x0, x1, y0, y1 = extent_m(length_m)
    g = Grid.covering(x0, x1, y0, y1, cell_m)
    a = np.zeros(g.shape)
    # Soil has strong fine texture (grains, clods, crumbs): the fine octaves are nearly as strong as the
    # coarse ones, which is what lets an 11x11 px patch be tracked. Octaves finer than the raster are skipped.
    for scale_m, w in ((0.4, 1.0), (0.12, 0.7), (0.04, 0.6), (0.015, 0.55), (0.006, 0.45)):
        if scale_m / cell_m >= 0.7:
            a += w * _smooth_noise(g.shape, scale_m / cell_m, rng)
    a = 0.45 + 0.07 * a
    s = terrain.stones
    stone = splat(g, s[:, 0], s[:, 1], s[:, 3] - 1.0, s[:, 2] / 2.5)
    a = a * (1.0 + np.clip(stone, -0.6, 0.8))
    return g, np.clip(a, 0.05, 1.0).astype(np.float32)
