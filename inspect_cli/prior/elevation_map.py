"""The state of the 2.5D map: per-cell MAP mean elevation, variance, point count and fill flag."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..io.dem import Dem, Grid


@dataclass(frozen=True)
class ElevationMap:
    """State of the 2.5D map: per-cell MAP mean and variance. Arrays are ``(ny, nx)``, row 0 = largest y."""

    grid: Grid
    mean_m: np.ndarray
    """MAP elevation; meaningless (0) where ``var_m2`` is infinite."""
    var_m2: np.ndarray
    """Variance of the mean; ``inf`` = never observed."""
    count: np.ndarray
    """Points fused into the cell since it was last reset (int64)."""
    filled: np.ndarray
    """True where the value was interpolated for seeding, not measured (bool)."""
    t_s: float = float("nan")
    """End of the last fused time window (NaN before any)."""

    @staticmethod
    def empty(grid: Grid) -> ElevationMap:
        return ElevationMap(
            grid,
            np.zeros(grid.shape),
            np.full(grid.shape, np.inf),
            np.zeros(grid.shape, np.int64),
            np.zeros(grid.shape, bool),
        )

    def copy(self) -> ElevationMap:
        return replace(
            self,
            mean_m=self.mean_m.copy(),
            var_m2=self.var_m2.copy(),
            count=self.count.copy(),
            filled=self.filled.copy(),
        )

    @property
    def observed(self) -> np.ndarray:
        """Cells measured by at least one point (filled cells are not)."""
        return np.isfinite(self.var_m2) & ~self.filled

    def elevation(self) -> np.ndarray:
        """Elevation with NaN where there is no data."""
        return np.where(np.isfinite(self.var_m2), self.mean_m, np.nan)

    def sigma(self) -> np.ndarray:
        """1-sigma of the elevation with NaN where there is no data."""
        return np.where(np.isfinite(self.var_m2), np.sqrt(self.var_m2), np.nan)

    def to_dem(self, crs: str | None = None, tags: dict | None = None) -> Dem:
        """The map as a DEM with bands ``elevation``, ``sigma``, ``count``, ``filled``."""
        bands = {
            "elevation": self.elevation(),
            "sigma": self.sigma(),
            "count": self.count.astype(np.float64),
            "filled": self.filled.astype(np.float64),
        }
        return Dem(self.grid, bands, crs, tags)
