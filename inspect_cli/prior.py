"""LiDAR elevation prior: the real-time 2.5D landscape estimate of the paper's section V.

A regular grid keeps, per cell, the MAP mean elevation and its variance (infinite = never observed).
LiDAR scans are posed into the map frame with the joint readings, points on the excavator's own body
(boxes around cabin, boom, stick and bucket) are dropped, and the rest are fused per time window:

- process model, equation (1): cells the bucket tip swept below the current ground level reset to the
  tip's elevation with variance ``Q_u``; every other observed cell drifts, variance ``+ Q_w * dt``;
- measurement model, equation (2): a point at horizontal distance ``d`` from its cell centre measures
  the cell's elevation with variance ``(1 + C d^2) v``, ``v`` the LiDAR's range variance;
- the update is the information form of the Kalman/MAP update, summed per cell with ``np.bincount``;
  points far outside the cell's current uncertainty (dust, falling soil) are gated out, and each
  gated point inflates the cell's variance a little so that a real change eventually gets through
  (the "multi-height noise" of ETH's elevation_mapping).

The map frame is the vehicle frame, or the site frame (``site.yaml`` ``T_site_vehicle``) when the site
has a CRS. ``fuse`` is the pure in-memory core; ``run`` reads a site, streams its scans window by window
and writes the DEM (docs/prior.md).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import InputDataError, ParameterError
from .geometry import invert
from .io.atomic import atomic_path
from .io.dem import Dem, Grid, write_dem
from .io.pcd import read_pcd
from .io.tables import read_scans
from .kinematics import T_vehicle_sensor, joints_from_readings, link_poses
from .progress import track
from .rig import Rig
from .site import Site, load_site

log = logging.getLogger(__name__)

SENSORS = ("lidar_boom", "lidar_cabin")
REJECT_REASONS = ("body", "gate", "nan", "roi")
DEFAULT_ROI = (-15.0, 15.0, -15.0, 15.0)
"""ROI when neither the config nor site.yaml gives one: the arm's reach (about 10 m) and some margin."""


@dataclass(frozen=True)
class PriorConfig:
    """Options of the elevation prior (defaults and their reasons in docs/prior.md)."""

    cell_size_m: float = 0.10
    """Edge of one square cell. The paper runs 0.40 m for excavation planning; 0.10 m seeds the survey."""
    Q_u_m2: float = 0.0025
    """Q_u of equation (1): variance of a cell reset to the bucket tip's elevation (tip accuracy, teeth)."""
    Q_w_m2_per_s: float = 1e-6
    """Q_w of equation (1), per second: how fast an untouched cell may drift (micro-landslips)."""
    C_per_m2: float = 1000.0
    """C of equation (2): variance growth with horizontal distance from the cell centre. About
    tan(max slope)^2 / v: 1000 /m2 allows a 45 degree slope at 3 cm range noise."""
    window_s: float = 0.2
    """Time window over which points are aggregated before one MAP update (the paper's 5 Hz map)."""
    gate: float = 3.0
    """Reject a point whose residual to the cell mean exceeds this many sigma (cell and point combined)."""
    gate_inflate: float = 1.0
    """A cell's variance grows by this factor for each point gated out *below* its mean, so a cell that locked
    onto dust, or onto ground that has since gone, reopens within a few scans (ETH elevation_mapping's
    multi-height noise idea, made relative). Points gated out above the mean (dust, falling soil) never
    inflate: the LiDAR cannot see through the ground, but it can see through dust."""
    roi: tuple[float, float, float, float] | None = None
    """Region of interest ``(xmin, xmax, ymin, ymax)`` in the vehicle frame; the grid covers it. None: the
    site's ``roi_vehicle_m`` (site.yaml) when it has one, else ``DEFAULT_ROI``."""
    range_sigma_m: float | None = None
    """Override of every LiDAR's 1-sigma range noise (default: ``rig.lidars[...].range_sigma_m``)."""
    fill: str = "linear"
    """Gap filling for seeding: ``linear`` (Delaunay interpolation inside the hull of observed cells) or ``none``."""
    fill_slope: float = 0.5
    """Sigma of a filled cell grows by this many metres per metre of distance to the nearest observed cell."""
    despike_m: float | None = 0.3
    """After fusion, clear cells standing more than this above the median of their observed 5x5
    neighbours: dust in mid-air over ground no ray reached. Only upward: the LiDAR sees no point below
    the surface. 0.3 m passes a 45 degree slope at 0.1 m cells. None: keep every cell."""
    min_count: int = 2
    """After fusion, cells holding fewer points are cleared: a cell seen by one return only cannot gate
    it (in the simulator these are sky returns of dust, metres above unseen ground). They are filled."""
    body_margin_m: float = 0.2
    """Padding added to every body box. Returns from the machine lie on the box faces and the range
    noise scatters half of them outward; 0.2 m is 3 sigma of 3 cm range noise plus a 0.1 degree arm
    IMU error at 9 m, with slack for the boxes being boxes. (Swing errors move LiDARs and boxes alike.)"""
    min_range_m: float = 0.3
    """Returns closer than this to the sensor are invalid (drivers write zeros for no return); counted as ``nan``."""

    def validate(self) -> PriorConfig:
        """Raise ParameterError naming the option when a value is out of range."""
        checks = {
            "--cell": self.cell_size_m > 0,
            "--q-u": self.Q_u_m2 > 0,
            "--q-w": self.Q_w_m2_per_s >= 0,
            "--c": self.C_per_m2 >= 0,
            "--window": self.window_s > 0,
            "--gate": self.gate > 0,
            "--gate-inflate": self.gate_inflate >= 0,
            "--fill-slope": self.fill_slope >= 0,
            "--min-range": self.min_range_m >= 0,
            "--body-margin": self.body_margin_m >= 0,
            "--min-count": self.min_count >= 1,
        }
        for flag, ok in checks.items():
            value = getattr(self, _FLAG_FIELD[flag])
            if not ok or not math.isfinite(float(value)):
                raise ParameterError(f"{flag}: {value!r} is out of range")
        roi = self.roi if self.roi is not None else DEFAULT_ROI
        if len(roi) != 4 or not (roi[0] < roi[1] and roi[2] < roi[3]):
            raise ParameterError(f"--roi: expected xmin,xmax,ymin,ymax with min < max, got {self.roi!r}")
        if self.range_sigma_m is not None and not (
            math.isfinite(self.range_sigma_m) and self.range_sigma_m > 0
        ):
            raise ParameterError(f"--range-sigma: {self.range_sigma_m!r} must be finite and > 0")
        if self.despike_m is not None and not self.despike_m > 0:
            raise ParameterError(f"--despike: {self.despike_m!r} must be > 0 (or none)")
        if self.fill not in ("linear", "none"):
            raise ParameterError(f"--fill: {self.fill!r} is not one of linear, none")
        cells = (roi[1] - roi[0]) * (roi[3] - roi[2]) / self.cell_size_m**2
        if cells > 5e7:
            raise ParameterError(
                f"--roi/--cell: {cells:.3g} cells is too many (at most 5e7); enlarge --cell or shrink --roi"
            )
        return self


_FLAG_FIELD = {
    "--cell": "cell_size_m",
    "--q-u": "Q_u_m2",
    "--q-w": "Q_w_m2_per_s",
    "--c": "C_per_m2",
    "--window": "window_s",
    "--gate": "gate",
    "--gate-inflate": "gate_inflate",
    "--fill-slope": "fill_slope",
    "--min-range": "min_range_m",
    "--body-margin": "body_margin_m",
    "--min-count": "min_count",
}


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


@dataclass(frozen=True)
class PriorResult:
    """What ``run`` produced and wrote."""

    map: ElevationMap
    paths: tuple[Path, ...]
    frame: str
    """``vehicle`` or ``site``."""
    crs: str | None
    roi: tuple
    """ROI used ``(xmin, xmax, ymin, ymax)``, vehicle frame."""
    scans: int
    scans_empty: int
    scans_outside_roi: int
    points_in: int
    points_used: int
    rejected: dict = field(default_factory=dict)
    """Points dropped by reason: ``body``, ``gate``, ``nan``, ``roi``."""
    cells_cleared: int = 0
    """Cells fused but then cleared as spikes or for holding fewer than ``min_count`` points."""
    seconds: float = 0.0
    timing_s: dict = field(default_factory=dict)
    """Wall time of ``read``, ``pose``, ``fuse``, ``fill``, ``write``."""
    warnings: tuple[str, ...] = ()

    @property
    def points_per_s(self) -> float:
        """Fusion rate: points entering the filter per second of filter time."""
        t = self.timing_s.get("fuse", 0.0)
        return (
            (self.points_in - self.rejected.get("nan", 0) - self.rejected.get("body", 0)) / t
            if t > 0
            else float("nan")
        )

    def summary(self) -> dict:
        m = self.map
        obs = m.observed
        sig = m.sigma()[obs]
        return {
            "output": [str(p) for p in self.paths],
            "frame": self.frame,
            "crs": self.crs,
            "roi": list(self.roi),
            "grid": m.grid.to_dict(),
            "cells": int(m.grid.nx * m.grid.ny),
            "observed_cells": int(obs.sum()),
            "filled_cells": int(m.filled.sum()),
            "cleared_cells": self.cells_cleared,
            "coverage": float(obs.mean()),
            "sigma_median_m": float(np.median(sig)) if sig.size else None,
            "scans": self.scans,
            "scans_empty": self.scans_empty,
            "scans_outside_roi": self.scans_outside_roi,
            "points_in": self.points_in,
            "points_used": self.points_used,
            "points_rejected": dict(self.rejected),
            "points_per_s": self.points_per_s,
            "end_to_end_points_per_s": self.points_in / self.seconds if self.seconds > 0 else None,
            "seconds": self.seconds,
            "timing_s": dict(self.timing_s),
            "warnings": list(self.warnings),
        }


# ----------------------------------------------------------------------------------------------
# The filter: in-place predict / update on flat views of the map arrays.


_HEAP_TUNED: bool | None = None
"""None until ``_keep_heap`` first ran; then whether glibc's thresholds were set."""


def _keep_heap() -> bool:
    """Ask glibc to keep freed memory instead of returning it to the OS after every window.

    Each window allocates a few dozen temporaries of a few MB; with glibc's default trim threshold
    every one of them is a fresh mmap whose pages fault in on first touch, which took more than half
    of the fusion time (docs/prior.md, "Heap", for the measured effect). Process-wide and harmless
    apart from the process holding on to up to 256 MB of freed heap; set INSPECT_NO_MALLOPT=1 to skip
    it. Anything but glibc (musl, macOS, Windows, no ctypes) keeps its defaults: this never raises.
    Returns True when the thresholds were set (on this call or an earlier one).
    """
    global _HEAP_TUNED
    if _HEAP_TUNED is not None:
        return _HEAP_TUNED
    _HEAP_TUNED = False
    if os.environ.get("INSPECT_NO_MALLOPT") or not sys.platform.startswith("linux"):
        return False
    try:
        # glibc answers CS_GNU_LIBC_VERSION; musl and others raise ValueError/OSError or return None.
        if not (os.confstr("CS_GNU_LIBC_VERSION") or "").startswith("glibc"):
            return False
        import ctypes

        libc = ctypes.CDLL(None)  # the C library this process already runs on
        mallopt = libc.mallopt
        mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        mallopt.restype = ctypes.c_int
        ok = mallopt(-1, 256 << 20) == 1  # M_TRIM_THRESHOLD; mallopt returns 1 on success
        ok &= mallopt(-3, 32 << 20) == 1  # M_MMAP_THRESHOLD (glibc's maximum on 64-bit)
    except Exception as err:  # noqa: BLE001 -- a tuning hint: never let it stop the fusion
        log.debug("mallopt skipped: %s", err)
        return False
    _HEAP_TUNED = bool(ok)
    return _HEAP_TUNED


class _Filter:
    """Equations (1) and (2) on flat ``(ny*nx,)`` arrays, updated in place; one instance per fusion run."""

    def __init__(self, emap: ElevationMap, config: PriorConfig):
        _keep_heap()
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


def _window_index(t_s: np.ndarray, t0_s: float, window_s: float) -> np.ndarray:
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
    f = _Filter(emap, config)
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
        k0, k1 = _window_index(np.array([t[0], t[-1]]), t0_s, w_s)
        ks = np.arange(k0, k1 + 2)
        bounds = np.searchsorted(t, t0_s + (ks - 1e-9) * w_s, side="left")
        bounds[0], bounds[-1] = 0, n
        keep = bounds[1:] > bounds[:-1]
        win, starts, ends = ks[:-1][keep], bounds[:-1][keep], bounds[1:][keep]
    else:
        k = _window_index(t, t0_s, w_s)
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
        tip_k = _window_index(tip_t_s, t0_s, w_s)
    # ``prev`` is the last window already in the map; the first new window predicts over (prev, k].
    if math.isfinite(emap.t_s):
        prev = int(_window_index(np.array([emap.t_s]), t0_s, w_s)[0]) - 1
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


# ----------------------------------------------------------------------------------------------
# Gap filling for seeding.


def despike(emap: ElevationMap, config: PriorConfig = PriorConfig()) -> tuple[ElevationMap, int]:
    """Clear upward spikes and cells with too few points (``PriorConfig.despike_m``, ``min_count``).

    Returns the map and the number of cells cleared.
    """
    if config.despike_m is None and config.min_count <= 1:
        return emap, 0
    import warnings

    from numpy.lib.stride_tricks import sliding_window_view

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


# ----------------------------------------------------------------------------------------------
# Scans: posing and body rejection.


def body_mask(
    p_sensor_m: np.ndarray, T_link_sensor: dict[str, np.ndarray], rig: Rig, margin_m: float = 0.0
) -> np.ndarray:
    """True for points ``(N, 3)`` (sensor frame) inside any of ``rig.arm.body_boxes`` grown by ``margin_m``.

    ``T_link_sensor`` maps the sensor frame into each link frame (``cabin``, ``boom``, ...) at this scan.
    """
    return _body_mask_T(np.asarray(p_sensor_m, float).T, T_link_sensor, rig, margin_m)


def _body_mask_T(
    xyz: np.ndarray,
    T_link_sensor: dict[str, np.ndarray],
    rig: Rig,
    margin_m: float = 0.0,
    r2: np.ndarray | None = None,
) -> np.ndarray:
    """``body_mask`` for points as rows ``(3, N)``; ``r2`` their squared ranges when already known.

    Two stages: a bounding-sphere test of every box, ``|p - c|^2 <= R^2`` written as
    ``p.c >= (|p|^2 + |c|^2 - R^2) / 2`` (one ``(B, 3) @ (3, N)`` product on the ranges we already
    have), then the exact box test on the few candidates it leaves (points on or near the body).
    """
    boxes = rig.arm.body_boxes
    n = xyz.shape[1]
    if not boxes or n == 0:
        return np.zeros(n, bool)
    R = np.concatenate([T_link_sensor[b.frame][:3, :3] for b in boxes], axis=0)  # (3B, 3)
    t = np.concatenate([T_link_sensor[b.frame][:3, 3] - np.asarray(b.center_m, float) for b in boxes])
    h = np.concatenate([np.asarray(b.half_extent_m, float) for b in boxes]) + margin_m
    B = len(boxes)
    # Box centres in the sensor frame: q = R p + t = 0  <=>  p = -R^T t (per box).
    Rb = R.reshape(B, 3, 3)
    c = -np.einsum("bji,bj->bi", Rb, t.reshape(B, 3))
    rad2 = (h.reshape(B, 3) ** 2).sum(axis=1)
    if r2 is None:
        r2 = np.einsum("in,in->n", xyz, xyz)
    dots = c @ xyz  # (B, N)
    dots -= 0.5 * r2
    near = (dots >= (0.5 * ((c**2).sum(axis=1) - rad2))[:, None]).any(axis=0)
    cand = np.flatnonzero(near)
    out = np.zeros(n, bool)
    if cand.size:
        pc = xyz[:, cand]
        hit = np.zeros(cand.size, bool)
        # One (3, 3) product per box (B is 4): a single (3B, 3) product is ten times slower here, as it
        # takes OpenBLAS's threaded path, which stalls when the cores are busy.
        for b in range(B):
            q = Rb[b] @ pc
            q += t[3 * b : 3 * b + 3, None]
            np.abs(q, out=q)
            hit |= (q <= h[3 * b : 3 * b + 3, None]).all(axis=0)
        out[cand] = hit
    return out


@dataclass(frozen=True)
class _ScanPlan:
    """Per-row poses of a scans.csv, computed once with the vectorised kinematics."""

    T_map_sensor: np.ndarray  # (S, 4, 4)
    T_link_sensor: dict  # link -> (S, 4, 4)
    tip_m: np.ndarray  # (M, 3) cutting-edge samples in the map frame
    tip_t_s: np.ndarray  # (M,)


def _plan(rig: Rig, table, T_map_vehicle: np.ndarray, cell_m: float) -> _ScanPlan:
    sensors = np.array(table["sensor"])
    j = joints_from_readings(
        rig, table["swing_deg"], table["boom_deg"], table["stick_deg"], table["bucket_deg"]
    )
    links = link_poses(rig, j)
    S = len(sensors)
    T_v_s = np.zeros((S, 4, 4))
    for name in SENSORS:
        sel = sensors == name
        if sel.any():
            T_v_s[sel] = T_vehicle_sensor(rig, j, name)[sel]
    frames = sorted({b.frame for b in rig.arm.body_boxes})
    # One stacked (S, 4, 4) product per link (bit-identical to the per-scan products, 30x faster).
    T_link_sensor = {fr: invert(links[fr]) @ T_v_s for fr in frames}
    tip_m, tip_t = _cutting_edge(
        rig, links["bucket"], np.asarray(table["timestamp_s"], float), T_map_vehicle, cell_m
    )
    return _ScanPlan(T_map_vehicle @ T_v_s, T_link_sensor, tip_m, tip_t)


def _cutting_edge(
    rig: Rig, T_v_bucket: np.ndarray, t_s: np.ndarray, T_map_vehicle: np.ndarray, cell_m: float
):
    """Samples ``(M, 3)`` of the bucket's cutting edge along its path, spaced at most half a cell, and their times."""
    order = np.argsort(t_s, kind="stable")
    t_s, T = t_s[order], T_v_bucket[order]
    keep = np.r_[True, np.diff(t_s) > 0]
    t_s, T = t_s[keep], T[keep]
    tip = T[:, :3, 3] + T[:, :3, 0] * rig.arm.bucket_length_m
    axis = T[:, :3, 1]  # the bucket's joint axis: the cutting edge runs along it
    half_w = max((b.half_extent_m[1] for b in rig.arm.body_boxes if b.frame == "bucket"), default=0.0)
    # Densify each segment between consecutive readings (not across gaps over 1 s: no sweep is known there).
    seg = np.linalg.norm(np.diff(tip, axis=0), axis=1) if len(tip) > 1 else np.zeros(0)
    nsub = (
        np.where(np.diff(t_s) <= 1.0, np.ceil(seg / (0.5 * cell_m)).astype(np.int64), 0) + 1
        if len(tip) > 1
        else np.zeros(0, np.int64)
    )
    i0 = np.repeat(np.arange(len(seg)), nsub)
    a = (np.arange(nsub.sum()) - np.repeat(np.cumsum(nsub) - nsub, nsub)) / np.repeat(nsub, nsub)
    if len(tip):
        i0 = np.r_[i0, len(tip) - 1]
        a = np.r_[a, 0.0]
        i1 = np.minimum(i0 + 1, len(tip) - 1)
        path = tip[i0] * (1 - a)[:, None] + tip[i1] * a[:, None]
        ax = axis[i0]
        tt = t_s[i0] * (1 - a) + t_s[i1] * a
    else:
        return np.zeros((0, 3)), np.zeros(0)
    offs = (
        np.linspace(-half_w, half_w, max(1, int(np.ceil(2 * half_w / (0.5 * cell_m))) + 1))
        if half_w > 0
        else np.zeros(1)
    )
    pts = (path[:, None, :] + ax[:, None, :] * offs[None, :, None]).reshape(-1, 3)
    pts = pts @ T_map_vehicle[:3, :3].T + T_map_vehicle[:3, 3]
    return pts, np.repeat(tt, len(offs))


def _prepare_scan(
    cols: dict, T_map_sensor: np.ndarray, T_link_sensor: dict, rig: Rig, offset_m: float, config: PriorConfig
) -> tuple[np.ndarray, dict]:
    """Points ``(3, N)`` of one scan in the map frame with NaNs, short returns and body points removed.

    Coordinates are rows (``(3, N)``) so that every later pass runs over contiguous memory.
    """
    xyz = np.stack([cols["x"], cols["y"], cols["z"]])
    r2 = np.einsum("in,in->n", xyz, xyz)
    ok = r2 >= config.min_range_m**2  # False for NaN too
    n_bad = int(ok.size - np.count_nonzero(ok))
    if n_bad:
        xyz, r2 = xyz[:, ok], r2[ok]
    if offset_m:
        # The sensor adds range_offset_m to every range: take it back off along the ray.
        r = np.sqrt(r2)
        scale = (r - offset_m) / r
        xyz *= scale
        r2 *= scale * scale
    body = _body_mask_T(xyz, T_link_sensor, rig, config.body_margin_m, r2)
    n_body = int(np.count_nonzero(body))
    if n_body:
        xyz = xyz[:, ~body]
    p = T_map_sensor[:3, :3] @ xyz
    p += T_map_sensor[:3, 3:4]
    return p, {"nan": n_bad, "body": n_body}


def parse_roi(text: str | None) -> tuple[float, float, float, float] | None:
    """``"xmin,xmax,ymin,ymax"`` (metres, vehicle frame) to a tuple; None stays None."""
    if text is None or not str(text).strip():
        return None
    try:
        v = tuple(float(p) for p in str(text).split(","))
    except ValueError as err:
        raise ParameterError(f"--roi {text!r}: expected four numbers xmin,xmax,ymin,ymax") from err
    if len(v) != 4 or not (v[0] < v[1] and v[2] < v[3]):
        raise ParameterError(f"--roi {text!r}: expected xmin,xmax,ymin,ymax with min < max")
    return v


def parse_despike(text: str | float | None) -> float | None:
    """``--despike``: metres, or ``none`` (also an empty value) to keep every cell."""
    if text is None or str(text).strip().lower() in ("", "none"):
        return None
    try:
        return float(text)
    except ValueError as err:
        raise ParameterError(f"--despike {text!r}: expected metres (e.g. 0.3) or none") from err


def _roi(config: PriorConfig, site: Site | None) -> tuple[float, float, float, float]:
    """The ROI: ``config.roi``, else site.yaml ``roi_vehicle_m`` (:attr:`Site.roi_vehicle_m`), else ``DEFAULT_ROI``."""
    if config.roi is not None:
        return tuple(float(v) for v in config.roi)
    if site is not None and site.roi_vehicle_m is not None:
        return site.roi_vehicle_m
    return DEFAULT_ROI


def _output_paths(out_path: str | os.PathLike | None) -> list[Path]:
    """Files ``run`` writes for ``-o out_path``: ``X.tif`` -> ``X.tif`` and ``X.npz``; ``X.npz`` -> itself."""
    if out_path is None:
        return []
    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in (".tif", ".tiff", ".npz"):
        raise ParameterError(f"-o {out}: the output must end with .tif or .npz")
    paths = [out] if suffix == ".npz" else [out, out.with_suffix(".npz")]
    for p in paths:
        if p.is_dir():
            raise ParameterError(f"-o {out}: {p} is a folder")
    return paths


def _resolve(site_or_scans) -> tuple[Path, Site | None]:
    if isinstance(site_or_scans, Site):
        return site_or_scans.scans_csv, site_or_scans
    p = Path(site_or_scans)
    if p.is_dir():
        site = load_site(p)
        return site.scans_csv, site
    if p.suffix.lower() == ".csv":
        return p, None
    raise InputDataError(f"{p}: expected a site folder (with site.yaml) or a scans.csv")


def run(
    site_or_scans: Site | str | os.PathLike,
    rig: Rig,
    config: PriorConfig = PriorConfig(),
    out_path: str | os.PathLike | None = "prior.tif",
) -> PriorResult:
    """Build the LiDAR elevation prior of a site and write it as a DEM.

    Parameters
    ----------
    site_or_scans
        A ``Site``, a site folder, or a ``scans.csv`` (then the map is in the vehicle frame).
    rig
        The calibrated rig (LiDAR extrinsics, range noise and offset, arm, body boxes).
    config
        Filter options.
    out_path
        ``.tif``: writes the GeoTIFF and the same bands as ``.npz`` beside it (same stem);
        ``.npz``: writes only the ``.npz``; None: writes nothing.

    Returns
    -------
    PriorResult

    Raises
    ------
    InputDataError
        scans.csv or a PCD it names is missing, a sensor is unknown, a LiDAR's ``range_sigma_m`` in the
        rig is not finite and > 0, no point survived, or the fused map has no finite elevation.
    """
    tic = time.perf_counter()
    config.validate()
    outputs = _output_paths(out_path)  # a bad -o fails before any work
    scans_csv, site = _resolve(site_or_scans)
    table = read_scans(scans_csv)
    lidar_dir = scans_csv.parent
    if len(table) == 0:
        raise InputDataError(f"{scans_csv}: no scans listed")
    sensors = list(table["sensor"])
    unknown = sorted(set(sensors) - set(SENSORS))
    if unknown:
        raise InputDataError(f"{scans_csv}: unknown sensor(s) {unknown} (expected {', '.join(SENSORS)})")
    files = [lidar_dir / f for f in table["file"]]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise InputDataError(f"{scans_csv}: point cloud {missing[0]} is missing{more}")
    v_of = {}
    off_of = {}
    for s in set(sensors):
        lid = rig.lidars.get(s)
        if lid is None and config.range_sigma_m is None:
            raise InputDataError(
                f"rig '{rig.name}' has no lidars.{s} entry (add it to rig.yaml or pass --range-sigma)"
            )
        if config.range_sigma_m is None:
            sigma = float(lid.range_sigma_m)
            # Zero noise would give every point infinite weight and the map NaN means (inf / inf).
            if not (math.isfinite(sigma) and sigma > 0):
                raise InputDataError(
                    f"rig '{rig.name}': lidars.{s}.range_sigma_m = {lid.range_sigma_m!r} must be finite "
                    "and > 0 (fix rig.yaml or pass --range-sigma)"
                )
        else:
            sigma = config.range_sigma_m
        v_of[s] = sigma**2
        off_of[s] = float(lid.range_offset_m) if lid is not None else 0.0
        if not math.isfinite(off_of[s]):
            raise InputDataError(
                f"rig '{rig.name}': lidars.{s}.range_offset_m = {off_of[s]!r} must be finite"
            )

    crs = site.crs if site is not None else None
    T_map_vehicle = np.eye(4)
    if crs:
        T_map_vehicle = np.asarray(site.T_site_vehicle, float)
        if abs(T_map_vehicle[2, 2] - 1.0) > 1e-6:
            raise InputDataError(
                f"{site.root / 'site.yaml'}: T_site_vehicle tilts the vertical; a 2.5D map needs a rotation about z only"
            )
    roi = _roi(config, site)
    if config.roi is None:
        replace(config, roi=roi).validate()  # the cell-count limit, for a site.yaml ROI too
    x0, x1, y0, y1 = roi
    corners = (
        np.array([[x0, y0, 0, 1], [x1, y0, 0, 1], [x0, y1, 0, 1], [x1, y1, 0, 1]], float) @ T_map_vehicle.T
    )
    grid = Grid.covering(
        corners[:, 0].min(), corners[:, 0].max(), corners[:, 1].min(), corners[:, 1].max(), config.cell_size_m
    )

    plan = _plan(rig, table, T_map_vehicle, config.cell_size_m)
    t = np.asarray(table["timestamp_s"], float)
    order = np.argsort(t, kind="stable")
    t0 = float(t[order[0]])
    k = _window_index(t, t0, config.window_s)
    emap = ElevationMap.empty(grid)
    f = _Filter(emap, config)
    tip_k = _window_index(plan.tip_t_s, t0, config.window_s)
    counts = {"nan": 0, "body": 0}
    timing = {"read": 0.0, "pose": 0.0, "fuse": 0.0}
    n_in = 0
    empty: list[str] = []
    outside = 0
    prev = int(k[order[0]]) - 1
    groups = np.split(order, np.flatnonzero(np.diff(k[order])) + 1)
    for grp in track(groups, "fusing LiDAR scans", total=len(groups)):
        pts, var = [], []
        for i in grp:
            t1 = time.perf_counter()
            cols = read_pcd(files[i])
            t2 = time.perf_counter()
            timing["read"] += t2 - t1
            n = len(cols["x"])
            n_in += n
            if n == 0:
                empty.append(table["file"][i])
                continue
            p, c = _prepare_scan(
                cols,
                plan.T_map_sensor[i],
                {fr: T[i] for fr, T in plan.T_link_sensor.items()},
                rig,
                off_of[sensors[i]],
                config,
            )
            counts["nan"] += c["nan"]
            counts["body"] += c["body"]
            pts.append(p)
            var.append(np.full(p.shape[1], v_of[sensors[i]]))
            timing["pose"] += time.perf_counter() - t2
        t3 = time.perf_counter()
        kk = int(k[grp[0]])
        tips = plan.tip_m[(tip_k > prev) & (tip_k <= kk)]
        f.predict((kk - prev) * config.window_s, tips)
        if pts:
            x, y, z = np.concatenate(pts, axis=1) if len(pts) > 1 else pts[0]
            inside = f.update(x, y, z, np.concatenate(var))
            # Scans with no point in the ROI, from the update's own inside-mask (no extra pass).
            sizes = np.array([q.shape[1] for q in pts])
            nonempty = sizes > 0
            per_scan = (
                np.add.reduceat(inside, np.r_[0, np.cumsum(sizes)[:-1]][nonempty]) if nonempty.any() else []
            )
            outside += int(np.count_nonzero(np.asarray(per_scan) == 0)) + int((~nonempty).sum())
        prev = kk
        timing["fuse"] += time.perf_counter() - t3
    f.finish()
    emap = replace(emap, t_s=t0 + (prev + 1) * config.window_s)
    rejected = {
        "body": counts["body"],
        "gate": f.rejected["gate"],
        "nan": counts["nan"],
        "roi": f.rejected["roi"],
    }

    warnings: list[str] = []
    if empty:
        warnings.append(f"{len(empty)} of {len(files)} scans are empty (first: {empty[0]})")
    if counts["nan"]:
        warnings.append(f"dropped {counts['nan']} NaN or too-short (< {config.min_range_m} m) returns")
    if outside:
        warnings.append(f"{outside} of {len(files)} scans have no point inside the ROI {roi} (see --roi)")
    for w in warnings:
        log.warning(w)
    if n_in == 0:
        raise InputDataError(
            f"{scans_csv}: all {len(files)} scans are empty; no LiDAR points to build a prior from"
        )
    if f.used == 0:
        raise InputDataError(
            f"{scans_csv}: none of {n_in} points could be used (rejected: {rejected}); check --roi {roi} and the rig"
        )

    t4 = time.perf_counter()
    emap, n_spikes = despike(emap, config)
    if n_spikes:
        log.info("cleared %d cells with a spike or fewer than %d points", n_spikes, config.min_count)
    emap = fill_gaps(emap, config)
    timing["fill"] = time.perf_counter() - t4
    if not np.isfinite(emap.elevation()).any():
        # Never write an all-NaN map with exit 0 (e.g. every cell cleared for holding < min_count points).
        raise InputDataError(
            f"{scans_csv}: the fused map has no finite elevation ({f.used} points used, "
            f"{n_spikes} cells cleared by the despike / min_count step); check the rig's LiDAR noise and --roi"
        )

    t5 = time.perf_counter()
    paths: list[Path] = []
    frame = "site" if crs else "vehicle"
    if out_path is not None:
        tags = {
            "stage": "prior",
            "cell_size_m": config.cell_size_m,
            "window_s": config.window_s,
            "gate": config.gate,
            "fill": config.fill,
            "frame_of_map": frame,
        }
        dem = emap.to_dem(crs, tags)
        # Every file under a temporary name first; they are renamed into place (innermost first) only
        # after all of them were written, so a failure leaves none of them (nor a .tif without its .npz).
        with contextlib.ExitStack() as stack:
            tmps = [stack.enter_context(atomic_path(p)) for p in outputs]
            for tmp in tmps:
                write_dem(tmp, dem)
        paths.extend(outputs)
    timing["write"] = time.perf_counter() - t5
    return PriorResult(
        map=emap,
        paths=tuple(paths),
        frame=frame,
        crs=crs,
        roi=roi,
        scans=len(files),
        scans_empty=len(empty),
        scans_outside_roi=outside,
        points_in=n_in,
        points_used=f.used,
        rejected=rejected,
        cells_cleared=n_spikes,
        seconds=time.perf_counter() - tic,
        timing_s=timing,
        warnings=tuple(warnings),
    )
