"""``run``: a site's scans.csv, streamed window by window through the filter, written as a DEM."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputDataError, ParameterError, SchemaError
from ..io.atomic import atomic_path
from ..io.dem import Grid, write_dem
from ..io.pcd import read_pcd
from ..io.tables import read_scans
from ..placement import Placement, placement_of, units_scale
from ..progress import track
from ..rig import Rig
from ..site import Site, load_site
from ..site_frame import grid_covering, resample_dem, similarity
from .cleanup import despike, fill_gaps
from .config import DEFAULT_ROI, PriorConfig
from .elevation_map import ElevationMap
from .fusion import MapFilter, window_index
from .result import REJECT_REASONS, PriorResult
from .scans import ScanPlan, plan_scans, prepare_scan

log = logging.getLogger(__package__)  # inspect_cli.prior, as before the package was split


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
    RigError
        The rig has no LiDAR.
    InputDataError
        scans.csv or a PCD it names is missing, a sensor is unknown, a LiDAR's ``range_sigma_m`` in the
        rig is not finite and > 0, no point survived, or the fused map has no finite elevation.
    """
    tic = time.perf_counter()
    config.validate()
    rig.needs("prior", lidars=1)
    outputs = _output_paths(out_path)  # a bad out_path fails before any work
    ctx = _context(site_or_scans, rig, config)
    fused = _fuse_scans(ctx)
    warnings = _check_fused(ctx, fused)
    t4 = time.perf_counter()
    emap, n_cleared = _clean(ctx, fused)
    fused.timing_s["fill"] = time.perf_counter() - t4
    t5 = time.perf_counter()
    frame = "site" if ctx.crs else "vehicle"
    if out_path is not None:
        _write(ctx, emap, frame, outputs)
    fused.timing_s["write"] = time.perf_counter() - t5
    return PriorResult(
        map=emap,
        paths=tuple(outputs),
        frame=frame,
        crs=ctx.crs,
        roi=ctx.roi,
        scans=len(ctx.files),
        scans_empty=len(fused.empty),
        scans_outside_roi=fused.outside,
        points_in=fused.points_in,
        points_used=fused.points_used,
        rejected=fused.rejected,
        cells_cleared=n_cleared,
        seconds=time.perf_counter() - tic,
        timing_s=fused.timing_s,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True)
class _Context:
    """What one run works on, read and checked before any point is."""

    config: PriorConfig
    rig: Rig
    scans_csv: Path
    site: Site | None
    table: dict
    """The scans.csv as read by ``read_scans``."""
    files: list[Path]
    """The PCD of each scans.csv row."""
    sensors: list[str]
    """The LiDAR of each scans.csv row."""
    var_m2: dict[str, float]
    """Range variance of each LiDAR (the ``v`` of equation (2))."""
    offset_m: dict[str, float]
    """Range offset of each LiDAR, taken back off every return."""
    crs: str | None
    """The site's CRS; None: the written map is in the vehicle frame."""
    placement: Placement | None
    """The vehicle in the site CRS (placement.placement_of); the written map is resampled into it."""
    T_map_vehicle: np.ndarray
    """The fusion's frame from the vehicle frame: always the identity (the map is fused in the vehicle
    frame and moved into site coordinates when written)."""
    roi: tuple[float, float, float, float]
    """ROI used, vehicle frame."""
    grid: Grid
    """The map's grid in the map frame, covering the ROI."""


def _context(site_or_scans: Site | str | os.PathLike, rig: Rig, config: PriorConfig) -> _Context:
    """The scans, the LiDARs' noise and the map's frame and grid, checked: every error about the inputs."""
    scans_csv, site, table, files = _scan_table(site_or_scans, rig)
    sensors = list(table["sensor"])
    var_m2, offset_m = _lidar_noise(rig, config, set(sensors))
    crs, placement = _map_frame(site, rig, table)
    T_map_vehicle = np.eye(4)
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
    return _Context(
        config,
        rig,
        scans_csv,
        site,
        table,
        files,
        sensors,
        var_m2,
        offset_m,
        crs,
        placement,
        T_map_vehicle,
        roi,
        grid,
    )


def _scan_table(
    site_or_scans: Site | str | os.PathLike, rig: Rig
) -> tuple[Path, Site | None, dict, list[Path]]:
    """scans.csv, its site (None for a bare scans.csv), its table (sensors: the rig's LiDARs) and its PCDs,
    each of which must exist."""
    scans_csv, site = _resolve(site_or_scans)
    table = read_scans(scans_csv)
    if len(table) == 0:
        raise InputDataError(f"{scans_csv}: no scans listed")
    unknown = sorted(set(table["sensor"]) - set(rig.lidars))
    if unknown:
        raise InputDataError(
            f"{scans_csv}: unknown sensor(s) {unknown} (the LiDARs of rig '{rig.name}'"
            f"{' ' + rig.source if rig.source else ''}: {', '.join(rig.lidars) or 'none'}); a LiDAR of the "
            f"machine needs its entry lidars.{unknown[0]} (range_sigma_m) and its mount on a link in rig.yaml"
        )
    files = [scans_csv.parent / f for f in table["file"]]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise InputDataError(f"{scans_csv}: point cloud {missing[0]} is missing{more}")
    return scans_csv, site, table, files


def _map_frame(site: Site | None, rig: Rig, table) -> tuple[str | None, Placement | None]:
    """The site's CRS and the vehicle's placement in it; no CRS and None for a vehicle-frame site.

    The placement is the survey's (gnss.csv when present, else site.yaml), fitted against the sweep's
    frames.csv, or against the scans' own swing readings when the site has no frames.csv.
    """
    if site is None or not site.crs:
        return None, None
    if site.frames_csv.is_file():
        return site.crs, placement_of(site, rig)
    return site.crs, placement_of(site, rig, np.asarray(table["timestamp_s"]), np.asarray(table["swing_deg"]))


def _lidar_noise(rig: Rig, config: PriorConfig, sensors: set[str]) -> tuple[dict, dict]:
    """Range variance and range offset of each LiDAR in ``sensors``, from the rig or ``config.range_sigma_m``."""
    v_of = {}
    off_of = {}
    for s in sorted(sensors):
        lid = rig.lidars[s]  # _scan_table refused scans of a LiDAR the rig does not declare
        _check_mount(rig, s)
        if config.range_sigma_m is None:
            sigma = float(lid.range_sigma_m)
            # Zero noise would give every point infinite weight and the map NaN means (inf / inf).
            if not (math.isfinite(sigma) and sigma > 0):
                raise InputDataError(
                    f"rig '{rig.name}': lidars.{s}.range_sigma_m = {lid.range_sigma_m!r} must be finite "
                    "and > 0 (fix rig.yaml or pass PriorConfig.range_sigma_m)"
                )
        else:
            sigma = config.range_sigma_m
        v_of[s] = sigma**2
        off_of[s] = float(lid.range_offset_m)
        if not math.isfinite(off_of[s]):
            raise InputDataError(
                f"rig '{rig.name}': lidars.{s}.range_offset_m = {off_of[s]!r} must be finite"
            )
    return v_of, off_of


def _check_mount(rig: Rig, sensor: str) -> None:
    """InputDataError when the rig cannot place the LiDAR ``sensor`` on its link (no transform for it)."""
    try:
        rig.T_link_sensor(sensor)
    except SchemaError as err:
        name = f"T_{rig.links.get(sensor, '<link>')}_{sensor}"
        raise InputDataError(
            f"rig '{rig.name}' has no transform {name}, but scans.csv has scans of {sensor}: add it to rig.yaml"
        ) from err


@dataclass
class _Fused:
    """What the fusion loop made and counted (filled in as it runs)."""

    map: ElevationMap
    points_in: int = 0
    points_used: int = 0
    rejected: dict = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    """Points dropped by reason."""
    empty: list[str] = field(default_factory=list)
    """scans.csv ``file`` of every scan without a point."""
    outside: int = 0
    """Scans without a point in the ROI (empty ones included)."""
    timing_s: dict = field(default_factory=lambda: {"read": 0.0, "pose": 0.0, "fuse": 0.0})
    """Wall time of ``read``, ``pose``, ``fuse`` (``run`` adds ``fill`` and ``write``)."""


def _fuse_scans(ctx: _Context) -> _Fused:
    """Stream the scans through the filter, one time window at a time, in time order."""
    config = ctx.config
    plan = plan_scans(ctx.rig, ctx.table, ctx.T_map_vehicle, config.cell_size_m)
    t = np.asarray(ctx.table["timestamp_s"], float)
    order = np.argsort(t, kind="stable")
    t0 = float(t[order[0]])
    k = window_index(t, t0, config.window_s)
    emap = ElevationMap.empty(ctx.grid)
    f = MapFilter(emap, config)
    fused = _Fused(emap)
    tip_k = window_index(plan.tip_t_s, t0, config.window_s)
    prev = int(k[order[0]]) - 1
    groups = np.split(order, np.flatnonzero(np.diff(k[order])) + 1)
    for grp in track(groups, "fusing LiDAR scans", total=len(groups)):
        pts, var = _window_points(ctx, plan, grp, fused)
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
            fused.outside += int(np.count_nonzero(np.asarray(per_scan) == 0)) + int((~nonempty).sum())
        prev = kk
        fused.timing_s["fuse"] += time.perf_counter() - t3
    f.finish()
    fused.map = replace(emap, t_s=t0 + (prev + 1) * config.window_s)
    fused.points_used = f.used
    fused.rejected["gate"] = f.rejected["gate"]
    fused.rejected["roi"] = f.rejected["roi"]
    return fused


def _window_points(
    ctx: _Context, plan: ScanPlan, rows: np.ndarray, fused: _Fused
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Points ``(3, N)`` in the map frame and their range variances ``(N,)`` of each non-empty scan in ``rows``.

    Counts into ``fused`` the points read, the empty scans, the NaN and body points, and the time taken.
    """
    pts, var = [], []
    for i in rows:
        t1 = time.perf_counter()
        cols = read_pcd(ctx.files[i])
        t2 = time.perf_counter()
        fused.timing_s["read"] += t2 - t1
        n = len(cols["x"])
        fused.points_in += n
        if n == 0:
            fused.empty.append(ctx.table["file"][i])
            continue
        sensor = ctx.sensors[i]
        p, c = prepare_scan(
            cols,
            plan.T_map_sensor[i],
            {fr: T[i] for fr, T in plan.T_link_sensor.items()},
            ctx.rig,
            ctx.offset_m[sensor],
            ctx.config,
        )
        fused.rejected["nan"] += c["nan"]
        fused.rejected["body"] += c["body"]
        pts.append(p)
        var.append(np.full(p.shape[1], ctx.var_m2[sensor]))
        fused.timing_s["pose"] += time.perf_counter() - t2
    return pts, var


def _check_fused(ctx: _Context, fused: _Fused) -> list[str]:
    """Log and return the warnings about the scans; raise when no point could be used."""
    n_files = len(ctx.files)
    warnings: list[str] = []
    if fused.empty:
        warnings.append(f"{len(fused.empty)} of {n_files} scans are empty (first: {fused.empty[0]})")
    if fused.rejected["nan"]:
        warnings.append(
            f"dropped {fused.rejected['nan']} NaN or too-short (< {ctx.config.min_range_m} m) returns"
        )
    if fused.outside:
        warnings.append(
            f"{fused.outside} of {n_files} scans have no point inside the ROI {ctx.roi} (see PriorConfig.roi)"
        )
    for w in warnings:
        log.warning(w)
    if fused.points_in == 0:
        raise InputDataError(
            f"{ctx.scans_csv}: all {n_files} scans are empty; no LiDAR points to build a prior from"
        )
    if fused.points_used == 0:
        raise InputDataError(
            f"{ctx.scans_csv}: none of {fused.points_in} points could be used (rejected: {fused.rejected}); "
            f"check PriorConfig.roi {ctx.roi} and the rig"
        )
    return warnings


def _clean(ctx: _Context, fused: _Fused) -> tuple[ElevationMap, int]:
    """Despike and fill the fused map; raise when nothing finite is left. Returns the map and the cells cleared."""
    config = ctx.config
    emap, n_spikes = despike(fused.map, config)
    if n_spikes:
        log.info("cleared %d cells with a spike or fewer than %d points", n_spikes, config.min_count)
    emap = fill_gaps(emap, config)
    if not np.isfinite(emap.elevation()).any():
        # Never write an all-NaN map with exit 0 (e.g. every cell cleared for holding < min_count points).
        raise InputDataError(
            f"{ctx.scans_csv}: the fused map has no finite elevation ({fused.points_used} points used, "
            f"{n_spikes} cells cleared by the despike / min_count step); check the rig's LiDAR noise and PriorConfig.roi"
        )
    return emap, n_spikes


def _write(ctx: _Context, emap: ElevationMap, frame: str, outputs: list[Path]) -> None:
    """Write the map to every output, all or none of them."""
    config = ctx.config
    tags = {
        "stage": "prior",
        "cell_size_m": config.cell_size_m,
        "window_s": config.window_s,
        "gate": config.gate,
        "fill": config.fill,
        "frame_of_map": frame,
    }
    dem = emap.to_dem(None, tags)
    if ctx.placement is not None:
        dem = _to_site(ctx, dem)
    # Every file under a temporary name first; they are renamed into place (innermost first) only
    # after all of them were written, so a failure leaves none of them (nor a .tif without its .npz).
    with contextlib.ExitStack() as stack:
        tmps = [stack.enter_context(atomic_path(p)) for p in outputs]
        for tmp in tmps:
            write_dem(tmp, dem)


def _to_site(ctx: _Context, dem):
    """The vehicle-frame map resampled onto a north-up grid of the site CRS (cells of the same size, in its units)."""
    crs = ctx.site.site_crs
    k = units_scale(crs)
    M = similarity(ctx.placement.T_site_vehicle, k)
    z = float(np.nanmedian(dem.elevation)) if np.isfinite(dem.elevation).any() else 0.0
    grid = grid_covering(ctx.roi, M, ctx.config.cell_size_m * k, z)
    tags = dict(dem.tags or {}, placement_source=ctx.placement.source, units=crs.units_note)
    return resample_dem(dem, M, grid, ctx.crs, tags)


def _roi(config: PriorConfig, site: Site | None) -> tuple[float, float, float, float]:
    """The ROI: ``config.roi``, else site.yaml ``roi_vehicle_m`` (:attr:`Site.roi_vehicle_m`), else ``DEFAULT_ROI``."""
    if config.roi is not None:
        return tuple(float(v) for v in config.roi)
    if site is not None and site.roi_vehicle_m is not None:
        return site.roi_vehicle_m
    return DEFAULT_ROI


def _output_paths(out_path: str | os.PathLike | None) -> list[Path]:
    """Files ``run`` writes for ``out_path``: ``X.tif`` -> ``X.tif`` and ``X.npz``; ``X.npz`` -> itself."""
    if out_path is None:
        return []
    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in (".tif", ".tiff", ".npz"):
        raise ParameterError(f"`out_path` {out}: the output must end with .tif or .npz", parameter="out_path")
    paths = [out] if suffix == ".npz" else [out, out.with_suffix(".npz")]
    for p in paths:
        if p.is_dir():
            raise ParameterError(f"`out_path` {out}: {p} is a folder", parameter="out_path")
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
