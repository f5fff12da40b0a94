"""``run``: station surveys in, one co-registered survey out (dem.tif, cloud.las, merge.json).

stations  = read_stations(survey_dirs)           # inputs.py: checked, one site CRS
overlaps  = find_overlaps(surfaces)              # overlaps.py: sample points on common ground
coreg     = coregister(surfaces, overlaps)       # coregister.py: joint least squares, priors, observability
fused     = fuse(surfaces, coreg)                # fuse.py: weighted per cell, sigma with the shared placement
write_merged_cloud(stations, coreg.theta)        # cloud.py: corrected and concatenated LAS
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..io.atomic import atomic_dir
from ..io.dem import write_dem
from ..jsonutil import to_jsonable
from .cloud import write_merged_cloud
from .config import MergeConfig
from .coregister import Coregistration, coregister
from .correction import to_report_units
from .fuse import Fused, fuse, merged_grid
from .inputs import PARAMETERS, Station, read_stations
from .overlaps import Overlap, find_overlaps, residual_stats, residuals
from .result import MergeResult
from .surface import station_surface

log = logging.getLogger(__name__)

UNITS = ("m", "m", "m", "deg")
"""The units merge.json gives the correction parameters (PARAMETERS) in."""

OBSERVED_SHARE = 0.5
"""A parameter is reported observed when less than this share of its prior variance is unobserved."""


def _keys() -> list[str]:
    return [f"{p}_{u}" for p, u in zip(PARAMETERS, UNITS, strict=True)]


def _report_scale(station: Station) -> np.ndarray:
    """d(report units) / d(site units, radians) of dx, dy, dz, dyaw (heading: azimuth, clockwise)."""
    c = station.crs
    return np.array([c.metres_per_unit, c.metres_per_unit, c.metres_per_vertical_unit, -math.degrees(1.0)])


def _pooled(
    stations: list[Station], overlaps: list[Overlap], per_overlap: list[np.ndarray]
) -> list[np.ndarray]:
    """Per station, the residuals of all its overlaps as station minus the other."""
    pool: list[list[np.ndarray]] = [[] for _ in stations]
    for o, r in zip(overlaps, per_overlap, strict=True):
        pool[o.i].append(r)
        pool[o.j].append(-r)
    return [np.concatenate(p) if p else np.zeros(0) for p in pool]


def _warnings(
    stations: list[Station],
    overlaps: list[Overlap],
    used: list[Overlap],
    coreg: Coregistration,
    corrections: np.ndarray,
    config: MergeConfig,
) -> list[str]:
    out = []
    mpu = stations[0].crs.metres_per_unit
    if len(stations) == 1:
        out.append(f"{stations[0].name} is the only station: nothing was checked; written as placed")
    elif not overlaps:
        out.append(
            "the surveys do not overlap at all: nothing was checked; merged as placed (corrections zero, "
            "sigmas as stated)"
        )
    else:
        if not used:
            out.append(
                f"no overlap reaches min_overlap_m2 = {config.min_overlap_m2:g} m2: nothing was checked; "
                "merged as placed"
            )
        for k, s in enumerate(stations):
            if used and not any(k in (o.i, o.j) for o in used):
                area = sum(o.area for o in overlaps if k in (o.i, o.j)) * mpu**2
                out.append(
                    f"{s.name}: overlaps the others on {area:.2f} m2, less than min_overlap_m2 = "
                    f"{config.min_overlap_m2:g} m2: too small to check it; it keeps its stated placement"
                )
    for k, s in enumerate(stations):
        if s.sigma_source != "survey.json":
            out.append(
                f"{s.name}: survey.json states no placement sigma"
                + (" (some of them)" if s.sigma_source != "MergeConfig defaults" else "")
                + f"; taken from MergeConfig: {config.default_sigma_horizontal_m * 100:g} cm horizontal, "
                f"{config.default_sigma_vertical_m * 100:g} cm vertical, {config.default_sigma_heading_deg:g} deg heading"
            )
        prior = coreg.prior_sigma[k] * np.abs(_report_scale(s))
        for p, unit, v, sd in zip(PARAMETERS, UNITS, corrections[k], prior, strict=True):
            if abs(v) > config.warn_sigmas * sd:
                f = 100.0 if unit == "m" else 1.0
                u = "cm" if unit == "m" else "deg"
                out.append(
                    f"{s.name}: correction {p} = {v * f:+.2f} {u} is {abs(v) / sd:.1f} times the stated placement "
                    f"sigma {sd * f:.2f} {u} (more than {config.warn_sigmas:g}): check the station's placement"
                )
    if used and not coreg.converged:
        out.append(
            f"the co-registration did not settle in {config.iterations} iterations: corrections may be incomplete"
        )
    return out


@dataclass(frozen=True)
class _Merged:
    """What merge.json is made of (report units: m and deg)."""

    stations: list[Station]
    overlaps: list[Overlap]
    used: list[bool]
    """Per overlap: large enough to be used."""
    coreg: Coregistration
    corrections: np.ndarray
    sigma: np.ndarray
    observed: np.ndarray
    covariance: np.ndarray
    r_before: list[np.ndarray]
    r_after: list[np.ndarray]
    fused: Fused
    points: tuple[int, ...]
    warnings: list[str]


def _station_summary(m: _Merged, k: int, area_m2: float, before: np.ndarray, after: np.ndarray) -> dict:
    s = m.stations[k]
    mpu = s.crs.metres_per_unit
    prior = m.coreg.prior_sigma[k] * np.abs(_report_scale(s))
    return {
        "name": f"station {s.id}",
        "id": s.id,
        "survey": str(s.folder),
        "centre": [float(v) for v in s.centre_xy],
        "centre_source": s.centre_source,
        "placement_sigma": {
            "horizontal_m": float(prior[0]),
            "vertical_m": float(prior[2]),
            "heading_deg": float(prior[3]),
        },
        "placement_sigma_source": s.sigma_source,
        "correction": dict(zip(_keys(), m.corrections[k].tolist(), strict=True)),
        "correction_sigma": dict(zip(_keys(), m.sigma[k].tolist(), strict=True)),
        "observed": dict(zip(PARAMETERS, m.observed[k].tolist(), strict=True)),
        "overlap_m2": area_m2,
        "checked": area_m2 > 0,
        "residual_before": residual_stats(before, mpu),
        "residual_after": residual_stats(after, mpu),
        "cells": m.fused.station_cells[k],
        "points": m.points[k],
    }


def _summary(m: _Merged, config: MergeConfig, timings: dict, seconds: float) -> dict:
    """The content of merge.json."""
    crs = m.stations[0].crs
    mpu2 = crs.metres_per_unit**2
    used = [o for o, u in zip(m.overlaps, m.used, strict=True) if u]
    factor = iter(m.coreg.variance_factor)  # one per used overlap, in order
    before, after = _pooled(m.stations, m.overlaps, m.r_before), _pooled(m.stations, m.overlaps, m.r_after)
    area = [sum(o.area for o in used if k in (o.i, o.j)) * mpu2 for k in range(len(m.stations))]
    return {
        "schema_version": 1,
        "output": {"dem": "dem.tif", "cloud": "cloud.las"},
        "crs": crs.text,
        "crs_name": crs.name,
        "units": crs.units_note,
        "grid": m.fused.dem.grid.to_dict(),
        "cells": m.fused.cells,
        "shared_cells": m.fused.shared_cells,
        "points": int(sum(m.points)),
        "stations": [_station_summary(m, k, area[k], before[k], after[k]) for k in range(len(m.stations))],
        "overlaps": [
            {
                "name": f"stations {m.stations[o.i].id}-{m.stations[o.j].id}",
                "stations": [m.stations[o.i].id, m.stations[o.j].id],
                "area_m2": o.area * mpu2,
                "used": u,
                "variance_factor": next(factor) if u else None,
                "residual_before": residual_stats(rb, crs.metres_per_unit),
                "residual_after": residual_stats(ra, crs.metres_per_unit),
            }
            for o, u, rb, ra in zip(m.overlaps, m.used, m.r_before, m.r_after, strict=True)
        ],
        "coregistration": {
            "iterations": m.coreg.iterations,
            "converged": m.coreg.converged,
            "overlaps_used": len(used),
            "unobserved_directions": m.coreg.unobserved_directions(),
            "parameters": [f"station {s.id} {k}" for s in m.stations for k in _keys()],
            "covariance": m.covariance.tolist(),
        },
        "warnings": m.warnings,
        "seconds": seconds,
        "timings_s": timings,
        "config": asdict(config),
    }


def run(
    survey_dirs: list[str | Path] | tuple[str | Path, ...],
    out_dir: str | Path,
    config: MergeConfig = MergeConfig(),
    force: bool = False,
) -> MergeResult:
    """Merge station surveys of one cut into one co-registered survey.

    Parameters
    ----------
    survey_dirs : survey folders (dem.tif, cloud.las, survey.json), all in one site CRS.
    out_dir : the folder to write: dem.tif (elevation, sigma, count, station), cloud.las, merge.json.
    config : see ``MergeConfig``.
    force : replace ``out_dir`` if it exists.

    Raises
    ------
    InputDataError
        A folder is not a survey folder, a file is in the vehicle frame, the stations' CRSs differ.
    ParameterError
        ``out_dir`` exists and ``force`` is not set.
    """
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise ParameterError(f"output folder exists: {out_dir} (pass `force=True` to replace it)", "force")
    timings: dict[str, float] = {}
    t = time.perf_counter()
    stations = read_stations(list(survey_dirs), config)
    crs = stations[0].crs
    k_h = 1.0 / crs.metres_per_unit  # site units per metre
    cell = config.cell_m * k_h if config.cell_m else min(s.dem.grid.cell_m for s in stations)
    surfaces = [station_surface(s.dem, s.centre_xy, config.gradient_window_m * k_h) for s in stations]
    timings["read"] = time.perf_counter() - t

    t = time.perf_counter()
    overlaps = find_overlaps(surfaces, cell, config.max_overlap_samples)
    is_used = [o.area >= config.min_overlap_m2 * k_h**2 for o in overlaps]
    used = [o for o, u in zip(overlaps, is_used, strict=True) if u]
    prior_sigma = np.stack([s.prior_sigma for s in stations])
    coreg = coregister(surfaces, used, prior_sigma, config, config.correlation_length_m * k_h)
    zero = np.zeros_like(coreg.theta)
    r_before = [residuals(o, surfaces, zero).r for o in overlaps]
    r_after = [residuals(o, surfaces, coreg.theta).r for o in overlaps]
    timings["coregister"] = time.perf_counter() - t

    t = time.perf_counter()
    grid = merged_grid(surfaces, coreg.theta, cell)
    fused = fuse(surfaces, coreg.theta, coreg.covariance, grid, crs.text)
    timings["fuse"] = time.perf_counter() - t

    scale = np.concatenate([_report_scale(s) for s in stations])
    corrections = to_report_units(coreg.theta, crs.metres_per_unit, crs.metres_per_vertical_unit)
    cov = scale[:, None] * coreg.covariance * scale[None, :]
    sigma = np.sqrt(np.diag(cov)).reshape(-1, 4)
    observed = coreg.unobserved_share < OBSERVED_SHARE
    warnings = _warnings(stations, overlaps, used, coreg, corrections, config)
    for w in warnings:
        log.warning("%s", w)
    for s, obs in zip(stations, observed, strict=True):
        if used and not obs.all():
            log.info(
                "%s: the overlaps do not observe %s: kept at the stated placement",
                s.name,
                ", ".join(p for p, o in zip(PARAMETERS, obs, strict=True) if not o),
            )

    t = time.perf_counter()
    with atomic_dir(out_dir, force=force) as tmp:
        write_dem(tmp / "dem.tif", fused.dem)
        points = write_merged_cloud(tmp / "cloud.las", stations, coreg.theta, crs, config.chunk_points)
        timings["write"] = time.perf_counter() - t
        merged = _Merged(
            stations,
            overlaps,
            is_used,
            coreg,
            corrections,
            sigma,
            observed,
            cov,
            r_before,
            r_after,
            fused,
            points,
            warnings,
        )
        summary = _summary(merged, config, timings, time.perf_counter() - t_start)
        (tmp / "merge.json").write_text(json.dumps(to_jsonable(summary), indent=2) + "\n")
    log.info(
        "merged %d stations: %d cells (%d seen by several), %d points -> %s",
        len(stations),
        fused.cells,
        fused.shared_cells,
        sum(points),
        out_dir,
    )
    return MergeResult(
        out_dir,
        fused.dem,
        corrections,
        sigma,
        observed,
        cov,
        int(sum(points)),
        coreg,
        summary,
        tuple(warnings),
    )
