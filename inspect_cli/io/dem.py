"""Elevation grids (DEMs) as GeoTIFF (rasterio) and .npz.

A grid is axis-aligned in the vehicle frame (x forward, y left): cell (row, col) has its centre at
x = x0_m + (col + 0.5) * cell_m, y = y0_m + (ny - row - 0.5) * cell_m, i.e. row 0 is the largest y,
as a north-up raster with x as easting and y as northing. Bands are float32; NaN is "no data".
rasterio is used rather than tifffile because it writes the georeferencing (transform, CRS, band
descriptions, nodata) that GIS tools read.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .atomic import atomic_path

FILL_CELLS = 3
"""How far (cells) :meth:`Grid.sample_at_points` looks across a hole in the DEM: at 5 cm, 15 cm all round (a hole of 3 x 3 cells is bridged)."""


@dataclass(frozen=True)
class PointSample:
    """A band at a few points (:meth:`Grid.sample_at_points`)."""

    value: np.ndarray
    """(N,) the band there; NaN: no data (off the grid, past the DEM's edge, in a wide hole or beside a step)."""
    bridged: np.ndarray
    """(N,) bool: in a hole, from the plane through the cells about it."""
    sigma: np.ndarray
    """(N,) the ``sigma`` band there (NaN without one); bridged, its cells' with the plane's RMS in quadrature."""
    gradient: np.ndarray
    """(N, 2) the bridging plane's d/dx, d/dy (NaN where not bridged), band units per coordinate unit."""


@dataclass(frozen=True)
class Grid:
    """A regular grid in the vehicle frame."""

    x0_m: float
    """Smallest x of the grid's edge."""
    y0_m: float
    """Smallest y of the grid's edge."""
    cell_m: float
    """Edge of one square cell."""
    nx: int
    """Columns (along x)."""
    ny: int
    """Rows (along y, row 0 at the largest y)."""

    @staticmethod
    def covering(xmin: float, xmax: float, ymin: float, ymax: float, cell_m: float) -> Grid:
        x0 = np.floor(xmin / cell_m) * cell_m
        y0 = np.floor(ymin / cell_m) * cell_m
        return Grid(
            float(x0),
            float(y0),
            float(cell_m),
            int(np.ceil((xmax - x0) / cell_m)),
            int(np.ceil((ymax - y0) / cell_m)),
        )

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every cell centre, each ``(ny, nx)``."""
        xs = self.x0_m + (np.arange(self.nx) + 0.5) * self.cell_m
        ys = self.y0_m + (self.ny - np.arange(self.ny) - 0.5) * self.cell_m
        return np.meshgrid(xs, ys)

    def index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row, column and inside-mask of points; rows/cols are clipped where outside."""
        # A NaN coordinate (no data) lands outside the grid rather than on an undefined integer.
        fx = np.nan_to_num(
            (np.asarray(x, float) - self.x0_m) / self.cell_m, nan=-1.0, posinf=-1.0, neginf=-1.0
        )
        fy = np.nan_to_num(
            (np.asarray(y, float) - self.y0_m) / self.cell_m, nan=-1.0, posinf=-1.0, neginf=-1.0
        )
        col = np.floor(fx).astype(np.int64)
        row = self.ny - 1 - np.floor(fy).astype(np.int64)
        inside = (col >= 0) & (col < self.nx) & (row >= 0) & (row < self.ny)
        return np.clip(row, 0, self.ny - 1), np.clip(col, 0, self.nx - 1), inside

    def sample(self, band: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of ``band`` at points; NaN outside the grid or next to no-data.

        ``band`` is ``(ny, nx)``, or ``(ny, nx, k)`` for k values per cell interpolated with the same
        weights (the result then has a trailing axis of k)."""
        # NaN coordinates (no data) become -1: outside, so NaN comes out, without an undefined cast.
        fx = np.nan_to_num(
            (np.asarray(x, float) - self.x0_m) / self.cell_m - 0.5, nan=-1.0, posinf=-1.0, neginf=-1.0
        )
        fy = np.nan_to_num(
            self.ny - 0.5 - (np.asarray(y, float) - self.y0_m) / self.cell_m,
            nan=-1.0,
            posinf=-1.0,
            neginf=-1.0,
        )
        tail = band.shape[2:]
        if self.nx < 2 or self.ny < 2:
            return np.full(np.broadcast_shapes(np.shape(fx), np.shape(fy)) + tail, np.nan)
        # Inside the hull of the cell centres, the last row and column included (there the weight is 1).
        ok = (fx >= 0) & (fx <= self.nx - 1) & (fy >= 0) & (fy <= self.ny - 1)
        c0 = np.clip(np.floor(fx).astype(np.int64), 0, self.nx - 2)
        r0 = np.clip(np.floor(fy).astype(np.int64), 0, self.ny - 2)
        extra = (np.newaxis,) * len(tail)
        ax = (fx - c0)[(..., *extra)]
        ay = (fy - r0)[(..., *extra)]
        v = (
            band[r0, c0] * (1 - ax) * (1 - ay)
            + band[r0, c0 + 1] * ax * (1 - ay)
            + band[r0 + 1, c0] * (1 - ax) * ay
            + band[r0 + 1, c0 + 1] * ax * ay
        )
        return np.where(ok[(..., *extra)], v, np.nan)

    def sample_at_points(
        self,
        band: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        sigma: np.ndarray | None = None,
        breakline: float = np.inf,
        fill_cells: int = FILL_CELLS,
    ) -> PointSample:
        """``band`` (ny, nx) at a few surveyed points (control points), small holes bridged.

        Bilinear where the four cells about the point hold data; else the point's own cell; else, when the
        cell is a hole, a least-squares plane through the cells with data within ``fill_cells`` cells,
        provided those lie on every side of the point (each quadrant about it holds one: the plane then
        interpolates across the hole, it never extrapolates past the DEM's edge) and lie on a plane: their
        RMS about it at most ``breakline`` or three times their own noise (``sigma``, same shape as ``band``),
        as the survey's gridder decides (``survey.gridding``). A hole beside a step (the shadow at a riser's
        foot) is not bridged: the plane through both levels would be neither. NaN otherwise.

        A 5 cm DEM has single empty cells inside the surveyed area (a cell no point fell in); a rover's
        point there is on the survey, and leaving it out would drop it from a fit of a few points.
        ``x``, ``y``: (N,) coordinates."""
        band = np.asarray(band, dtype=np.float64)
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        sg = None if sigma is None else np.asarray(sigma, dtype=np.float64)
        v = self.sample(band, x, y)
        s = np.full(len(x), np.nan) if sg is None else self.sample(sg, x, y)
        row, col, inside = self.index(x, y)
        own = np.isnan(v) & inside
        v = np.where(own, band[row, col], v)
        if sg is not None:
            s = np.where(own, sg[row, col], s)
        bridged, grad = np.zeros(len(x), bool), np.full((len(x), 2), np.nan)
        hole = np.flatnonzero(inside & ~np.isfinite(v))
        if hole.size == 0 or fill_cells < 1:
            return PointSample(v, bridged, s, grad)
        # A (holes, K) window of cell offsets about each hole; cells off the grid count as no data.
        d = np.arange(-fill_cells, fill_cells + 1)
        dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
        r = row[hole, None] + dr[None, :]
        c = col[hole, None] + dc[None, :]
        on = (r >= 0) & (r < self.ny) & (c >= 0) & (c < self.nx)
        rc = np.clip(r, 0, self.ny - 1), np.clip(c, 0, self.nx - 1)
        z = band[rc]
        # Offsets from the point in cells (rows run towards -y): the normal equations stay well scaled.
        cx = (self.x0_m + (c + 0.5) * self.cell_m - x[hole, None]) / self.cell_m
        cy = (self.y0_m + (self.ny - r - 0.5) * self.cell_m - y[hole, None]) / self.cell_m
        use = on & np.isfinite(z) & (np.hypot(dr, dc)[None, :] <= fill_cells + 1e-9)
        quadrants = np.stack(
            [
                use & (cx >= 0) & (cy >= 0),
                use & (cx < 0) & (cy >= 0),
                use & (cx < 0) & (cy < 0),
                use & (cx >= 0) & (cy < 0),
            ]
        ).any(axis=2)
        # Plane z = a + b dx + c dy about the point: its value there is a.
        w = use.astype(np.float64)
        zu = np.where(use, z, 0.0)
        A = np.stack([np.ones_like(cx), cx, cy], axis=2)
        N = np.einsum("hk,hki,hkj->hij", w, A, A)
        ok = quadrants.all(axis=0) & (np.abs(np.linalg.det(N)) > 1e-9)
        N[~ok] = np.eye(3)
        coef = np.linalg.solve(N, np.einsum("hk,hki,hk->hi", w, A, zu)[..., None])[..., 0]
        n = np.maximum(w.sum(axis=1), 1.0)
        rms = np.sqrt(np.sum(w * (zu - np.einsum("hki,hi->hk", A, coef)) ** 2, axis=1) / n)
        noise = np.zeros(len(hole)) if sg is None else np.sqrt(np.nansum(w * sg[rc] ** 2, axis=1) / n)
        ok &= rms <= np.maximum(breakline, 3 * noise)
        v[hole] = np.where(ok, coef[:, 0], np.nan)
        bridged[hole] = ok
        # What the plane leaves unexplained is the bridged height's error too (the hole hides the rest).
        s[hole] = np.where(ok, np.hypot(noise, rms), np.nan) if sg is not None else np.nan
        grad[hole] = np.where(ok[:, None], coef[:, 1:] / self.cell_m, np.nan)
        return PointSample(v, bridged, s, grad)

    def to_dict(self) -> dict:
        return {"x0_m": self.x0_m, "y0_m": self.y0_m, "cell_m": self.cell_m, "nx": self.nx, "ny": self.ny}


def grid_mesh(grid: Grid, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(ny*nx, 3)`` at the cell centres of ``grid`` with heights ``z`` and two triangles per quad."""
    X, Y = grid.centers()
    V = np.stack([X.ravel(), Y.ravel(), z.ravel()], axis=1)
    ny, nx = grid.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    # Rows run towards -y, so (a, c, b) is counter-clockwise seen from above: normals point up.
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return V, F


@dataclass(frozen=True)
class Dem:
    """A grid with named float bands, e.g. ``elevation``, ``sigma``, ``count``."""

    grid: Grid
    bands: dict[str, np.ndarray]
    crs: str | None = None
    """CRS (e.g. ``EPSG:32652``) when the grid is in site coordinates; None = vehicle frame."""
    tags: dict | None = None

    @property
    def elevation(self) -> np.ndarray:
        return self.bands["elevation"]

    def band(self, name: str) -> np.ndarray:
        if name not in self.bands:
            raise InputDataError(f"DEM has no band '{name}' (has: {list(self.bands)})")
        return self.bands[name]


def write_dem(path: str | os.PathLike, dem: Dem) -> Path:
    """Write a DEM as GeoTIFF (``.tif``) or compressed numpy (``.npz``), atomically."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(
                    f,
                    grid=json.dumps(dem.grid.to_dict()),
                    crs=dem.crs or "",
                    tags=json.dumps(dem.tags or {}),
                    band_names=np.array(list(dem.bands)),
                    **{f"band_{k}": v.astype(np.float32) for k, v in dem.bands.items()},
                )
        return path
    import rasterio
    from rasterio.transform import from_origin

    g = dem.grid
    transform = from_origin(g.x0_m, g.y0_m + g.ny * g.cell_m, g.cell_m, g.cell_m)
    with atomic_path(path) as tmp:
        with rasterio.open(
            tmp,
            "w",
            driver="GTiff",
            width=g.nx,
            height=g.ny,
            count=len(dem.bands),
            dtype="float32",
            nodata=float("nan"),
            transform=transform,
            crs=dem.crs,
            compress="deflate",
        ) as ds:
            for i, (name, arr) in enumerate(dem.bands.items(), start=1):
                ds.write(arr.astype(np.float32), i)
                ds.set_band_description(i, name)
            # The frame tag follows the CRS (a tag read back from another file must not contradict it).
            ds.update_tags(
                **{
                    **{k: str(v) for k, v in (dem.tags or {}).items()},
                    "frame": "site" if dem.crs else "vehicle",
                }
            )
    return path


def read_dem(path: str | os.PathLike) -> Dem:
    """Read a DEM written by ``write_dem`` (or any single-/multi-band north-up GeoTIFF)."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError(f"DEM not found: {path}")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                grid = Grid(**json.loads(str(z["grid"])))
                bands = {str(n): z[f"band_{n}"].astype(np.float64) for n in z["band_names"]}
                crs = str(z["crs"]) or None
                tags = json.loads(str(z["tags"]))
        except (KeyError, TypeError, ValueError, OSError) as err:
            raise InputDataError(f"{path}: not a DEM .npz written by inspect ({err})") from err
        bad = [n for n, b in bands.items() if b.shape != grid.shape]
        if bad:
            raise InputDataError(
                f"{path}: band(s) {', '.join(bad)} do not have the grid's shape {grid.shape}"
            )
        return Dem(grid, bands, crs, tags)
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        # An image (PNG, a camera TIFF) opens too, with no georeferencing: say that, not rasterio's warning.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            ds = rasterio.open(path)
        with ds:
            t = ds.transform
            if ds.crs is None and t.is_identity:
                raise InputDataError(
                    f"{path}: not a DEM (no georeferencing): give a GeoTIFF or .npz DEM such as `inspect prior` writes"
                )
            if abs(t.b) > 1e-12 or abs(t.d) > 1e-12 or abs(abs(t.a) - abs(t.e)) > 1e-9 * abs(t.a) or t.e >= 0:
                raise InputDataError(f"{path}: only north-up rasters with square cells are supported")
            cell = abs(t.a)
            grid = Grid(float(t.c), float(t.f - ds.height * cell), float(cell), ds.width, ds.height)
            names = [d or ("elevation" if i == 0 else f"band{i + 1}") for i, d in enumerate(ds.descriptions)]
            bands = {}
            for i, n in enumerate(names, start=1):
                a = ds.read(i).astype(np.float64)
                if ds.nodata is not None and not np.isnan(ds.nodata):
                    a[a == ds.nodata] = np.nan
                bands[n] = a
            crs = ds.crs.to_string() if ds.crs else None
            tags = ds.tags()
    except RasterioIOError as err:
        raise InputDataError(f"{path}: not a readable GeoTIFF ({err})") from err
    return Dem(grid, bands, crs, tags)
